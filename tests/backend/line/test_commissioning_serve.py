"""Commissioning a rig end to end: ``r2r serve --plant quanser`` with ``R2R_QUANSER_SDK=virtual`` — the real
service, the real worker, the real QUANSER adapter and its safety I/O on the virtual rig — over real HTTP and
real OPC UA. The rig's unwinder encoder is mounted the other way round from the card's configuration and its
load-cell amplifier reads 2 % high (``R2R_VIRTUAL_RIG``). One server for the module; each test starts and
ends with the line idle and no fault on the wires."""

from __future__ import annotations

import json
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from opcua_helpers import client_certificate, line_node, read, session, wait_value
from worker_helpers import Server, adopt_card_settings, short_recipe, wait_for

RIG = {"encoder_sign_u": -1, "amp_span_error": 0.02}
TRUE_GAIN_N_PER_V = 5.0 / 1.02  # the amplifier's 50 N at 10 V, reading 2 % high
RECIPE = "commission-short"
VIEWER = ("view1", "viewer-password-1")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("commission") / "data", plant="quanser", opcua=True,
               env={"R2R_QUANSER_SDK": "virtual", "R2R_TWIN_ENABLED": "false", "R2R_VIRTUAL_RIG": json.dumps(RIG)})
    try:
        s.wait_ready(120)
        adopt_card_settings(s)  # version 1
        assert s.post("/api/v1/recipes", short_recipe(RECIPE, 2.0, 0.3)).status_code == 201
        r = s.client.post("/api/v1/users", json={"username": VIEWER[0], "password": VIEWER[1], "role": "viewer"},
                          headers=s.headers)
        assert r.status_code == 201, r.text
        yield s
    finally:
        code = s.stop()
        assert code in (0, -signal.SIGTERM), s.output()


@pytest.fixture
def idle(server: Server) -> Iterator[Server]:
    settled(server)
    yield server
    server.post("/api/v1/line/faults", {"kind": "estop_pressed", "clear": True})
    recover(server)


def recover(s: Server) -> None:
    """Back to idle, whatever the line does: stopped while it runs, acknowledged and reset once it tripped — a run
    that is being stopped may still trip (a build-up on a rig it cannot tension), so until the line is idle."""
    stopped = [False]

    def idle() -> bool:
        state = s.line()["state"]
        if state in ("running", "stopping") and not stopped[0]:
            stopped[0] = s.post("/api/v1/line/stop").status_code == 202
        elif state == "tripped":
            for a in s.get("/api/v1/alarms").json():
                if not a["acknowledged"]:
                    s.post(f"/api/v1/alarms/{a['id']}/ack", {"comment": "test"})
            s.post("/api/v1/line/reset")
        return state == "idle"

    wait_for("the line back to idle", idle, 40, 0.2)


def settled(s: Server) -> None:
    """Idle, with a worker that has run 2 s (the rig's web slack again after a restart)."""
    s.wait_line("idle", 30)
    wait_for("the worker 2 s old", lambda: (s.health()["worker"]["tick"] or 0) > 2000, 60, 0.2)


def put(s: Server, path: str, body: dict[str, Any]) -> dict[str, Any]:
    """A machine setting; one of the card's restarts the worker within the request (seconds on a loaded machine)."""
    r = s.client.put(path, json=body, headers=s.headers, timeout=120)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def check(s: Server, body: dict[str, Any]) -> dict[str, Any]:
    r = s.post("/api/v1/commissioning/tests", body)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def direction(s: Server, axis: str) -> dict[str, Any]:
    return check(s, {"test": "encoder_direction", "axis": axis})


