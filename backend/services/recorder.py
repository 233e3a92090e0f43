"""The recorder: drains the worker's telemetry ring into the database at the full 1 kHz, losing nothing.

A :class:`~control_core.runtime.shm.RingReader` on a thread of its own (the event loop never waits
for it) reads every record and groups the records by ``run_id`` into **streams** (``run_id`` 0: the
idle line between runs). Every record of a run goes into **raw blocks** (``telemetry_blocks``, see
``backend.services.historian.blocks``: 1,000 ticks, columns at their resolution, one zstd frame);
every record of every stream, idle included, into the **summary tiers** (``telemetry_tiers``:
min/max/first/last/mean per 100 ms, 1 s and 1 min, ``backend.services.historian.tiers``), written in
the same transaction as the blocks they summarise. So a run is kept sample for sample, and the line's
whole shift — runs and the idle time between them — is kept at 10 Hz and coarser.

Blocks are cut on the tick grid (ticks ``k·1000 … k·1000+999``) and at every gap in the ticks; a
block is written once its grid cell is complete, so a crash of the service loses at most the last
second or so. A stream that stops receiving records (a run that ended) is written out after
:data:`QUIET_S`. Times on the **timeline** (ms since the Unix epoch) are ``tick + offset_ms``, the
offset estimated once per worker start from the wall clock when the first records are read.

A lost worker's ring stays mapped here until its last records are drained, so a run keeps its
telemetry up to the worker's death.

Problems are alarms, never crashes: records the reader lost to an overrun are counted and raise
``recorder_lag``; a database error raises ``db_error``, the encoded blocks (and the tier chunks) are
kept in memory and retried with back-off while the ring keeps being drained (up to
:data:`MAX_UNWRITTEN_RECORDS`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

import numpy as np
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.models import DEFAULT_LINE_ID
from backend.services.historian.blocks import BLOCK_RECORDS, DT_S, Block, make_blocks
from backend.services.historian.builder import StreamTiers
from backend.services.historian.store import HistorianWriter
from backend.services.winder_watch import WinderWatch
from control_core.errors import SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames
from control_core.runtime.telemetry import FIELDS, LineState

log = logging.getLogger(__name__)

QUIET_S: Final = 0.3
"""A stream with pending records and none new for this long is written out (a run that ended)."""
MAX_AGE_S: Final = 1.5
"""Pending records older than this are written even if their grid cell is not complete."""
POLL_S: Final = 0.02
READ_MAX: Final = 8192
MAX_UNWRITTEN_RECORDS: Final = 600_000
"""Blocks kept in memory while the database refuses writes (10 min at 1 kHz); older ones are dropped."""
RETRY_S: Final = (0.5, 1.0, 2.0, 5.0)
LAG_ALARM_EVERY_S: Final = 60.0
STREAM_FORGET_S: Final = 10.0
"""A stream with nothing new for this long is dropped from memory (its tiers are in the database)."""
BlockWriter = HistorianWriter
"""The recorder's database side (the benchmark and tests write blocks through it too)."""
__all__ = ["BLOCK_RECORDS", "DT_S", "Block", "BlockWriter", "Recorder", "RecorderStats", "make_blocks"]


# --- the recorder ---------------------------------------------------------------------------------


class RingSource(Protocol):
    """What the recorder needs of the supervisor: which ring to read, and when it changes."""

    @property
    def generation(self) -> int: ...

    @property
    def alive(self) -> bool: ...

    @property
    def segment_names(self) -> SegmentNames | None: ...


AlarmSink = Callable[[str, str, str, dict[str, Any]], None]
"""``sink(kind, message, priority, values)``: raise an alarm (must not raise)."""
ClearSink = Callable[[str], None]


@dataclass(frozen=True)
class RecorderStats:
    """A snapshot for ``/api/v1/health`` and ``/metrics`` (counts since the service started)."""

    attached: bool
    generation: int
    lag_records: int
    """Records published by the worker and not yet read."""
    pending_records: int
    """Read, not yet in the database (buffered or waiting for a retry)."""
    stored_records: int
    stored_blocks: int
    stored_bytes: int
    skipped_records: int
    """Records lost to ring overruns (the reader fell more than the ring's capacity behind)."""
    dropped_records: int
    """Records read but discarded because the database refused writes for too long."""
    db_errors: int
    last_error: str | None
    throughput_records_s: float
    last_write_ms: float
    last_flush_age_s: float | None
    db_failing: bool = False
    """The last write failed and none has succeeded since (the ``db_error`` alarm is up)."""


