"""The recorder: drains the worker's telemetry ring into SQLite at the full 1 kHz, losing nothing.

A :class:`~control_core.runtime.shm.RingReader` on a thread of its own (the event loop never waits
for it) reads every record, groups the records by ``run_id`` (records with ``run_id`` 0 belong to no
run: they are live-only and not stored) and writes them as **blocks** into ``telemetry_blocks``.

Why blocks and not a row per sample: at 1 kHz a row per sample is 3.6 M rows an hour, each with its
own rowid, B-tree entry in the ``(run_id, first_tick)`` index and per-row header, so the index and the
write amplification dominate the data and a 10-minute window is a 600,000-row scan. A block holds up
to :data:`BLOCK_RECORDS` consecutive ticks of one run, column-major and compressed, written with one
INSERT and read back with one index range scan (≈ 2 blocks a second, 7,200 rows an hour).

Block format (codec :data:`CODEC`, self-describing through the row's ``columns`` list of
``[name, numpy dtype string]``): for each column in that order, the values viewed as unsigned
integers of their width, **delta-coded** (``d[0] = u[0]``, ``d[i] = u[i] - u[i-1]`` modulo 2^bits),
then **byte-shuffled** (all first bytes, all second bytes, ...), then zlib-compressed (level 6) as a
stream of its own; the blob is ``uint32 C``, ``C × uint32`` stream lengths, the ``C`` streams. Lossless;
the delta turns ticks, time and slowly varying signals into runs of equal bytes, the shuffle groups
the exponent bytes of the noisy float columns, and one stream per column lets a query for two
signals decompress two streams, not 26. The tick column is kept so a block checks itself; a block
never spans a gap in the ticks.

Durability: a run's pending records are written at least every :data:`FLUSH_INTERVAL_S`, so a
crash of the service loses at most the last second. A lost worker's ring stays mapped here until
its last records are drained, so a run keeps its telemetry up to the worker's death.

Problems are alarms, never crashes: records the reader lost to an overrun are counted and raise
``recorder_lag``; a database error raises ``db_error``, the encoded blocks are kept in memory and
retried with back-off while the ring keeps being drained (up to :data:`MAX_UNWRITTEN_RECORDS`).
"""

from __future__ import annotations

import logging
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

import numpy as np
from sqlalchemy import func, insert, select
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.models import TelemetryBlock
from control_core import params as P
from control_core.errors import SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames
from control_core.runtime.telemetry import FIELDS, TELEMETRY_DTYPE, LineState

log = logging.getLogger(__name__)

CODEC: Final = "zlib6-columns+delta+shuffle/v1"
BLOCK_RECORDS: Final = 1000
"""Most records in one block (a block is also cut at every flush and at every gap in the ticks)."""
FLUSH_INTERVAL_S: Final = 0.5
"""Pending records of a run are written once the oldest is this old (a crash loses ≤ 1 s)."""
POLL_S: Final = 0.02
READ_MAX: Final = 8192
MAX_UNWRITTEN_RECORDS: Final = 600_000
"""Blocks kept in memory while the database refuses writes (10 min at 1 kHz); older ones are dropped."""
RETRY_S: Final = (0.5, 1.0, 2.0, 5.0)
LAG_ALARM_EVERY_S: Final = 60.0
DT_S: Final = P.CONTROL_DT_S
COLUMNS: Final[tuple[tuple[str, str], ...]] = tuple(
    (name, TELEMETRY_DTYPE.fields[name][0].str) for name in TELEMETRY_DTYPE.names or ())  # type: ignore[index]
_UINT: Final = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


# --- the block codec ------------------------------------------------------------------------------


def encode_columns(records: np.ndarray) -> bytes:
    """``records`` (TELEMETRY_DTYPE, 1-d) → the compressed block payload described in the module doc."""
    n = len(records)
    streams = []
    for name, _ in COLUMNS:
        col = np.ascontiguousarray(records[name])
        u = col.view(_UINT[col.dtype.itemsize])
        d = np.empty_like(u)
        d[:1] = u[:1]
        np.subtract(u[1:], u[:-1], out=d[1:])  # unsigned: wraps modulo 2^bits, exactly reversible
        streams.append(zlib.compress(d.view(np.uint8).reshape(n, col.dtype.itemsize).T.tobytes(), 6))
    header = np.array([len(streams), *map(len, streams)], dtype="<u4").tobytes()
    return header + b"".join(streams)


