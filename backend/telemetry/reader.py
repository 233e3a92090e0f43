"""The one reader of the control worker's telemetry ring, and its fan-out to named consumers.

Every telemetry record the worker publishes (one per 1 ms tick, ``control_core.runtime.telemetry``)
is read **once**, here, by one thread that follows the supervised worker (its ring's segment names and
its generation, bumped at every worker start) and hands each batch of records it read to the
consumers registered with it. Each consumer declares its **delivery**:

* **lossless** (:meth:`TelemetryReader.add_lossless`): the recorder, the alarm conditions, the winder's
  production counters, the trip capture. Each gets **every record, in order**, on a thread of its own
  (a :class:`Lane`): the reader appends the batch to the lane's inbox; the lane wakes at most once a
  :data:`LANE_PERIOD_S` (at once for a flush or a stop) and hands its consumer the batches that continue
  one another joined into one (per-batch work paid once a period, not once a read); when an inbox holds
  ``capacity_records`` the reader *waits* for it (back-pressure). The wait is measured
  (``blocked_s``, per lane); if the reader falls a whole ring behind because of it, the records lost
  are counted as ``skipped`` — never silently.
* **latest value** (:meth:`TelemetryReader.add_latest`): the live-stream hub, the 3D twin, the OPC UA
  tags, the metrics gauges. :meth:`LatestConsumer.offer` is called on the reader thread with every batch
  and must return at once (fold the batch into what it shows — the hub keeps min/max/last per frame —
  and hand the rest to its own thread); what it sends on from there may skip.

So alarm conditions run whether or not a browser is connected, and a stalled stream client slows
nothing but itself.

**Generations.** When the worker is lost or restarted, the reader first drains the old ring — still
mapped here after the supervisor unlinked it — and delivers its last records with ``final=True``; then it
attaches the new worker's ring from its oldest record. A consumer sees every record of every generation.
A ring that stops moving and has been removed (its writer is gone before the supervisor says so) is
finished the same way.

**Recovery.** :meth:`TelemetryReader.recover` reads a ring a killed service left behind (the worker
zeroed its drives and exited; its ring is still in ``/dev/shm``) and delivers it as generation 0 before
the first worker starts, so the recorder can store what it had not yet committed (``docs/RELIABILITY.md``).

**Flush.** :meth:`TelemetryReader.flush` returns once every record published so far has been taken by
every lossless consumer and each has made it durable (:meth:`LosslessConsumer.sync`: the recorder
writes it): what a run's end and a trip's evidence wait for.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Final, Protocol

import numpy as np

from control_core.errors import SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames
from control_core.runtime.telemetry import TELEMETRY_DTYPE, concat_records

log = logging.getLogger(__name__)

READ_PERIOD_S: Final = 0.01
"""How often the reader drains the ring (10 records a read at 1 kHz; the latest-value consumers' 20–50 Hz and
the lanes' 50 Hz are slower still)."""
READ_MAX: Final = 8192
"""Records taken out of the ring in one read."""
LANE_PERIOD_S: Final = 0.02
"""A lossless consumer is woken at most this often (it takes everything queued at once)."""
LANE_CAPACITY_RECORDS: Final = 120_000
"""Records a lossless consumer's inbox holds (2 min at 1 kHz) before the reader waits for it."""
RETRY_ATTACH_S: Final = 0.2
STALE_PROBE_S: Final = 0.5
"""A ring with no new record for this long is checked for having been removed (its writer is gone)."""
SHM_DIR: Final = Path("/dev/shm")


class Delivery(StrEnum):
    LOSSLESS = "lossless"
    LATEST = "latest"


@dataclass(frozen=True)
class Batch:
    """Records read in one go: a copy out of the ring, in tick order (``TELEMETRY_DTYPE``)."""

    generation: int
    """The worker generation whose ring they came from (0: a ring recovered at start-up)."""
    records: np.ndarray
    skipped: int = 0
    """Records lost just before these (the reader fell a whole ring behind)."""
    read_at_unix_s: float = 0.0
    final: bool = False
    """The last batch of its generation: the worker is gone and its ring is drained."""


class LosslessConsumer(Protocol):
    """Gets every record in order, on its own lane thread."""

    name: str

    def take(self, batch: Batch) -> None:
        """One batch (records may be empty on a ``final`` batch)."""

    def idle(self) -> None:
        """Called at least every lane period, after the batches queued (time-based work)."""

    def sync(self) -> bool:
        """Make everything taken so far durable; True when it is (a flush waits for this)."""


class LatestConsumer(Protocol):
    """Folds each batch into what it shows, on the reader thread: must return at once."""

    name: str

    def offer(self, batch: Batch) -> None: ...


class WorkerSource(Protocol):
    """The supervisor as the reader sees it: which ring to read, and when it changes."""

    @property
    def generation(self) -> int: ...

    @property
    def alive(self) -> bool: ...

    @property
    def segment_names(self) -> SegmentNames | None: ...


@dataclass(frozen=True)
class LatestRecord:
    """The newest telemetry record read, and when (the latest-value readers: ``GET /line/values``, OPC UA)."""

    record: np.void
    """One TELEMETRY_DTYPE record (a row of a fresh array copied out of the ring; never shared memory)."""
    read_at_unix_s: float
    """Unix time [s] of the read (the worker published it at most one read period earlier)."""


@dataclass(frozen=True)
class ConsumerStats:
    name: str
    delivery: Delivery
    delivered_records: int
    queued_records: int = 0
    """Lossless: records in its inbox, not yet taken."""
    blocked_s: float = 0.0
    """Lossless: how long the reader has waited for this consumer's inbox (back-pressure)."""
    waiting: bool = False
    """Lossless: the reader is waiting for this consumer now."""
    errors: int = 0
    last_error: str | None = None


@dataclass(frozen=True)
class ReaderStats:
    attached: bool
    generation: int
    lag_records: int
    """Records published by the worker and not yet read."""
    read_records: int
    skipped_records: int
    """Records lost to ring overruns since the service started."""
    consumers: tuple[ConsumerStats, ...]


@dataclass
class _FlushMarker:
    done: threading.Event = field(default_factory=threading.Event)
    ok: bool = True


def _coalesced(inbox: Collection[Batch | _FlushMarker]) -> list[Batch | _FlushMarker]:
    """The inbox with each run of batches that continue one another (one generation, none final, no records
    skipped before the later) joined into one batch: a consumer's per-batch work is paid once a period, not
    once a 10-ms read. The order of records and markers is kept."""
    out: list[Batch | _FlushMarker] = []
    run: list[Batch] = []

    def close_run() -> None:
        if len(run) == 1:
            out.append(run[0])
        elif run:
            out.append(Batch(run[0].generation, concat_records([b.records for b in run]), run[0].skipped,
                             run[-1].read_at_unix_s, final=run[-1].final))
        run.clear()

    for item in inbox:
        if isinstance(item, _FlushMarker):
            close_run()
            out.append(item)
            continue
        if run and (item.generation != run[0].generation or item.skipped):
            close_run()
        run.append(item)
        if item.final:
            close_run()
    close_run()
    return out


class Lane:
    """One lossless consumer's inbox and thread (see the module docstring)."""

    def __init__(self, consumer: LosslessConsumer, *, capacity_records: int = LANE_CAPACITY_RECORDS,
                 period_s: float = LANE_PERIOD_S) -> None:
        self.consumer = consumer
        self.capacity_records = capacity_records
        self.period_s = period_s
        self._inbox: deque[Batch | _FlushMarker] = deque()
        self._markers = 0  # flush markers in the inbox: one wakes the lane at once
        self._queued = 0
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.delivered = 0
        self.blocked_s = 0.0
        self.waiting = False
        self.errors = 0
        self.last_error: str | None = None
        self._warned_at = -1e9

    def start(self) -> None:
        if self._thread is None:
            self._stop = False
            self._thread = threading.Thread(target=self._run, name=f"r2r-lane-{self.consumer.name}", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Take what is queued, sync, end the thread."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def put(self, batch: Batch) -> None:
        """Queue ``batch``; wait while the inbox is full (back-pressure) and the lane runs."""
        n = len(batch.records)
        with self._cond:
            if self._queued + n > self.capacity_records and self._queued:
                t0 = time.monotonic()
                self.waiting = True
                while self._queued + n > self.capacity_records and self._queued and self._thread is not None \
                        and not self._stop:
                    self._cond.wait(0.05)
                self.waiting = False
                waited = time.monotonic() - t0
                self.blocked_s += waited
                if t0 - self._warned_at > 60.0:
                    self._warned_at = t0
                    log.warning("telemetry reader: lossless consumer %s is behind; the reader waited %.3f s for it",
                                self.consumer.name, waited)
            self._inbox.append(batch)
            self._queued += n  # no wake-up: the lane takes its inbox every period (a marker or a stop wakes it)

    def marker(self) -> _FlushMarker:
        marker = _FlushMarker()
        with self._cond:
            if self._thread is None:
                marker.done.set()
                marker.ok = False
                return marker
            self._inbox.append(marker)
            self._markers += 1
            self._cond.notify_all()
        return marker

    @property
    def queued_records(self) -> int:
        return self._queued

    def stats(self) -> ConsumerStats:
        return ConsumerStats(self.consumer.name, Delivery.LOSSLESS, self.delivered, self._queued,
                             round(self.blocked_s, 3), self.waiting, self.errors, self.last_error)

    def _run(self) -> None:
        due = time.monotonic()
        while True:
            with self._cond:  # at most once a period, or at once for a flush marker or a stop
                due += self.period_s
                while not self._stop and not self._markers and (left := due - time.monotonic()) > 0:
                    self._cond.wait(left)
                due = max(due, time.monotonic())  # a late lane does not catch up in a burst
                taken = list(self._inbox)
                self._inbox.clear()
                self._markers = 0
                stopping = self._stop
            items = _coalesced(taken)  # outside the lock: the reader's put() does not wait for it
            for item in items:
                if isinstance(item, _FlushMarker):
                    item.ok = self._call(self.consumer.sync, default=False)
                    item.done.set()
                    continue
                batch = item
                self._call(functools.partial(self.consumer.take, batch))
                self.delivered += len(batch.records)
                with self._cond:
                    self._queued -= len(batch.records)
                    self._cond.notify_all()
            self._call(self.consumer.idle)
            if stopping:
                with self._cond:
                    if self._inbox:
                        continue
                self._call(self.consumer.sync, default=False)
                return

    def _call(self, fn: Callable[[], object], default: bool = True) -> bool:
        try:
            result = fn()
        except Exception as exc:  # a consumer's bug must not end its lane: it would stop seeing records
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"[:300]
            log.exception("telemetry consumer %s failed", self.consumer.name)
            return default
        return bool(result) if isinstance(result, bool) else True


class _LatestSlot:
    def __init__(self, consumer: LatestConsumer) -> None:
        self.consumer = consumer
        self.delivered = 0
        self.errors = 0
        self.last_error: str | None = None

    def offer(self, batch: Batch) -> None:
        try:
            self.consumer.offer(batch)
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"[:300]
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.exception("telemetry consumer %s failed (%d times)", self.consumer.name, self.errors)
        self.delivered += len(batch.records)

    def stats(self) -> ConsumerStats:
        return ConsumerStats(self.consumer.name, Delivery.LATEST, self.delivered, errors=self.errors,
                             last_error=self.last_error)


class TelemetryReader:
    """See the module docstring. Register consumers, then :meth:`start`; :meth:`stop` at exit.

    ``source`` is the supervisor; ``clock`` a monotonic clock and ``wall_clock`` Unix time [s]
    (injectable for tests)."""

    def __init__(self, source: WorkerSource, *, period_s: float = READ_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time) -> None:
        self.source = source
        self.period_s = period_s
        self._clock, self._wall_clock = clock, wall_clock
        self._lanes: list[Lane] = []
        self._latest: tuple[_LatestSlot, ...] = ()
        self._ring: RingReader | None = None
        self._gen = 0
        self._finished_gen: int | None = None
        self._retry_at = 0.0
        self._last_data = 0.0
        self._next_probe = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Condition()
        self._drain_requested = 0
        self._drain_done = 0
        self.latest: LatestRecord | None = None
        self.read_records = 0
        self.skipped_records = 0

    # --- wiring (before start) ------------------------------------------------------------------
    def add_lossless(self, consumer: LosslessConsumer, *, capacity_records: int = LANE_CAPACITY_RECORDS,
                     period_s: float = LANE_PERIOD_S) -> Lane:
        lane = Lane(consumer, capacity_records=capacity_records, period_s=period_s)
        self._lanes.append(lane)
        return lane

    def add_latest(self, consumer: LatestConsumer) -> None:
        """Also while the reader runs (the twin joins once it has started): the reader sees it from its next
        batch."""
        self._latest = (*self._latest, _LatestSlot(consumer))

    @property
    def consumers(self) -> tuple[str, ...]:
        return tuple(lane.consumer.name for lane in self._lanes) + tuple(s.consumer.name for s in self._latest)

    # --- lifecycle --------------------------------------------------------------------------------
    def recover(self, names: SegmentNames) -> int:
        """Deliver what a ring left by an earlier service still holds, as generation 0 (before :meth:`start`;
        blocking until every lossless consumer has synced it). Returns the number of records delivered."""
        try:
            ring = RingReader.attach(names.ring, start="oldest")
        except SharedMemoryError as exc:
            log.info("telemetry reader: nothing to recover from %s (%s)", names.ring, exc)
            return 0
        for lane in self._lanes:
            lane.start()
        total = 0
        try:
            while True:
                records, skipped = ring.read_new(READ_MAX)
                if not len(records) and not skipped:
                    break
                total += len(records)
                self._deliver(Batch(0, records, skipped, self._wall_clock()))
            self._deliver(Batch(0, records[:0], 0, self._wall_clock(), final=True))
        finally:
            ring.close()
        markers = [lane.marker() for lane in self._lanes]
        for m in markers:
            m.done.wait(60.0)
        log.info("telemetry reader: recovered %d records from %s", total, names.ring)
        return total

    def start(self) -> None:
        for lane in self._lanes:
            lane.start()
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="r2r-telemetry-reader", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Read what is left, deliver it, stop the lanes (each takes its inbox and syncs)."""
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        thread = self._thread
        if thread is not None:
            thread.join(timeout_s)
            with self._wake:
                self._thread = None
                self._wake.notify_all()
        for lane in self._lanes:
            lane.stop(timeout_s)

    def flush(self, timeout_s: float = 2.0, consumers: Collection[str] | None = None) -> bool:
        """Every record published so far taken by every lossless consumer (or those named in ``consumers``) and
        synced; False on timeout or when a consumer could not sync (e.g. the database refuses writes)."""
        deadline = time.monotonic() + timeout_s
        with self._wake:
            if self._thread is not None:
                self._drain_requested += 1
                target = self._drain_requested
                self._wake.notify_all()
                if not self._wake.wait_for(lambda: self._drain_done >= target or self._thread is None, timeout_s):
                    return False
        lanes = [lane for lane in self._lanes if consumers is None or lane.consumer.name in consumers]
        markers = [lane.marker() for lane in lanes]  # queued after every batch that drain delivered
        for m in markers:
            if not m.done.wait(max(0.0, deadline - time.monotonic())):
                return False
        return all(m.ok for m in markers)

    # --- what others read -------------------------------------------------------------------------
    def stats(self) -> ReaderStats:
        ring = self._ring
        try:
            lag = ring.lag() if ring is not None else 0
        except SharedMemoryError:
            lag = 0
        return ReaderStats(attached=ring is not None, generation=self._gen, lag_records=lag,
                           read_records=self.read_records, skipped_records=self.skipped_records,
                           consumers=tuple(lane.stats() for lane in self._lanes)
                           + tuple(slot.stats() for slot in self._latest))

    @property
    def attached(self) -> bool:
        return self._ring is not None

    def lag_records(self) -> int:
        """Records not yet read plus the largest lossless inbox (how far the slowest consumer is behind)."""
        stats = self.stats()
        return stats.lag_records + max((c.queued_records for c in stats.consumers), default=0)

    # --- the reader thread --------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while True:
                stopping = self._stop.is_set()
                with self._wake:
                    requested = self._drain_requested
                try:
                    self._follow_source()
                    self._drain(until_empty=stopping or requested > self._drain_done)
                except Exception:  # the reader must outlive any single bad read
                    log.exception("telemetry reader iteration failed")
                    self._close(retry=True)
                with self._wake:
                    self._drain_done = max(self._drain_done, requested)
                    self._wake.notify_all()
                    if stopping:
                        break
                    if self._drain_requested == self._drain_done:
                        self._wake.wait(self.period_s)
        finally:
            self._close(retry=False)
            with self._wake:
                self._drain_done = self._drain_requested
                self._wake.notify_all()

    def _follow_source(self) -> None:
        gen, alive = self.source.generation, self.source.alive
        if self._ring is not None and (gen != self._gen or not alive or self._ring_removed()):
            self._drain(until_empty=True)  # the lost worker's ring is still mapped here: its last records
            self._deliver(Batch(self._gen, np.zeros(0, TELEMETRY_DTYPE), 0, self._wall_clock(), final=True))
            self._finished_gen = self._gen
            self._close(retry=False)
        if self._ring is None and alive and gen != self._finished_gen and self._clock() >= self._retry_at:
            names = self.source.segment_names
            if names is None:
                return
            try:
                self._ring = RingReader.attach(names.ring, start="oldest")
            except SharedMemoryError as exc:
                log.debug("telemetry reader: ring of generation %d not attachable yet: %s", gen, exc)
                self._retry_at = self._clock() + RETRY_ATTACH_S
                return
            self._gen = gen
            self._last_data = self._clock()
            log.info("telemetry reader attached to %s (worker generation %d)", names.ring, gen)

    def _ring_removed(self) -> bool:
        """The attached ring has been quiet for a while and its segment is gone from /dev/shm."""
        now = self._clock()
        if self._ring is None or now - self._last_data < STALE_PROBE_S or now < self._next_probe:
            return False
        self._next_probe = now + STALE_PROBE_S
        gone = not (SHM_DIR / self._ring.name).exists()
        if gone:
            log.info("telemetry reader: ring %s was removed; waiting for a worker", self._ring.name)
        return gone

    def _drain(self, *, until_empty: bool) -> None:
        ring = self._ring
        if ring is None:
            return
        while True:
            records, skipped = ring.read_new(READ_MAX)
            if skipped:
                self.skipped_records += skipped
                log.warning("telemetry reader: %d records lost to a ring overrun (%d in total)", skipped,
                            self.skipped_records)
            if not len(records) and not skipped:
                return
            self._last_data = self._clock()
            self._deliver(Batch(self._gen, records, skipped, self._wall_clock()))
            if not until_empty and len(records) < READ_MAX:
                return

    def _deliver(self, batch: Batch) -> None:
        n = len(batch.records)
        self.read_records += n
        if n:
            self.latest = LatestRecord(batch.records[-1], batch.read_at_unix_s)
        for slot in self._latest:
            slot.offer(batch)
        for lane in self._lanes:
            lane.put(batch)

    def _close(self, *, retry: bool) -> None:
        if self._ring is not None:
            self._ring.close()
            self._ring = None
        if retry:
            self._retry_at = self._clock() + RETRY_ATTACH_S