def take_up_slack(s: Server) -> None:
    """Thread until the web is taut: a jog test pays yarn out or winds it in, and the web the virtual rig keeps
    threaded is then slack (a real rig is unthreaded for the tests and threaded afterwards); the run's tension
    build-up then starts from the threading tension, as docs/COMMISSIONING.md's first run does.
    Each request repeats the dead-man; one that lapsed meanwhile (a loaded machine) leaves the line stopping, and
    threading goes on once it is idle. Taut: the load cell reads ≥ 2/3 of the threading tension (0.3 N; its noise
    at rest is < 0.1 N) in three polls running."""
    taut = [0]

    def threaded_taut() -> bool:
        r = s.post("/api/v1/line/thread", {"direction": "forward"})
        if r.status_code == 409 and "stopping" in r.json()["detail"]:
            return False
        assert r.status_code == 202, r.text
        tension_n = s.get("/api/v1/line/values").json()["tension_meas_n"]
        taut[0] = taut[0] + 1 if tension_n is not None and tension_n >= 0.2 else 0
        return taut[0] >= 3

    wait_for("the web taut after threading", threaded_taut, 60, 0.1)
    s.wait_line("idle", 30)


def run_short(s: Server) -> dict[str, Any]:
    take_up_slack(s)
    r = s.post("/api/v1/line/start", {"recipe": RECIPE})
    assert r.status_code == 202, r.text
    return s.wait_run(r.json()["run_id"], "completed", 90)


def audit_rows(s: Server, action: str) -> list[dict[str, Any]]:
    return [a for a in s.get("/api/v1/audit", params={"limit": 1000}).json() if a["action"] == action]


def test_a_wrong_sign_encoder_is_caught_and_a_start_refused_until_verified_or_waived(idle: Server) -> None:
    s = idle
    checklist = s.get("/api/v1/commissioning/checklist").json()
    assert checklist["required"] and checklist["start_blocked_by"] == ["encoder_direction.unwinder",
                                                                       "encoder_direction.rewinder"]
    runs_before = s.get("/api/v1/runs").headers["X-Total-Count"]
    r = s.post("/api/v1/line/start", {"recipe": RECIPE})
    assert r.status_code == 409 and "encoder_direction.unwinder not verified (never checked)" in r.json()["detail"]
    assert s.get("/api/v1/runs").headers["X-Total-Count"] == runs_before, "a refused start stores nothing"

    wrong = direction(s, "unwinder")
    assert not wrong["passed"] and wrong["fix"] == {"encoder_sign_u": -1}
    assert "the encoder sign is wrong" in wrong["message"] and wrong["result"]["jog"]["moved_counts"] < -100
    assert direction(s, "rewinder")["passed"]
    r = s.post("/api/v1/line/start", {"recipe": RECIPE})
    assert r.status_code == 409 and "encoder_direction.unwinder not verified (failed" in r.json()["detail"]

    put(s, "/api/v1/machine-settings/commissioning-waiver",
        {"encoder_direction": True, "note": "first light: the unwinder is watched by hand"})
    (waived,) = audit_rows(s, "machine_settings.commissioning_waiver")
    assert waived["actor"] == "admin" and waived["result"] == "ok" and waived["old"] == {"version": 0, "value": None}
    assert waived["new"]["value"] == {"encoder_direction": True}
    r = s.post("/api/v1/line/start", {"recipe": RECIPE})
    assert r.status_code == 202, "a waived checklist lets a start go"
    # ... onto a rig whose unwinder counts backwards: the closed loop cannot hold the web (it trips or is stopped)
    assert s.run(r.json()["run_id"])["recipe_name"] == RECIPE
    recover(s)
    put(s, "/api/v1/machine-settings/commissioning-waiver", {"encoder_direction": False, "note": "fixing it"})
    assert s.post("/api/v1/line/start", {"recipe": RECIPE}).status_code == 409

    generation = s.health()["worker"]["generation"]
    fixed = adopt_card_settings(s, wrong["fix"])
    assert fixed["applied"] == "the control worker was restarted with it"
    assert s.health()["worker"]["generation"] == generation + 1
    settled(s)
    states = {i["item"]: i["state"] for i in s.get("/api/v1/commissioning/checklist").json()["items"]}
    assert states["encoder_direction.rewinder"] == "stale", "checked with the card's earlier settings"
    right = direction(s, "unwinder")
    assert right["passed"] and right["result"]["jog"]["moved_counts"] > 100 and right["quanser_version"] == 2
    assert direction(s, "rewinder")["passed"]
    checklist = s.get("/api/v1/commissioning/checklist").json()
    assert checklist["start_allowed"] and checklist["waiver"] is None
    assert run_short(s)["state"] == "completed"


