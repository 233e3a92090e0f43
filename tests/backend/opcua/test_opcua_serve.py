"""The OPC UA server of a real ``r2r serve`` (real worker at 1 kHz, real SQLite), with asyncua's own
client over Basic256Sha256 SignAndEncrypt; users are made through the REST API as admin. One server for
the module; every test starts and ends with the line idle. Also ``GET /line/values`` on that server."""

from __future__ import annotations

import asyncio
import datetime as dt
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from canary import secret
from opcua_helpers import Changes, client_certificate, line_node, read, session, wait_value
from worker_helpers import Server, wait_for

pytestmark = pytest.mark.anyio

OPERATOR, VIEWER = ("op1", secret("operator-password-1")), ("view1", secret("viewer-password-1"))
DESIGN_NAMES = ("Tension_N", "TensionSetpoint_N", "OmegaUnwinder_rad_s", "OmegaRewinder_rad_s", "RadiusUnwinder_m",
                "RadiusRewinder_m", "State", "Recipe")  # docs/DESIGN.md §3.5


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("opcua") / "data", opcua=True)
    try:
        s.wait_ready()
        for (name, password), role in ((OPERATOR, "operator"), (VIEWER, "viewer")):
            r = s.client.post("/api/v1/users", json={"username": name, "password": password, "role": role},
                              headers=s.headers)
            assert r.status_code == 201, r.text
        yield s
    finally:
        code = s.stop()
        assert code in (0, -signal.SIGTERM), s.output()


@pytest.fixture(scope="module")
def endpoint(server: Server) -> str:
    opcua = server.health()["opcua"]
    assert opcua["enabled"] and opcua["running"], opcua
    url: str = opcua["endpoint"]
    return url


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return client_certificate(tmp_path_factory.mktemp("client-pki"))


@pytest.fixture
def idle(server: Server) -> Iterator[Server]:
    """The line is idle before and after the test."""
    assert server.line()["state"] == "idle"
    yield server
    if server.line()["state"] in ("starting", "running"):
        server.post("/api/v1/line/stop")
    server.wait_line("idle", 15)


def test_health_reports_the_endpoint_and_only_signed_policies(server: Server, endpoint: str) -> None:
    opcua = server.health()["opcua"]
    assert endpoint.startswith("opc.tcp://127.0.0.1:") and endpoint.endswith("/r2r")
    assert "Basic256Sha256/SignAndEncrypt" in opcua["security_policies"]
    assert "Basic256Sha256/Sign" in opcua["security_policies"]
    assert "None" not in opcua["security_policies"] and opcua["anonymous"] is False
    key = server.data_dir / "opcua" / "server-key.pem"
    assert (key.stat().st_mode & 0o777) == 0o600, oct(key.stat().st_mode)
    assert ((server.data_dir / "opcua" / "server-cert.der").stat().st_mode & 0o777) == 0o600


async def test_browse_the_line_object(endpoint: str, certs: tuple[Path, Path]) -> None:
    async with session(endpoint, certs, *VIEWER) as client:
        assert await client.get_namespace_index("urn:r2r-supervisor") == 2
        objects = await client.nodes.objects.get_children()
        line = await line_node(client)
        assert line.nodeid in [n.nodeid for n in objects]
        assert line.nodeid == ua.NodeId("Line", 2)
        children = {(await n.read_browse_name()).Name: n for n in await line.get_children()}
        assert set(DESIGN_NAMES) | {"Start", "Stop", "Reset"} <= set(children)
        for name in DESIGN_NAMES:
            assert children[name].nodeid == ua.NodeId(f"Line.{name}", 2), name  # stable string node ids
        line_type = client.get_node(await line.read_type_definition())
        assert (await line_type.read_browse_name()).Name == "LineType"
        tension = children["Tension_N"]
        assert await tension.read_type_definition() == ua.NodeId(ua.ObjectIds.AnalogItemType)
        assert await tension.read_data_type() == ua.NodeId(ua.ObjectIds.Double)
        units = await (await tension.get_child("0:EngineeringUnits")).read_value()
        assert (units.UnitId, units.DisplayName.Text) == (5129559, "N")  # UNECE "NEW"
        eu_range = await (await tension.get_child("0:EURange")).read_value()
        assert (eu_range.Low, eu_range.High) == (0.0, 50.0)
        radius_units = await (await children["RadiusRewinder_m"].get_child("0:EngineeringUnits")).read_value()
        assert radius_units.DisplayName.Text == "m"
        args = await (await children["Start"].get_child("0:InputArguments")).read_value()
        assert [a.Name for a in args] == ["recipe"]


