"""The recorder on a real in-process telemetry ring and a real SQLite file (no worker process): what it
stores, and how it survives database errors and overruns. Also the line's refusals that need no worker."""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.migrate import upgrade_head
from backend.db.models import Run
from backend.db.session import make_engine, make_sessionmaker
from backend.services import history
from backend.services.alarming.records import AlarmFilter, list_alarms
from backend.services.line_worker import WorkerLineService
from backend.services.recorder import BlockWriter, Recorder
from backend.services.supervisor import Supervisor, WorkerConfig, WorkerStartError
from control_core.errors import InterlockError
from control_core.plant.faults import FaultKind
from control_core.runtime.shm import SegmentNames, TelemetryRing, cleanup, segment_names
from control_core.runtime.telemetry import LineState, empty_records


@dataclass
class FakeSource:
    """The supervisor as the recorder sees it."""

    names: SegmentNames
    generation: int = 1
    alive: bool = True

    @property
    def segment_names(self) -> SegmentNames | None:
        return self.names


@pytest.fixture
def sessions(db_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(db_url)
    upgrade_head(engine)
    factory = make_sessionmaker(engine)
    with factory() as s:
        s.add_all([Run(id=i, recipe_name="x", recipe_version=1, recipe_snapshot={}, state="running") for i in (1, 2)])
        s.commit()
    yield factory
    engine.dispose()


@pytest.fixture
def ring() -> Iterator[TelemetryRing]:
    names = segment_names(f"r2rtest{os.getpid()}{uuid.uuid4().hex[:6]}")
    r = TelemetryRing.create(names.ring, 4096)
    yield r
    r.close()
    cleanup(names.all())


def publish(ring: TelemetryRing, first_tick: int, n: int, run_id: int) -> None:
    rec = empty_records(1)
    for k in range(first_tick, first_tick + n):
        rec["tick"], rec["t_s"], rec["run_id"] = k, k * 1e-3, run_id
        rec["state"] = int(LineState.RUNNING if run_id else LineState.IDLE)
        ring.write(rec)


class Alarms:
    def __init__(self) -> None:
        self.raised: list[tuple[str, str, str, dict[str, Any]]] = []
        self.cleared: list[str] = []

    def sink(self, kind: str, message: str, priority: str, values: dict[str, Any]) -> None:
        self.raised.append((kind, message, priority, values))


def source_for(ring: TelemetryRing) -> FakeSource:
    return FakeSource(segment_names(ring.name.removesuffix("_ring")))


def test_every_run_record_is_stored_and_idle_records_are_not(sessions: sessionmaker[Session],
                                                             ring: TelemetryRing) -> None:
    rec = Recorder(sessions, source_for(ring))
    rec.start()
    try:
        publish(ring, 0, 300, 0)  # idle: live only
        publish(ring, 300, 2500, 1)
        publish(ring, 2800, 100, 0)
        publish(ring, 2900, 700, 2)
        assert rec.flush(5.0)
        stats = rec.stats()
    finally:
        rec.stop()
    assert stats.stored_records == 3200 and stats.skipped_records == 0 and stats.pending_records == 0
    with sessions() as s:
        one = history.load(s, 1, 0, 10**9, ("tick", "t_s"), origin_tick=300)
        assert np.array_equal(one["tick"], np.arange(300, 2800)) and one["t_s"][0] == 0.0
        assert BlockWriter(sessions).stored_records(2) == 700


def test_a_database_error_raises_an_alarm_and_the_samples_are_written_later(
        sessions: sessionmaker[Session], ring: TelemetryRing, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = Alarms()
    rec = Recorder(sessions, source_for(ring), on_alarm=seen.sink, on_clear=seen.cleared.append)
    real_write = rec.writer.write
    failures = [2]

    def flaky(blocks: Any, chunks: Any = ()) -> Any:
        if failures[0]:
            failures[0] -= 1
            raise OperationalError("INSERT INTO telemetry_blocks", {}, Exception("database is locked"))
        return real_write(blocks, chunks)

    monkeypatch.setattr(rec.writer, "write", flaky)
    rec.start()
    try:
        publish(ring, 0, 1500, 1)
        assert not rec.flush(2.0), "the first write fails: not everything is in the database yet"
        assert [a[0] for a in seen.raised] == ["db_error"] and seen.raised[0][2] == "high"
        assert "database is locked" in seen.raised[0][1]
        publish(ring, 1500, 500, 1)
        assert rec.flush(5.0) or rec.flush(5.0)  # the retry after back-off succeeds
        stats = rec.stats()
    finally:
        rec.stop()
    assert stats.db_errors == 2 and stats.stored_records == 2000 and stats.dropped_records == 0
    assert seen.cleared == ["db_error"] and len(seen.raised) == 1, "one alarm per episode"
    with sessions() as s:
        assert history.summarize_run(s, 1)["gaps"] == 0


def test_an_overrun_is_counted_and_raises_recorder_lag(sessions: sessionmaker[Session], ring: TelemetryRing,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    seen = Alarms()
    rec = Recorder(sessions, source_for(ring), on_alarm=seen.sink)
    real_write = rec.writer.write
    in_write, release = threading.Event(), threading.Event()

    def stalled(blocks: Any, chunks: Any = ()) -> Any:  # a database that stalls the recorder's thread
        in_write.set()
        release.wait(10.0)
        return real_write(blocks, chunks)

    monkeypatch.setattr(rec.writer, "write", stalled)
    rec.start()
    try:
        publish(ring, 0, 100, 1)
        assert in_write.wait(5.0)
        publish(ring, 100, 10_000, 1)  # 2.4 × the ring's capacity while the recorder cannot read
        release.set()
        assert rec.flush(5.0)
        stats = rec.stats()
    finally:
        rec.stop()
    assert stats.skipped_records > 0 and stats.stored_records + stats.skipped_records == 10_100
    assert seen.raised[0][0] == "recorder_lag" and seen.raised[0][3]["skipped_records"] == stats.skipped_records
    with sessions() as s:
        assert history.summarize_run(s, 1)["gaps"] == 1, "the lost stretch shows as a gap, never as fake data"


def test_a_lost_worker_s_ring_is_drained_before_the_recorder_lets_go(sessions: sessionmaker[Session],
                                                                    ring: TelemetryRing) -> None:
    source = source_for(ring)
    rec = Recorder(sessions, source)
    rec.start()
    try:
        publish(ring, 0, 800, 1)
        source.alive = False  # as the supervisor reports a dead worker
        assert rec.flush(5.0)
        assert not rec.stats().attached
    finally:
        rec.stop()
    assert BlockWriter(sessions).stored_records(1) == 800


def test_line_refusals_that_need_no_worker(sessions: sessionmaker[Session]) -> None:
    sup = Supervisor(WorkerConfig(plant="quanser"))  # never started: no worker process
    line = WorkerLineService(sessions, sup, Recorder(sessions, sup), plant="quanser")
    with pytest.raises(InterlockError, match="only possible on the simulated plant"):
        line.inject_fault(FaultKind.YARN_BREAK)
    with pytest.raises(InterlockError, match="stop refused: control worker not running"):
        line.stop()
    with pytest.raises(InterlockError, match="reset refused: the line is idle, not tripped"):
        line.reset()
    line.estop()  # no worker: no drive is powered, the e-stop is accepted
    assert line.state().state == "idle" and line.worker_health().alive is False


def test_a_worker_that_cannot_start_trips_the_line_and_reset_says_why(sessions: sessionmaker[Session],
                                                                      tmp_path: Path) -> None:
    log = tmp_path / "worker.log"
    sup = Supervisor(WorkerConfig(python="/bin/false", log_path=log))  # exits at once, publishes nothing
    rec = Recorder(sessions, sup)
    line = WorkerLineService(sessions, sup, rec, plant="sim")
    sup.start()
    try:
        deadline = time.monotonic() + 5.0
        while line.state().trip is None and time.monotonic() < deadline:
            time.sleep(0.02)
        snap = line.state()
        assert snap.state == "tripped" and snap.trip is not None and snap.trip.kind == "worker_lost"
        assert snap.worker.alive is False and "during start-up" in (snap.worker.detail or "")
        with sessions() as s:
            (alarm,) = list_alarms(s, AlarmFilter("active"), limit=10, offset=0)[0]
            assert alarm.kind == "worker_lost" and alarm.message.startswith("Control worker could not be started")
            with pytest.raises(InterlockError, match=f"acknowledge alarm {alarm.id} \\(worker_lost\\)"):
                line.reset()
            line.alarms.acknowledge(alarm.id, "tester", None)
        with pytest.raises(WorkerStartError, match="exited with code 1 during start-up"):
            line.reset()
        assert line.state().state == "tripped", "a failed restart leaves the trip latched"
    finally:
        sup.shutdown()
