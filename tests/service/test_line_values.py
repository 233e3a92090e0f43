"""``GET /api/v1/line/values`` over ASGI (no worker), and the snapshot it is built from.

The values moving while a real worker runs: ``test_opcua_serve.py::test_line_values_move_while_running``.
"""

from __future__ import annotations

import datetime as dt

import httpx
import pytest

from backend.roles import Role
from backend.services.line import NoWorkerLineService
from backend.services.line_values import STALE_AFTER_S, VALUE_FIELDS, LineValuesReader
from backend.services.stream import LatestRecord, StreamHub
from control_core.runtime.telemetry import empty_records

pytestmark = pytest.mark.anyio


async def test_values_need_a_viewer_and_say_when_nothing_is_live(
        client: httpx.AsyncClient, headers: dict[Role, dict[str, str]]) -> None:
    r = await client.get("/api/v1/line/values")
    assert r.status_code == 401, r.text
    assert "not authenticated" in r.json()["detail"]
    r = await client.get("/api/v1/line/values", headers=headers[Role.VIEWER])
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["state"] == "idle" and body["live"] is False
    assert body["run_id"] is None and body["recipe"] is None and body["tick"] is None
    assert all(body[name] is None for name in VALUE_FIELDS)
    assert set(VALUE_FIELDS) | {"state", "run_id", "recipe", "recipe_version", "model_id", "tick", "t_s",
                                "source_timestamp", "live", "age_s", "trip_cause", "fault_bits",
                                "worker_t_s"} == set(body)


async def test_values_schema_is_declared(client: httpx.AsyncClient) -> None:
    doc = (await client.get("/api/v1/openapi.json")).json()
    op = doc["paths"]["/api/v1/line/values"]["get"]
    assert op["x-min-role"] == "viewer"
    ref = op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
    schema = doc["components"]["schemas"][ref.rsplit("/", 1)[-1]]
    assert {"tension_est_n", "tension_meas_n", "omega_u_rad_s", "radius_r_m", "source_timestamp"} <= set(
        schema["properties"])
    assert "[N]" in schema["properties"]["tension_est_n"]["description"]


def test_reader_takes_the_hubs_newest_record_and_marks_old_ones_not_live() -> None:
    hub = StreamHub(lambda: None, lambda: 0)  # not started: the test plays the reader thread
    now = [1_800_000_000.0]
    reader = LineValuesReader(NoWorkerLineService(), lambda: hub, clock=lambda: now[0])
    record = empty_records(1)[0]
    record["tick"], record["t_s"], record["tension_est_n"], record["tension_meas_n"] = 4242, 4.242, 1.25, 1.31
    record["radius_u_m"], record["omega_r_rad_s"] = 0.085, -12.5
    hub.latest, hub.live = LatestRecord(record, now[0] - 0.01), True
    v = reader.read()
    assert v.live and v.tick == 4242 and v.worker_t_s == pytest.approx(4.242)
    assert v.t_s is None  # the tick belongs to no run
    assert v.values["tension_est_n"] == 1.25 and v.values["tension_meas_n"] == pytest.approx(1.31)
    assert v.values["radius_u_m"] == pytest.approx(0.085) and v.values["omega_r_rad_s"] == -12.5
    assert v.source_timestamp == dt.datetime.fromtimestamp(now[0] - 0.01, dt.UTC)
    assert v.age_s == pytest.approx(0.01)
    now[0] += STALE_AFTER_S + 0.1
    assert reader.read().live is False  # the same record, too old now
    hub.live = False
    now[0] -= STALE_AFTER_S
    assert reader.read().live is False  # the hub is not attached to a ring
    record["tension_est_n"] = float("nan")
    assert reader.read().values["tension_est_n"] is None  # JSON has no NaN


def test_values_t_s_is_run_time_as_in_run_telemetry() -> None:
    hub = StreamHub(lambda: None, lambda: 0)
    asked: list[int] = []

    def origin(run_id: int) -> int | None:
        asked.append(run_id)
        return 4000 if len(asked) > 1 else None  # the run's first block is stored at the second read

    reader = LineValuesReader(NoWorkerLineService(), lambda: hub, clock=lambda: 0.0, run_origin=origin)
    record = empty_records(1)[0]
    record["tick"], record["t_s"], record["run_id"] = 4242, 4.242, 7
    hub.latest, hub.live = LatestRecord(record, 0.0), True
    assert reader.read().t_s is None
    assert reader.read().t_s == pytest.approx(0.242) and reader.read().worker_t_s == pytest.approx(4.242)
    assert asked == [7, 7], "found once, then cached"