async def test_anonymous_and_wrong_passwords_are_refused(endpoint: str, certs: tuple[Path, Path]) -> None:
    for user, password in ((None, None), (OPERATOR[0], secret("not-the-password")), ("nobody", secret("whatever-1"))):
        with pytest.raises(ua.UaError):
            async with session(endpoint, certs, user, password):
                pass


async def test_no_unsecured_endpoint(endpoint: str, certs: tuple[Path, Path]) -> None:
    async with session(endpoint, certs, *VIEWER) as client:
        endpoints = await client.get_endpoints()
    modes = {e.SecurityMode for e in endpoints}
    assert ua.MessageSecurityMode.None_ not in modes
    assert {ua.MessageSecurityMode.Sign, ua.MessageSecurityMode.SignAndEncrypt} <= modes
    with pytest.raises((ua.UaError, OSError, asyncio.TimeoutError)):
        async with session(endpoint, None, *VIEWER):
            pass


async def test_live_tension_changes_and_a_subscription_gets_at_least_10_hz(
        idle: Server, endpoint: str, certs: tuple[Path, Path]) -> None:
    async with session(endpoint, certs, *OPERATOR) as client:
        run_id = await (await line_node(client)).call_method("2:Start", "paper-fig9")
        assert run_id == idle.line()["run_id"]
        assert await wait_value(client, "State", {"running"}, 5.0) == "running"
        assert await read(client, "Recipe") == "paper-fig9" and await read(client, "RunId") == run_id
        tension = await line_node(client, "Tension_N")
        first = await tension.read_data_value()
        await asyncio.sleep(0.3)
        second = await tension.read_data_value()
        assert first.StatusCode.is_good() and second.StatusCode.is_good()
        assert second.Value.Value != first.Value.Value
        assert second.SourceTimestamp > first.SourceTimestamp
        age_s = (dt.datetime.now(dt.UTC) - second.SourceTimestamp).total_seconds()
        assert 0 <= age_s < 1.0, age_s  # the tick's time, not the server's start or the epoch
        assert 0.0 < second.Value.Value < 50.0

        changes = Changes()
        sub = await client.create_subscription(ua.CreateSubscriptionParameters(
            RequestedPublishingInterval=50, RequestedLifetimeCount=1000, RequestedMaxKeepAliveCount=20,
            MaxNotificationsPerPublish=10000, Priority=0), changes)
        await sub.subscribe_data_change(tension, queuesize=100, sampling_interval=0)
        await asyncio.sleep(0.5)  # the initial value, and the subscription in step
        changes.values.clear()
        await asyncio.sleep(2.0)
        got = list(changes.values)  # a snapshot: notifications go on arriving until the delete
        n = len(got)
        await sub.delete()
        print(f"Tension_N data changes in 2.0 s: {n} ({n / 2.0:.1f} Hz)")
        assert n >= 20, f"{n} data changes in 2 s: below 10 Hz"
        stamps = [v.SourceTimestamp for v in got]
        assert stamps == sorted(stamps) and len(set(stamps)) == n  # each change is a new tick

        await (await line_node(client)).call_method("2:Stop")
        assert await wait_value(client, "State", {"stopping", "idle"}, 5.0) in ("stopping", "idle")
        assert (await read(client, "LastCommandResult")).startswith("Stop by op1:")
    run = idle.wait_run(run_id, "stopped", 30, summary=False)
    assert run["started_by"] == OPERATOR[0]


async def test_start_as_viewer_is_refused_and_changes_nothing(idle: Server, endpoint: str,
                                                              certs: tuple[Path, Path]) -> None:
    runs_before = idle.get("/api/v1/runs").headers["X-Total-Count"]
    async with session(endpoint, certs, *VIEWER) as client:
        assert await read(client, "State") == "idle"  # a viewer may read
        line = await line_node(client)
        for method, args in (("2:Start", ("paper-fig9",)), ("2:Stop", ()), ("2:Reset", ())):
            with pytest.raises(ua.uaerrors.BadUserAccessDenied):
                await line.call_method(method, *args)
        assert "requires role operator or higher; view1 is viewer" in await read(client, "LastCommandResult")
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):  # and nobody may write a tag
            await (await line_node(client, "State")).write_value("running")
    assert idle.line()["state"] == "idle"
    assert idle.get("/api/v1/runs").headers["X-Total-Count"] == runs_before
    audit = [a for a in idle.get("/api/v1/audit").json() if a["method"] == "OPCUA"]
    denied = [a for a in audit if a["actor"] == VIEWER[0]]
    assert {a["path"] for a in denied} >= {"opc.tcp Line.Start", "opc.tcp Line.Stop", "opc.tcp Line.Reset"}
    assert {(a["result"], a["status_code"]) for a in denied} == {("denied", 403)}