def test_a_calibration_with_a_known_weight_corrects_a_2_pct_span_error_end_to_end(idle: Server) -> None:
    s = idle
    put(s, "/api/v1/machine-settings/commissioning-waiver", {"encoder_direction": True, "note": "calibration test"})

    def weight(load_n: float) -> None:
        r = s.post("/api/v1/commissioning/weight", {"weight_n": load_n})
        assert r.status_code == 200, r.text

    weight(0.0)
    zero = check(s, {"test": "loadcell_zero", "samples": 3000})
    weight(10.0)
    span = check(s, {"test": "loadcell_span", "known_load_n": 10.0, "samples": 3000})
    assert span["passed"] and span["result"]["zero_check_id"] == zero["id"], span
    gain = span["result"]["calibration"]["gain_n_per_v"]
    assert abs(gain / TRUE_GAIN_N_PER_V - 1.0) < 0.002
    weight(5.0)
    before = check(s, {"test": "loadcell_check", "known_load_n": 5.0, "samples": 3000})
    assert not before["passed"] and 1.8 < before["result"]["error_pct"] < 2.2, before  # the amplifier's 2 %

    r = s.post("/api/v1/calibrations", {"span_check_id": span["id"], "note": "10 N weight"})
    assert r.status_code == 201, r.text
    cal = r.json()
    assert cal["applied"].startswith("load-cell calibration in use") and cal["gain_n_per_v"] == gain
    after = check(s, {"test": "loadcell_check", "known_load_n": 5.0, "samples": 3000})
    assert after["passed"] and abs(after["result"]["error_pct"]) < 0.2, after
    assert after["result"]["calibration_version"] == cal["version"]
    stored = s.get(f"/api/v1/calibrations/{cal['id']}").json()
    assert stored["gain_n_per_v"] == gain and stored["span_check_id"] == span["id"]
    (adopted,) = [a for a in audit_rows(s, "calibration.adopt") if a["result"] == "ok"]
    assert adopted["new"]["id"] == cal["id"] and adopted["actor"] == "admin"

    weight(0.0)
    run = run_short(s)
    assert run["calibration_id"] == cal["id"], "the next run was started with it"
    weight(5.0)
    again = check(s, {"test": "loadcell_check", "known_load_n": 5.0, "samples": 3000})
    assert abs(again["result"]["error_pct"]) < 0.2, again
    weight(0.0)
    items = {i["item"]: i for i in s.get("/api/v1/commissioning/checklist").json()["items"]}
    assert items["loadcell_calibration"]["state"] == "verified" and items["loadcell_check"]["state"] == "verified"
    put(s, "/api/v1/machine-settings/commissioning-waiver", {"encoder_direction": False, "note": "done"})


def test_the_estop_input_opened_trips_a_running_line_with_its_cause_and_drops_the_drives(idle: Server) -> None:
    s = idle
    put(s, "/api/v1/machine-settings/commissioning-waiver", {"encoder_direction": True, "note": "e-stop test"})
    take_up_slack(s)
    r = s.post("/api/v1/line/start", {"recipe": "paper-fig9"})
    assert r.status_code == 202, r.text
    run_id = r.json()["run_id"]
    s.wait_line("running", 15)
    wait_for("drives enabled", lambda: s.health()["safety"]["drives_enabled"], 10)
    r = s.post("/api/v1/line/faults", {"kind": "estop_pressed"})
    assert r.status_code == 202 and r.json()["message"] == "E-stop pressed: the E-stop chain is open", r.text
    line = s.wait_line("tripped", 10, tripped_by="estop_input")
    assert line["trip"]["code"] == 24 and line["trip"]["evidence"]["signal"] == "estop_input"
    assert line["trip"]["evidence"]["level"] == 0 and line["trip"]["evidence"]["state"] == "running"
    assert s.health()["safety"] == {"estop_input": "open", "drives_enabled": False, "missing": []}
    io = {sig["name"]: sig for sig in s.get("/api/v1/line/io").json()["signals"]}
    assert io["estop_input"]["asserted"] is False and io["drive_enable_unwinder"]["asserted"] is False
    assert io["alarm_lamp"]["asserted"] is True
    (alarm,) = [a for a in s.get("/api/v1/alarms").json() if a["kind"] == "estop_input" and a["run_id"] == run_id]
    assert alarm["active"] and alarm["values"]["safety_input"]["signal"] == "estop_input"
    assert s.wait_run(run_id, "tripped", 15)["trip_cause"] == "estop_input"
    assert s.post(f"/api/v1/alarms/{alarm['id']}/ack", {"comment": "released"}).status_code == 200
    r = s.post("/api/v1/line/reset")
    assert r.status_code == 409 and "the E-stop chain is open" in r.json()["detail"], r.text
    assert s.post("/api/v1/line/faults", {"kind": "estop_pressed", "clear": True}).status_code == 202
    wait_for("the E-stop chain closed", lambda: s.health()["safety"]["estop_input"] == "closed", 10)
    assert s.post("/api/v1/line/reset").status_code == 202
    s.wait_line("idle", 10)
    put(s, "/api/v1/machine-settings/commissioning-waiver", {"encoder_direction": False, "note": "done"})


