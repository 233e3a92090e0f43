"""The data of ``state`` and ``run`` events (pure)."""

from __future__ import annotations

import datetime as dt

import pytest

from backend.db.models import Run
from backend.services.line import LineSnapshot, TripInfo, WorkerHealth
from backend.services.line_events import run_event_data, state_cause, state_event_data


@pytest.mark.parametrize(("state", "command", "worker_cause", "trip", "cause"), [
    ("starting", "start", None, None, "start"),
    ("running", "start", None, None, "start"),
    ("running", None, None, None, "running"),
    ("stopping", "stop", "stopped", None, "stop"),
    ("stopping", None, "completed", None, "profile_end"),
    ("idle", None, "completed", None, "completed"),
    ("idle", None, "stopped", None, "stopped"),
    ("idle", "reset", "", None, "reset"),
    ("idle", "start", "", None, "idle"),  # a start that never ran: not its effect
    ("tripped", "start", None, "yarn_break", "yarn_break"),
    ("tripped", None, None, None, "tripped"),
])
def test_state_cause(state: str, command: str | None, worker_cause: str | None, trip: str | None, cause: str) -> None:
    assert state_cause(state, command=command, worker_cause=worker_cause, trip_kind=trip) == cause


def test_state_and_run_event_data() -> None:
    at = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)
    snap = LineSnapshot(state="tripped", run_id=None, plant="sim", worker=WorkerHealth(alive=True, pid=7),
                        trip=TripInfo(kind="estop", cause="Emergency stop pressed", at=at, code=20))
    assert state_event_data(snap, previous="running", cause="estop", run_id=4) == {
        "state": "tripped", "previous": "running", "cause": "estop", "detail": None, "run_id": 4, "recipe": None,
        "recipe_version": None, "trip": {"kind": "estop", "cause": "Emergency stop pressed",
                                         "at": "2026-01-02T03:04:05Z", "code": 20}, "worker_alive": True}
    run = Run(id=4, line_id="line-1", recipe_name="paper-fig8", recipe_version=2, state="tripped", plant="sim",
              started_at=at, ended_at=at, started_by="op", trip_cause="estop", summary={"records_stored": 10})
    assert run_event_data(run, "ended") == {
        "action": "ended", "id": 4, "line_id": "line-1", "recipe_name": "paper-fig8", "recipe_version": 2,
        "state": "tripped",
        "plant": "sim", "started_at": "2026-01-02T03:04:05Z", "ended_at": "2026-01-02T03:04:05Z", "started_by": "op",
        "trip_cause": "estop", "model_id": None, "summary": {"records_stored": 10}, "order_id": None, "lot_id": None,
        "material": None, "operator": None, "production": None}