async def test_operator_commands_the_line_state_forbids_are_refused(idle: Server, endpoint: str,
                                                                     certs: tuple[Path, Path]) -> None:
    async with session(endpoint, certs, *OPERATOR) as client:
        line = await line_node(client)
        with pytest.raises(ua.uaerrors.BadInvalidState):
            await line.call_method("2:Stop")  # the line is idle
        assert "stop refused: the line is idle" in await read(client, "LastCommandResult")
        with pytest.raises(ua.uaerrors.BadNotFound):
            await line.call_method("2:Start", "no-such-recipe")
        with pytest.raises(ua.uaerrors.BadInvalidArgument):
            await line.call_method("2:Start", "x" * 81)
        assert "recipe: must be a recipe name of 1 to 80 characters" in await read(client, "LastCommandResult")
    assert idle.line()["state"] == "idle"


async def test_a_trip_shows_in_state_and_trip_cause_until_reset(idle: Server, endpoint: str,
                                                                certs: tuple[Path, Path]) -> None:
    async with session(endpoint, certs, *OPERATOR) as client:
        line = await line_node(client)
        events = Changes()
        sub = await client.create_subscription(50, events)
        await sub.subscribe_events(line, ua.ObjectIds.AlarmConditionType)
        await line.call_method("2:Start", "paper-fig9")
        await wait_value(client, "State", {"running"}, 5.0)
        r = idle.post("/api/v1/line/faults", {"kind": "yarn_break"})
        assert r.status_code == 202, r.text
        assert await wait_value(client, "State", {"tripped"}, 5.0) == "tripped"
        assert await wait_value(client, "TripCause", {"yarn_break"}, 5.0) == "yarn_break"
        alarm = wait_for("yarn_break alarm", lambda: [a for a in idle.get("/api/v1/alarms").json()
                                                      if a["kind"] == "yarn_break" and a["active"]], 5.0)[0]
        # the alarm manager's own event reaches the OPC UA client as an AlarmConditionType event
        raised = await next_condition(events, alarm["id"], lambda e: getattr(e, "AckedState/Id") is False)
        assert (raised.ConditionName, raised.Severity, getattr(raised, "ActiveState/Id"), raised.Retain) == (
            "yarn_break", 700, True, True)
        assert idle.post(f"/api/v1/alarms/{alarm['id']}/ack", {"comment": "test"}).status_code == 200
        acked = await next_condition(events, alarm["id"], lambda e: getattr(e, "AckedState/Id") is True)
        assert acked.ConditionName == "yarn_break"
        await line.call_method("2:Reset")
        assert await wait_value(client, "State", {"idle"}, 10.0) == "idle"
        assert await read(client, "TripCause") == ""
        cleared = await next_condition(events, alarm["id"], lambda e: getattr(e, "ActiveState/Id") is False)
        assert (getattr(cleared, "AckedState/Id"), cleared.Retain) == (True, False)  # cleared and acked: gone
        await sub.delete()


async def next_condition(events: Changes, alarm_id: int, match: Any, deadline_s: float = 5.0) -> Any:
    """The first condition event of alarm ``alarm_id`` that ``match`` accepts, within the deadline."""
    node = ua.NodeId(f"Line.Alarm.{alarm_id}", 2)
    end = asyncio.get_running_loop().time() + deadline_s
    while True:
        for e in events.events:
            if e.NodeId == node and match(e):
                return e
        seen = [(e.ConditionName, getattr(e, "ActiveState/Id"), getattr(e, "AckedState/Id")) for e in events.events]
        assert asyncio.get_running_loop().time() < end, f"no matching event for alarm {alarm_id}; saw {seen}"
        await asyncio.sleep(0.05)