@dataclass
class _RunBuffer:
    chunks: list[np.ndarray] = field(default_factory=list)
    n: int = 0
    since: float = 0.0
    """When the oldest pending record was read [monotonic s]."""
    touched: float = 0.0
    """When the newest one was read."""


@dataclass(frozen=True)
class TripRecord:
    """The telemetry record of the tick a trip latched (first record in TRIPPED after another state):
    every floating-point column (``telemetry.FIELDS``)."""

    tick: int
    run_id: int
    values: dict[str, float]


class Recorder:
    """Ring → SQLite on a thread of its own; see the module docstring."""

    def __init__(self, sessions: sessionmaker[Session], source: RingSource, *,
                 on_alarm: AlarmSink | None = None, on_clear: ClearSink | None = None,
                 line_id: str = DEFAULT_LINE_ID) -> None:
        self.writer = HistorianWriter(sessions, line_id)
        self.line_id = line_id
        self.source = source
        self.on_alarm = on_alarm
        self.on_clear = on_clear
        self._reader: RingReader | None = None
        self._gen = 0
        self._finished_gen = 0
        self._buffers: dict[int, _RunBuffer] = {}
        self._origins: dict[int, int] = {}
        self._first_ticks: dict[int, int] = {}  # run id → the first tick read of it (the newest few runs)
        self._streams: dict[int, StreamTiers] = {}
        self._dirty: set[int] = set()
        self._stream_seen: dict[int, float] = {}
        self._offset_ms: int | None = None
        self._last_ms = -1
        self._unwritten: list[Block] = []
        self._retry_at = 0.0
        self._retries = 0
        self._prev_state = -1
        self._trip: TripRecord | None = None
        self._cond = threading.Condition()
        self._flush_req = self._flush_done = 0
        self._flush_ok = True
        self._stop = False
        self._thread: threading.Thread | None = None
        self._stored_records = self._stored_blocks = self._stored_bytes = 0
        self._skipped = self._dropped = self._db_errors = 0
        self._last_error: str | None = None
        self._rate = 0.0
        self._last_write_ms = 0.0
        self._last_flush: float | None = None
        self._last_lag_alarm = -LAG_ALARM_EVERY_S
        self._db_alarm_raised = False
        self.winder = WinderWatch(self._alarm, self._clear_alarm)

    # --- public ---------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="r2r-recorder", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Drain what is left, write it, detach."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Drain every record published so far and write it; True once it is all in the database."""
        with self._cond:
            self._flush_req += 1
            target = self._flush_req
            self._cond.notify_all()
            done = self._cond.wait_for(lambda: self._flush_done >= target or self._thread is None, timeout_s)
            return done and self._flush_done >= target and self._flush_ok

    def trip_record(self) -> TripRecord | None:
        """The record of the most recent trip the recorder has read (see :class:`TripRecord`)."""
        return self._trip

    def stats(self) -> RecorderStats:
        reader = self._reader
        try:
            lag = reader.lag() if reader is not None else 0
        except SharedMemoryError:
            lag = 0
        pending = sum(b.n for b in self._buffers.values()) + sum(b.n for b in self._unwritten)
        last = self._last_flush
        return RecorderStats(attached=reader is not None, generation=self._gen, lag_records=lag,
                             pending_records=pending, stored_records=self._stored_records,
                             stored_blocks=self._stored_blocks, stored_bytes=self._stored_bytes,
                             skipped_records=self._skipped, dropped_records=self._dropped,
                             db_errors=self._db_errors, last_error=self._last_error,
                             db_failing=self._db_alarm_raised,
                             throughput_records_s=round(self._rate, 1), last_write_ms=round(self._last_write_ms, 3),
                             last_flush_age_s=None if last is None else round(time.monotonic() - last, 3))

    # --- the thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        t_rate = time.monotonic()
        n_rate = 0
        while True:
            with self._cond:
                stop, req = self._stop, self._flush_req
            try:
                self._follow_source()
                n_rate += self._drain(until_empty=stop or req > self._flush_done)
                self._flush(force=stop or req > self._flush_done)
            except Exception:  # the recorder must outlive any single bad batch
                log.exception("recorder iteration failed")
            now = time.monotonic()
            if now - t_rate >= 1.0:
                self._rate = 0.7 * self._rate + 0.3 * n_rate / (now - t_rate) if self._rate else n_rate / (now - t_rate)
                t_rate, n_rate = now, 0
            with self._cond:
                if req > self._flush_done:
                    self._flush_done, self._flush_ok = req, not self._unwritten and not self._buffers \
                        and not self._dirty
                    self._cond.notify_all()
                if stop:
                    break
                if self._flush_req == self._flush_done:
                    self._cond.wait(POLL_S)
        self._close_reader()
        with self._cond:
            self._flush_done, self._flush_ok = self._flush_req, not self._unwritten and not self._dirty
            self._cond.notify_all()

    def _follow_source(self) -> None:
        """Attach to the current worker's ring; after a worker loss or restart, finish the old one."""
        gen, alive = self.source.generation, self.source.alive
        if self._reader is not None and (gen != self._gen or not alive):
            self._drain(until_empty=True)  # the dead worker's ring is still mapped: keep its last records
            self._flush(force=True)
            self._close_reader()
            self._finished_gen = self._gen
            if not self._dirty:  # the next worker counts ticks from 0: new timeline offset, new streams
                self._streams.clear()
            self._offset_ms = None
        if self._reader is None and alive and gen != self._finished_gen:
            names = self.source.segment_names
            if names is None:
                return
            try:
                self._reader = RingReader.attach(names.ring, start="oldest")
            except SharedMemoryError as exc:
                log.debug("recorder: ring of generation %d not attachable yet: %s", gen, exc)
                return
            self._gen, self._prev_state = gen, -1
            log.info("recorder attached to %s (worker generation %d)", names.ring, gen)

    def _close_reader(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _drain(self, *, until_empty: bool) -> int:
        reader = self._reader
        if reader is None:
            return 0
        total = 0
        while True:
            records, skipped = reader.read_new(READ_MAX)
            if skipped:
                self._overrun(skipped)
            if len(records) == 0:
                break
            total += len(records)
            self._take(records)
            if not until_empty and len(records) < READ_MAX:
                break
        return total

    def _take(self, records: np.ndarray) -> None:
        self.winder.take(records)
        states = records["state"]
        prev = np.concatenate(([self._prev_state], states[:-1]))
        trips = np.flatnonzero((states == int(LineState.TRIPPED)) & (prev != int(LineState.TRIPPED)))
        if len(trips):
            r = records[trips[-1]]
            self._trip = TripRecord(int(r["tick"]), int(r["run_id"]), {k: float(r[k]) for k in FIELDS})
        self._prev_state = int(states[-1])
        if self._offset_ms is None:
            self._offset_ms = self._timeline_offset(int(records["tick"][0]), int(records["tick"][-1]))
        run_ids = records["run_id"]
        now = time.monotonic()
        for rid in np.unique(run_ids):
            part = records[run_ids == rid]
            if rid and int(rid) not in self._first_ticks:
                self._first_ticks[int(rid)] = int(part["tick"][0])
                while len(self._first_ticks) > 8:
                    del self._first_ticks[next(iter(self._first_ticks))]
            buf = self._buffers.setdefault(int(rid), _RunBuffer(since=now))
            if buf.n == 0:
                buf.since = now
            buf.touched = now
            buf.chunks.append(part)
            buf.n += len(part)

    def _timeline_offset(self, first_tick: int, last_tick: int) -> int:
        """``offset_ms`` with ``tick + offset_ms`` ≈ now in ms since the Unix epoch for the newest tick
        read, never before a time already recorded (the timeline only moves forward)."""
        offset = round(time.time() * 1000) - last_tick
        if first_tick + offset <= self._last_ms:
            offset = self._last_ms + 1 - first_tick
        return offset

    def _overrun(self, skipped: int) -> None:
        self._skipped += skipped
        now = time.monotonic()
        log.warning("recorder: %d telemetry records lost to a ring overrun (%d in total)", skipped, self._skipped)
        if now - self._last_lag_alarm >= LAG_ALARM_EVERY_S:
            self._last_lag_alarm = now
            self._alarm("recorder_lag", f"Telemetry recorder fell behind: {skipped} samples were lost "
                        f"({self._skipped} since the service started)", "medium",
                        {"skipped_records": skipped, "skipped_total": self._skipped})

    def _flush(self, *, force: bool) -> None:
        now = time.monotonic()
        for rid in list(self._buffers):
            buf = self._buffers[rid]
            if not buf.n:
                continue
            records = np.concatenate(buf.chunks) if len(buf.chunks) > 1 else buf.chunks[0]
            if force or now - buf.touched >= QUIET_S or now - buf.since >= MAX_AGE_S:
                ready, rest = records, records[:0]
            else:  # whole cells of the tick grid only: the rest waits for its cell to fill
                boundary = (int(records["tick"][-1]) // BLOCK_RECORDS) * BLOCK_RECORDS
                cut = int(np.searchsorted(records["tick"], boundary))
                ready, rest = records[:cut], records[cut:]
            if len(ready) == 0:
                continue
            if len(rest):
                self._buffers[rid] = _RunBuffer([rest], len(rest), since=now, touched=buf.touched)
            else:
                del self._buffers[rid]
            self._take_ready(rid, ready)
        if (self._unwritten or self._dirty) and (force or now >= self._retry_at):
            self._write()
        for rid in [r for r, seen in self._stream_seen.items() if now - seen > STREAM_FORGET_S]:
            if rid not in self._dirty:
                self._streams.pop(rid, None)
                del self._stream_seen[rid]

    def _take_ready(self, rid: int, records: np.ndarray) -> None:
        """Records due for writing: into raw blocks (runs only) and into the stream's tiers."""
        offset = self._offset_ms if self._offset_ms is not None else 0
        if rid != 0:
            self._unwritten.extend(make_blocks(rid, records, self._origin(rid, int(records["tick"][0])),
                                               offset_ms=offset))
        stream = self._streams.get(rid)
        if stream is None or stream.offset_ms != offset:
            stream = self._streams[rid] = StreamTiers(rid, offset)
        stream.add(records)
        self._last_ms = max(self._last_ms, stream.last_ms)
        self._dirty.add(rid)
        self._stream_seen[rid] = time.monotonic()

    def run_origin_tick(self, run_id: int) -> int | None:
        """The run's time 0 (its first recorded tick) as soon as the recorder has read it — before its first
        block is written — or None (``GET /line/values`` reads it from any thread)."""
        origin = self._origins.get(run_id)
        return origin if origin is not None else self._first_ticks.get(run_id)

    def _origin(self, run_id: int, first_seen: int) -> int:
        origin = self._origins.get(run_id)
        if origin is None:
            try:
                stored = self.writer.origin_tick(run_id)
            except SQLAlchemyError:
                stored = None
            origin = self._origins[run_id] = first_seen if stored is None else stored
        return origin

    def _write(self) -> None:
        blocks = self._unwritten
        streams = [self._streams[rid] for rid in sorted(self._dirty) if rid in self._streams]
        chunks = [c for stream in streams for c in stream.pending()]
        t0 = time.perf_counter()
        try:
            stored = self.writer.write(blocks, chunks)
        except IntegrityError as exc:  # never retried: it would fail forever (e.g. the run row is gone)
            self._count_error(exc)
            self._dropped += sum(b.n for b in blocks)
            self._unwritten = []
            for stream in streams:
                stream.finished = []
            self._dirty.clear()
            return
        except SQLAlchemyError as exc:
            self._count_error(exc)
            self._retry_at = time.monotonic() + RETRY_S[min(self._retries, len(RETRY_S) - 1)]
            self._retries += 1
            excess = sum(b.n for b in blocks) - MAX_UNWRITTEN_RECORDS
            while excess > 0 and self._unwritten:
                lost = self._unwritten.pop(0)
                self._dropped += lost.n
                excess -= lost.n
            return
        for stream in streams:
            stream.written({(w, f): b for (rid, w, f), b in stored.items() if rid == stream.run_id})
        self._dirty.clear()
        self._last_write_ms = (time.perf_counter() - t0) * 1e3
        self._last_flush = time.monotonic()
        self._stored_records += sum(b.n for b in blocks)
        self._stored_blocks += len(blocks)
        self._stored_bytes += sum(len(b.data) for b in blocks)
        self._unwritten, self._retries = [], 0
        if self._db_alarm_raised:
            self._db_alarm_raised = False
            if self.on_clear is not None:
                self.on_clear("db_error")

    def _count_error(self, exc: SQLAlchemyError) -> None:
        self._db_errors += 1
        self._last_error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
        log.error("recorder: database write failed (%s); will retry", self._last_error)
        if not self._db_alarm_raised:
            self._db_alarm_raised = True
            self._alarm("db_error", "Telemetry cannot be written to the database "
                        f"({self._last_error}); retrying, samples are kept in memory for up to 10 minutes",
                        "high", {"error": self._last_error, "db_errors": self._db_errors})

    def _clear_alarm(self, kind: str) -> None:
        if self.on_clear is None:
            return
        try:
            self.on_clear(kind)
        except Exception:
            log.exception("recorder: could not clear alarm %s", kind)

    def _alarm(self, kind: str, message: str, priority: str, values: dict[str, Any]) -> None:
        if self.on_alarm is None:
            return
        try:
            self.on_alarm(kind, message, priority, values)
        except Exception:
            log.exception("recorder: could not raise alarm %s", kind)
