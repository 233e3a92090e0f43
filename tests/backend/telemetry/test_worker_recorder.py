"""The recorder on a real in-process telemetry ring and a real SQLite file (no worker process), wired as
the service wires it (a lossless consumer of the telemetry reader): what it stores, and how it survives
database errors and overruns."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker
from telemetry_helpers import publish, recording, source_for

from backend.db.tables import Run
from backend.historian import history
from backend.telemetry.reader import TelemetryReader
from backend.telemetry.recorder import BlockWriter, Recorder
from control_core.runtime.shm import TelemetryRing


@pytest.fixture
def sessions(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    with sessions() as s:
        s.add_all([Run(id=i, recipe_name="x", recipe_version=1, recipe_snapshot={}, state="running") for i in (1, 2)])
        s.commit()
    return sessions


class Alarms:
    """The alarm manager as the recorder sees it (``backend.platform.alarm_sink.AlarmSink``)."""

    def __init__(self) -> None:
        self.raised: list[tuple[str, str, dict[str, Any]]] = []
        self.cleared: list[str] = []

    def raise_or_keep(self, kind: str, message: str, *, values: dict[str, Any] | None = None,
                      run_id: int | None = None, unique: bool = False, momentary: bool = False) -> None:
        self.raised.append((kind, message, values or {}))

    def clear_kind_or_keep(self, kind: str) -> None:
        self.cleared.append(kind)


def test_every_run_record_is_stored_and_idle_records_are_not(sessions: sessionmaker[Session],
                                                             ring: TelemetryRing) -> None:
    with recording(sessions, source_for(ring)) as (reader, rec):
        publish(ring, 0, 300, 0)  # idle: live only
        publish(ring, 300, 2500, 1)
        publish(ring, 2800, 100, 0)
        publish(ring, 2900, 700, 2)
        assert reader.flush(5.0)
        stats = rec.stats()
    assert stats.stored_records == 3200 and stats.skipped_records == 0 and stats.pending_records == 0
    with sessions() as s:
        one = history.load(s, 1, 0, 10**9, ("tick", "t_s"), origin_tick=300)
        assert np.array_equal(one["tick"], np.arange(300, 2800)) and one["t_s"][0] == 0.0
        assert BlockWriter(sessions).stored_records(2) == 700


def test_a_database_error_raises_an_alarm_and_the_samples_are_written_later(
        sessions: sessionmaker[Session], ring: TelemetryRing, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = Alarms()
    failures = [2]
    with recording(sessions, source_for(ring), seen) as (reader, rec):
        real_write = rec.writer.write

        def flaky(blocks: Any, chunks: Any = ()) -> Any:
            if failures[0]:
                failures[0] -= 1
                raise OperationalError("INSERT INTO telemetry_blocks", {}, Exception("database is locked"))
            return real_write(blocks, chunks)

        monkeypatch.setattr(rec.writer, "write", flaky)
        publish(ring, 0, 1500, 1)
        assert not reader.flush(2.0), "the first write fails: not everything is in the database yet"
        assert [a[0] for a in seen.raised] == ["db_error"]
        assert "database is locked" in seen.raised[0][1]
        publish(ring, 1500, 500, 1)
        assert reader.flush(5.0) or reader.flush(5.0)  # the retry after back-off succeeds
        stats = rec.stats()
    assert stats.db_errors == 2 and stats.stored_records == 2000 and stats.dropped_records == 0
    assert seen.cleared == ["db_error"] and len(seen.raised) == 1, "one alarm per episode"
    with sessions() as s:
        assert history.summarize_run(s, 1)["gaps"] == 0


def test_an_overrun_is_counted_and_raises_recorder_lag(sessions: sessionmaker[Session], ring: TelemetryRing,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    seen = Alarms()
    in_write, release = threading.Event(), threading.Event()
    reader = TelemetryReader(source_for(ring))
    rec = Recorder(sessions, alarms=seen)
    real_write = rec.writer.write

    def stalled(blocks: Any, chunks: Any = ()) -> Any:  # a database that stalls the recorder's lane
        in_write.set()
        release.wait(10.0)
        return real_write(blocks, chunks)

    monkeypatch.setattr(rec.writer, "write", stalled)
    reader.add_lossless(rec, capacity_records=500)  # a small inbox: the reader waits, the ring overruns
    reader.start()
    def lane() -> Any:
        return reader.stats().consumers[0]

    def until(what: str, fn: Any) -> None:
        end = time.monotonic() + 10.0
        while not fn():
            assert time.monotonic() < end, what
            time.sleep(0.005)

    try:
        publish(ring, 0, 100, 1)
        assert in_write.wait(5.0)  # the recorder holds the first records, stalled in its write
        publish(ring, 100, 300, 1)  # into the empty inbox (a first batch is let in whole)
        until("the reader put a batch", lambda: lane().queued_records > 0)
        publish(ring, 400, 300, 1)  # 600 records for an inbox of 500: the reader waits with them
        until("the reader waits for the stalled consumer", lambda: lane().waiting)
        # 2.4 × the ring's capacity while the reader waits: the ring overruns, however fast the reader was before
        # (when the overrun came while the reader still read, a quiet machine's reader kept up: ci26)
        publish(ring, 700, 10_000, 1)
        release.set()
        assert reader.flush(5.0)
        stats = rec.stats()
        blocked = lane().blocked_s
    finally:
        release.set()
        reader.stop()
    assert stats.skipped_records > 0 and stats.stored_records + stats.skipped_records == 10_700
    assert blocked > 0, "the wait for the stalled consumer is measured"
    # one overrun or several (the reader may find the ring overrun more than once while it waits): the first
    # raises recorder_lag (later ones within LAG_ALARM_EVERY_S are only counted), its total never above the count
    kind, _, values = seen.raised[0]
    assert kind == "recorder_lag" and 0 < values["skipped_records"] == values["skipped_total"] <= stats.skipped_records
    with sessions() as s:
        ticks = history.load(s, 1, 0, 10_700, ["tick"], origin_tick=0)["tick"]
        summary = history.summarize_run(s, 1)
    # what was published: ticks 0…10 699 in order; what is stored: those minus the lost stretches, each a gap
    assert len(ticks) == stats.stored_records and np.all(np.diff(ticks) > 0) and ticks[0] == 0
    breaks = int(np.count_nonzero(np.diff(ticks) != 1))
    assert summary["gaps"] == breaks >= 1, "each lost stretch shows as a gap, never as fake data"


def test_a_lost_worker_s_ring_is_drained_before_the_recorder_lets_go(sessions: sessionmaker[Session],
                                                                    ring: TelemetryRing) -> None:
    source = source_for(ring)
    with recording(sessions, source) as (reader, rec):
        publish(ring, 0, 800, 1)
        source.alive = False  # as the supervisor reports a dead worker
        assert reader.flush(5.0)
        assert not rec.stats().attached
    assert BlockWriter(sessions).stored_records(1) == 800