def test_a_forced_drive_enable_shows_on_the_io_view_and_lapses_unless_repeated(idle: Server) -> None:
    s = idle
    body = {"output": "drive_enable_rewinder", "on": True, "confirm": "drive_enable_rewinder", "hold_s": 1.0}
    r = s.post("/api/v1/commissioning/force", body)
    assert r.status_code == 200, r.text
    wait_for("the enable forced on", lambda: s.health()["safety"]["drives_enabled"], 5)
    view = s.get("/api/v1/line/io").json()
    assert [f["output"] for f in view["forced"]] == ["drive_enable_rewinder"]
    assert {sig["name"]: sig["asserted"] for sig in view["signals"]}["drive_enable_rewinder"] is True
    wait_for("the force lapsed", lambda: not s.health()["safety"]["drives_enabled"], 10)
    assert s.get("/api/v1/line/io").json()["forced"] == []


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return client_certificate(tmp_path_factory.mktemp("client-pki"))


@pytest.mark.anyio
async def test_opc_ua_estop_trips_the_line_and_shows_the_live_safety_inputs(idle: Server,
                                                                            certs: tuple[Path, Path]) -> None:
    s = idle
    endpoint = s.health()["opcua"]["endpoint"]
    async with session(endpoint, certs, *VIEWER) as client:
        assert await wait_value(client, "EStopInput", {"closed"}, 5.0) == "closed"
        assert await read(client, "EStopInputClosed") is True and await read(client, "DriveReadyUnwinder") is True
        assert await read(client, "SafetyMissing") == "" and await read(client, "DrivesEnabled") is False
        r = s.post("/api/v1/line/faults", {"kind": "estop_pressed"})
        assert r.status_code == 202
        assert await wait_value(client, "EStopInputClosed", {False}, 5.0) is False
        assert await read(client, "EStopInput") == "open"
        s.post("/api/v1/line/faults", {"kind": "estop_pressed", "clear": True})
        assert await wait_value(client, "EStopInputClosed", {True}, 5.0) is True
        _reset(s, "estop_input")
        await (await line_node(client)).call_method("2:EStop")  # a viewer: any authenticated user may stop it
        assert await wait_value(client, "State", {"tripped"}, 10.0) == "tripped"
        assert await wait_value(client, "TripCause", {"estop"}, 5.0) == "estop"
    assert s.line()["trip"]["kind"] == "estop"
    (call,) = [a for a in audit_rows(s, "line.estop") if a["method"] == "OPCUA"]
    assert call["actor"] == VIEWER[0] and call["status_code"] == 202
    _reset(s, "estop")


def _reset(s: Server, kind: str) -> None:
    """Acknowledge the trip's alarms and reset the line."""
    line = s.wait_line("tripped", 10, tripped_by=kind)
    assert line["trip"]["kind"] == kind
    for a in s.get("/api/v1/alarms").json():
        if not a["acknowledged"]:
            s.post(f"/api/v1/alarms/{a['id']}/ack", {"comment": "test"})
    wait_for("reset accepted", lambda: s.post("/api/v1/line/reset").status_code == 202, 10, 0.2)
    s.wait_line("idle", 10)