def test_line_values_move_while_running(idle: Server) -> None:
    r = idle.client.get("/api/v1/line/values")
    assert r.status_code == 401, r.text
    assert idle.post("/api/v1/line/start", {"recipe": "paper-fig9"}).status_code == 202
    idle.wait_line("running", 5)

    def sample() -> dict[str, Any]:
        r = idle.get("/api/v1/line/values")
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        return body

    a = sample()

    def newer() -> dict[str, Any] | None:
        v = sample()
        return v if v["tick"] > a["tick"] + 50 else None

    b = wait_for("values of a later tick", newer, 5.0)
    for v in (a, b):
        assert v["state"] == "running" and v["recipe"] == "paper-fig9" and v["live"] is True
        assert v["run_id"] == idle.line()["run_id"] and v["recipe_version"] == 1
        assert v["model_id"], v
        line_model = idle.line()["model_id"]
        assert isinstance(line_model, int) and v["monitor_model_id"] == line_model and v["model_id"] == str(line_model)
        assert 0 < v["tension_est_n"] < 50 and 0 < v["tension_ref_n"] <= 50
        assert v["radius_u_m"] > 0 and v["radius_r_m"] > 0
        assert v["age_s"] < 0.5
        stamp = dt.datetime.fromisoformat(v["source_timestamp"])
        assert stamp.tzinfo is not None and abs((dt.datetime.now(dt.UTC) - stamp).total_seconds()) < 2.0
    assert b["worker_t_s"] > a["worker_t_s"]
    assert b["t_s"] is not None and 0 < b["t_s"] < b["worker_t_s"], b  # run time, from the run's first tick
    if a["t_s"] is not None:
        assert b["t_s"] - a["t_s"] == pytest.approx(b["worker_t_s"] - a["worker_t_s"], abs=1e-6)
    # the load cell moves: a later reading differs (two readings 50 ticks apart are equal ≈ 1 % of the time: the
    # noise, σ ≈ 0.05 N, quantised to the ADC's 1.5 mN — so wait for one that differs rather than compare one pair)
    wait_for("a different load-cell reading", lambda: sample()["tension_meas_n"] != a["tension_meas_n"], 5.0)
    assert dt.datetime.fromisoformat(b["source_timestamp"]) > dt.datetime.fromisoformat(a["source_timestamp"])


async def test_a_trip_acknowledged_on_its_condition_is_reset_without_rest(idle: Server, endpoint: str,
                                                                          certs: tuple[Path, Path]) -> None:
    """Done-when of issue 24: Acknowledge on the yarn break's condition node with a comment, then Reset, both over
    OPC UA; the REST record shows who acknowledged and the comment."""
    async with session(endpoint, certs, *OPERATOR) as client:
        line = await line_node(client)
        events = Changes()
        sub = await client.create_subscription(50, events)
        await sub.subscribe_events(line, ua.ObjectIds.AlarmConditionType)
        await line.call_method("2:Start", "paper-fig9")
        await wait_value(client, "State", {"running"}, 5.0)
        assert idle.post("/api/v1/line/faults", {"kind": "yarn_break"}).status_code == 202
        assert await wait_value(client, "State", {"tripped"}, 5.0) == "tripped"
        alarm = wait_for("yarn_break alarm", lambda: [a for a in idle.get("/api/v1/alarms").json()
                                                      if a["kind"] == "yarn_break" and a["active"]], 5.0)[0]
        raised = await next_condition(events, alarm["id"], lambda e: getattr(e, "AckedState/Id") is False)
        condition = client.get_node(raised.NodeId)
        assert await (await condition.get_child("0:ConditionName")).read_value() == "yarn_break"
        with pytest.raises(ua.uaerrors.BadInvalidState):  # not acknowledged yet: the reset is refused
            await line.call_method("2:Reset")
        await condition.call_method("0:Acknowledge", ua.Variant(raised.EventId, ua.VariantType.ByteString),
                                    ua.LocalizedText("knot in the yarn, tied in"))
        await next_condition(events, alarm["id"], lambda e: getattr(e, "AckedState/Id") is True)
        await line.call_method("2:Reset")
        assert await wait_value(client, "State", {"idle"}, 10.0) == "idle"
        await sub.delete()
    record = idle.get(f"/api/v1/alarms/{alarm['id']}").json()
    assert (record["acked_by"], record["ack_comment"]) == ("op1", "knot in the yarn, tied in")