def decode_columns(data: bytes, n: int, columns: Sequence[Sequence[str]],
                   wanted: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Inverse of :func:`encode_columns` for a block of ``n`` records; only the ``wanted`` columns
    (default all) are decompressed. Columns the block does not hold are absent from the result."""
    count = int(np.frombuffer(data, dtype="<u4", count=1)[0])
    if count != len(columns):
        raise ValueError(f"telemetry block holds {count} column streams, its header names {len(columns)}")
    lengths = np.frombuffer(data, dtype="<u4", count=count, offset=4).tolist()
    want = None if wanted is None else set(wanted)
    out: dict[str, np.ndarray] = {}
    offset = 4 * (count + 1)
    for (name, dtype_str), size in zip(columns, lengths, strict=True):
        if want is None or name in want:
            dtype = np.dtype(dtype_str)
            raw = zlib.decompress(data[offset:offset + size])
            if len(raw) != n * dtype.itemsize:
                raise ValueError(f"telemetry block column {name}: {len(raw)} bytes for {n} × {dtype_str}")
            shuffled = np.frombuffer(raw, dtype=np.uint8).reshape(dtype.itemsize, n)
            d = shuffled.T.copy().view(_UINT[dtype.itemsize]).ravel()
            out[name] = np.cumsum(d, dtype=d.dtype).view(dtype)
        offset += size
    return out


@dataclass(frozen=True)
class Block:
    """One encoded block, ready to insert."""

    run_id: int
    first_tick: int
    n: int
    t0_s: float
    data: bytes

    def row(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "first_tick": self.first_tick, "n": self.n, "t0_s": self.t0_s,
                "codec": CODEC, "columns": [list(c) for c in COLUMNS], "data": self.data}


def make_blocks(run_id: int, records: np.ndarray, origin_tick: int,
                block_records: int = BLOCK_RECORDS) -> list[Block]:
    """Cut one run's records (in tick order) into contiguous blocks of at most ``block_records``.

    ``origin_tick`` is the run's first tick: a block's ``t0_s`` is ``(first_tick - origin_tick) · dt``.
    """
    if len(records) == 0:
        return []
    ticks = records["tick"]
    cuts = np.flatnonzero(np.diff(ticks) != 1) + 1
    blocks = []
    for seg in np.split(records, cuts):
        for start in range(0, len(seg), block_records):
            part = seg[start:start + block_records]
            first = int(part["tick"][0])
            blocks.append(Block(run_id, first, len(part), (first - origin_tick) * DT_S, encode_columns(part)))
    return blocks


class BlockWriter:
    """The recorder's database side: insert blocks, find a run's tick origin (the benchmark uses it too)."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def write(self, blocks: Sequence[Block]) -> None:
        """Insert ``blocks`` in one transaction (all or nothing)."""
        if not blocks:
            return
        with self.sessions() as session:
            session.execute(insert(TelemetryBlock), [b.row() for b in blocks])
            session.commit()

    def origin_tick(self, run_id: int) -> int | None:
        """The first tick of ``run_id`` as already stored, or None if nothing is stored yet."""
        with self.sessions() as session:
            first = session.execute(select(TelemetryBlock.first_tick, TelemetryBlock.t0_s)
                                    .where(TelemetryBlock.run_id == run_id)
                                    .order_by(TelemetryBlock.first_tick).limit(1)).first()
        return None if first is None else int(first[0]) - round(first[1] / DT_S)

    def stored_records(self, run_id: int) -> int:
        with self.sessions() as session:
            return int(session.scalar(select(func.coalesce(func.sum(TelemetryBlock.n), 0))
                                      .where(TelemetryBlock.run_id == run_id)) or 0)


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


@dataclass
class _RunBuffer:
    chunks: list[np.ndarray] = field(default_factory=list)
    n: int = 0
    since: float = 0.0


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
                 on_alarm: AlarmSink | None = None, on_clear: ClearSink | None = None) -> None:
        self.writer = BlockWriter(sessions)
        self.source = source
        self.on_alarm = on_alarm
        self.on_clear = on_clear
        self._reader: RingReader | None = None
        self._gen = 0
        self._finished_gen = 0
        self._buffers: dict[int, _RunBuffer] = {}
        self._origins: dict[int, int] = {}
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
                    self._flush_done, self._flush_ok = req, not self._unwritten and not self._buffers
                    self._cond.notify_all()
                if stop:
                    break
                if self._flush_req == self._flush_done:
                    self._cond.wait(POLL_S)
        self._close_reader()
        with self._cond:
            self._flush_done, self._flush_ok = self._flush_req, not self._unwritten
            self._cond.notify_all()

    def _follow_source(self) -> None:
        """Attach to the current worker's ring; after a worker loss or restart, finish the old one."""
        gen, alive = self.source.generation, self.source.alive
        if self._reader is not None and (gen != self._gen or not alive):
            self._drain(until_empty=True)  # the dead worker's ring is still mapped: keep its last records
            self._flush(force=True)
            self._close_reader()
            self._finished_gen = self._gen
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
        states = records["state"]
        prev = np.concatenate(([self._prev_state], states[:-1]))
        trips = np.flatnonzero((states == int(LineState.TRIPPED)) & (prev != int(LineState.TRIPPED)))
        if len(trips):
            r = records[trips[-1]]
            self._trip = TripRecord(int(r["tick"]), int(r["run_id"]), {k: float(r[k]) for k in FIELDS})
        self._prev_state = int(states[-1])
        run_ids = records["run_id"]
        now = time.monotonic()
        for rid in np.unique(run_ids[run_ids != 0]):
            part = records[run_ids == rid]
            buf = self._buffers.setdefault(int(rid), _RunBuffer(since=now))
            if buf.n == 0:
                buf.since = now
            buf.chunks.append(part)
            buf.n += len(part)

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
        ready = [rid for rid, b in self._buffers.items()
                 if b.n and (force or b.n >= BLOCK_RECORDS or now - b.since >= FLUSH_INTERVAL_S)]
        for rid in ready:
            buf = self._buffers.pop(rid)
            records = np.concatenate(buf.chunks)
            self._unwritten.extend(make_blocks(rid, records, self._origin(rid, int(records["tick"][0]))))
        if self._unwritten and (force or now >= self._retry_at):
            self._write()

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
        t0 = time.perf_counter()
        try:
            self.writer.write(blocks)
        except IntegrityError as exc:  # never retried: it would fail forever (e.g. the run row is gone)
            self._count_error(exc)
            self._dropped += sum(b.n for b in blocks)
            self._unwritten = []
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

    def _alarm(self, kind: str, message: str, priority: str, values: dict[str, Any]) -> None:
        if self.on_alarm is None:
            return
        try:
            self.on_alarm(kind, message, priority, values)
        except Exception:
            log.exception("recorder: could not raise alarm %s", kind)
