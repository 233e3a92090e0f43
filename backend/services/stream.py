"""The live-data hub behind ``/api/v1/stream``: one ring reader, display frames, bounded fan-out.

Data path. One reader thread attaches a :class:`~control_core.runtime.shm.RingReader` to the
worker's telemetry ring (``start="latest"``) and drains it about every millisecond, so it never
falls behind the 1 kHz tick. Every frame period (default 40 ms = 25 Hz; 20–50 Hz allowed) it turns
the records read since the previous frame into **one frame**: for every signal the minimum, the
maximum and the last value over those records (``backend.services.frames.summarize``), so a
one-tick spike shows up in the frame's ``max`` even though only one frame in 40 ticks reaches the
browser. The frame is encoded
to JSON once and handed to the event loop, which puts the same string on every client's queue.

Re-attaching. The hub asks ``get_names()`` and ``get_generation()`` (the worker supervisor's segment
names and restart counter) at every drain: a new generation or new names means a new worker, so the
reader re-attaches. A ring that stops moving for half a second is probed: if its segment is gone the
hub detaches (frames say ``"live": false``) and retries; if another ring now has its name (a new worker
the hub was not told about) it switches to that one.

Fan-out. Each client has a bounded :class:`asyncio.Queue` (default 64 messages ≈ 2.6 s of frames).
The hub only ever calls ``put_nowait``: it never awaits a client. A client whose queue is full is
dropped — its handler closes it with code 1013 and a reason — and the others are not slowed.

Events. The rest of the app calls :meth:`StreamHub.publish_event` (from any thread) with a dict
whose ``"type"`` is ``"state"`` or ``"alarm"``:

* ``{"type": "state", "state": "tripped", "previous": "running", "run_id": 3, "detail": "..."}`` —
  ``state`` (required) is a line state name of ``GET /api/v1/line``; the others are optional.
* ``{"type": "alarm", "action": "raised", "id": 12, "kind": "yarn_break", "message": "...",
  "priority": "critical", "run_id": 3, "values": {...}}`` — ``kind`` (required) is the alarm's stable
  kind; ``action`` is ``raised``, ``cleared``, ``acknowledged`` or ``shelved``.

Clients receive it as ``{"type": "event", "seq": n, "at": "<ISO 8601 UTC>", "event": {...as
published...}}``. The latest state event is replayed to each new client right after its ``hello``.

Threads. Only the reader thread touches shared memory (closing a segment under a concurrent reader
would read unmapped memory). It leaves a :class:`~control_core.runtime.shm.StatusSnapshot` (immutable)
in :attr:`StreamHub.status` at every frame; the worker gauges of ``/metrics`` read that. It also
leaves the newest record it read, with the Unix time it read it, in :attr:`StreamHub.latest` (a
:class:`LatestRecord`), for the latest-value readers (``GET /line/values``, the OPC UA server).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Final, Literal

import numpy as np

from backend.services.frames import FrameBuilder, validate_event
from backend.services.metrics import Counter, Registry
from control_core.errors import ConfigError, SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames, StatusBlock, StatusSnapshot
from control_core.runtime.telemetry import TELEMETRY_DTYPE

log = logging.getLogger(__name__)

MIN_FRAME_HZ: Final = 20.0
MAX_FRAME_HZ: Final = 50.0
DEFAULT_FRAME_HZ: Final = 25.0
DEFAULT_QUEUE_MESSAGES: Final = 64
DRAIN_PERIOD_S: Final = 1e-3
READ_MAX_RECORDS: Final = 4096
RETRY_ATTACH_S: Final = 0.2
STALE_PROBE_S: Final = 0.5
CLOSE_TOO_SLOW: Final = 1013
CLOSE_GOING_AWAY: Final = 1001

NamesFn = Callable[[], SegmentNames | None]
GenerationFn = Callable[[], int]
FrameListener = Callable[[Mapping[str, object]], None]


@dataclass(frozen=True)
class LatestRecord:
    """The newest telemetry record the reader thread read, and when it read it."""

    record: np.void
    """One TELEMETRY_DTYPE record (a row of a fresh array the ring copied out; never shared memory)."""
    read_at_unix_s: float
    """Unix time [s] of the read (the record was published at most one drain period before)."""


@dataclass(frozen=True)
class Outgoing:
    """One message for the clients, already encoded (the same string goes to every client)."""

    kind: Literal["frame", "event"]
    text: str
    is_state: bool = False


class StreamClient:
    """One subscriber: its bounded queue, and the close code and reason if the hub dropped it."""

    def __init__(self, name: str, maxsize: int) -> None:
        self.name = name
        self.queue: asyncio.Queue[Outgoing] = asyncio.Queue(maxsize)
        self.dropped = asyncio.Event()
        self.close_code: int | None = None
        self.close_reason = ""

    def offer(self, item: Outgoing) -> bool:
        """Queue ``item`` without waiting; False if the queue is full."""
        try:
            self.queue.put_nowait(item)
        except asyncio.QueueFull:
            return False
        return True


class RingSource:
    """The reader thread's handle on the live ring and status block: attach, re-attach, read.

    Only the reader thread may call it. ``clock`` is a monotonic clock [s].
    """

    def __init__(self, get_names: NamesFn, get_generation: GenerationFn, clock: Callable[[], float]) -> None:
        self._get_names, self._get_generation, self._clock = get_names, get_generation, clock
        self._ring: RingReader | None = None
        self._status: StatusBlock | None = None
        self._names: SegmentNames | None = None
        self._generation: int | None = None
        self._retry_at = 0.0
        self._last_data = 0.0
        self._next_probe = 0.0
        self._empty = np.zeros(0, TELEMETRY_DTYPE)

    @property
    def attached(self) -> bool:
        return self._ring is not None

    def read(self) -> tuple[np.ndarray, int]:
        """New records and how many were lost since the last read (empty when not attached)."""
        self._follow_source()
        ring = self._ring
        if ring is None:
            return self._empty, 0
        try:
            records, skipped = ring.read_new(READ_MAX_RECORDS)
        except SharedMemoryError as exc:
            log.warning("live stream: ring %s unreadable (%s); re-attaching", ring.name, exc)
            self.close()
            return self._empty, 0
        now = self._clock()
        if len(records):
            self._last_data = now
        elif now - self._last_data > STALE_PROBE_S and now >= self._next_probe:
            self._next_probe = now + STALE_PROBE_S
            self._probe()
        return records, skipped

    def status(self) -> StatusSnapshot | None:
        """A snapshot of the worker's status block, or None when there is none to read."""
        if self._status is None and self._names is not None and self._ring is not None:
            try:
                self._status = StatusBlock.attach(self._names.status)
            except SharedMemoryError:
                return None
        if self._status is None:
            return None
        try:
            return self._status.snapshot(stuck_after_s=0.05)
        except SharedMemoryError:
            return None

    def close(self) -> None:
        for seg in (self._ring, self._status):
            if seg is not None:
                seg.close()
        self._ring = self._status = None
        self._retry_at = self._clock() + RETRY_ATTACH_S

    def _follow_source(self) -> None:
        names = self._get_names()
        generation = self._get_generation()
        if not isinstance(names, SegmentNames):
            if self._ring is not None:
                self.close()
            self._names = None
            return
        if self._ring is not None and (generation != self._generation or names != self._names):
            log.info("live stream: worker changed (generation %s → %s); re-attaching", self._generation, generation)
            self.close()
            self._retry_at = 0.0
        if self._ring is None and self._clock() >= self._retry_at:
            self._attach(names, generation)

    def _attach(self, names: SegmentNames, generation: int) -> None:
        try:
            self._ring = RingReader.attach(names.ring, start="latest")
        except SharedMemoryError:
            self._retry_at = self._clock() + RETRY_ATTACH_S
            return
        self._names, self._generation = names, generation
        self._last_data = self._clock()
        log.info("live stream: attached to %s", names.ring)

    def _probe(self) -> None:
        """The ring has not moved for a while: is its segment gone, or replaced by a new worker's?"""
        ring = self._ring
        if ring is None:
            return
        try:
            fresh = RingReader.attach(ring.name, start="latest")
        except SharedMemoryError:
            log.info("live stream: ring %s is gone; waiting for a worker", ring.name)
            self.close()
            return
        if fresh.write_index == ring.write_index:  # the same segment, just quiet
            fresh.close()
            return
        log.info("live stream: ring %s was replaced; switching to the new one", ring.name)
        ring.close()
        if self._status is not None:
            self._status.close()
            self._status = None
        self._ring = fresh


class StreamHub:
    """Reads the live ring on one thread and fans frames and events out to bounded client queues.

    ``get_names`` gives the live worker's segment names (None: no worker); ``get_generation`` its
    restart counter. ``frame_hz`` (20–50) sets the frame rate, ``queue_messages`` each client's queue.
    With a ``registry`` the hub exposes its counters, the client gauge and the worker's timing
    gauges (from the status block) on ``/metrics``. ``clock`` (monotonic) and ``wall_clock``
    (Unix time, for event timestamps) are injectable for tests.

    :meth:`start`, :meth:`stop`, :meth:`subscribe`, :meth:`unsubscribe` and :meth:`drop` run on the
    event loop; :meth:`publish_event` may be called from any thread.
    """

    def __init__(self, get_names: NamesFn, get_generation: GenerationFn, *, registry: Registry | None = None,
                 frame_hz: float = DEFAULT_FRAME_HZ, queue_messages: int = DEFAULT_QUEUE_MESSAGES,
                 drain_period_s: float = DRAIN_PERIOD_S, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        if not MIN_FRAME_HZ <= frame_hz <= MAX_FRAME_HZ:
            raise ConfigError(f"stream frame_hz={frame_hz} is out of range: need {MIN_FRAME_HZ:g} to {MAX_FRAME_HZ:g}")
        if not 2 <= queue_messages <= 10_000:
            raise ConfigError(f"stream queue_messages={queue_messages} is out of range: need 2 to 10000")
        if not 1e-4 <= drain_period_s <= 0.02:
            raise ConfigError(f"stream drain_period_s={drain_period_s} is out of range: need 0.0001 to 0.02")
        self._get_names, self._get_generation = get_names, get_generation
        self.frame_hz, self.queue_messages, self._drain_s = frame_hz, queue_messages, drain_period_s
        self._clock, self._wall_clock = clock, wall_clock
        self._clients: set[StreamClient] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._event_lock = threading.Lock()
        self._event_seq = 0
        self._last_state: Outgoing | None = None
        self.status: StatusSnapshot | None = None
        """The worker's status at the last frame (None when not attached); written by the reader thread."""
        self.latest: LatestRecord | None = None
        """The newest record read (None before the first); written by the reader thread at every read."""
        self.live = False
        """Whether the reader is attached to a ring."""
        self.frames_built = 0
        self._frame_listeners: list[FrameListener] = []
        self.frames_sent = Counter("r2r_stream_frames_sent_total", "Stream frames sent to clients.")
        self.events_sent = Counter("r2r_stream_events_sent_total", "Stream events sent to clients.")
        self.clients_dropped = Counter("r2r_stream_clients_dropped_total",
                                       "Stream clients closed by the server, by reason.", ("reason",))
        self.records_skipped = Counter("r2r_stream_records_skipped_total",
                                       "Telemetry records the stream reader lost to ring overruns.")
        if registry is not None:
            self._register(registry)

    # -- metrics ----------------------------------------------------------------------------------

    def _register(self, registry: Registry) -> None:
        for counter in (self.frames_sent, self.events_sent, self.clients_dropped, self.records_skipped):
            registry.add(counter)
        self.clients_dropped.inc("slow", amount=0)
        registry.register_gauge("r2r_stream_clients", "Connected live-stream clients.", lambda: len(self._clients))
        registry.register_gauge("r2r_stream_live", "1 if the stream is attached to a worker's ring, else 0.",
                                lambda: float(self.live))

        def from_status(attr: str) -> Callable[[], float | None]:
            def read() -> float | None:
                snap = self.status
                return None if snap is None else float(getattr(snap, attr))
            return read

        for name, attr, text in (
                ("r2r_worker_tick_compute_p50_us", "compute_p50_us", "Control tick compute time, median [µs]."),
                ("r2r_worker_tick_compute_p99_us", "compute_p99_us", "Control tick compute time, p99 [µs]."),
                ("r2r_worker_tick_compute_max_us", "compute_max_us", "Control tick compute time, maximum [µs]."),
                ("r2r_worker_lateness_p99_us", "lateness_p99_us", "Tick wake-up lateness, 99th percentile [µs]."),
                ("r2r_worker_lateness_max_us", "lateness_max_us", "Tick wake-up lateness, maximum [µs]."),
                ("r2r_worker_deadline_misses", "deadline_misses", "Ticks that missed their deadline since the "
                                                                  "worker started."),
                ("r2r_worker_tick", "tick", "Last tick of the control worker.")):
            registry.register_gauge(name, text, from_status(attr))

    # -- lifecycle (event loop) -------------------------------------------------------------------

    async def start(self) -> None:
        """Start the reader thread; frames go to the running event loop."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._loop = asyncio.get_running_loop()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="r2r-stream-reader", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Stop the reader thread and close every client with 1001 (going away)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, 5.0)
        for client in tuple(self._clients):
            self.drop(client, CLOSE_GOING_AWAY, "server shutting down", reason_label="shutdown")
        self._loop = None

    # -- clients (event loop) ---------------------------------------------------------------------

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def subscribe(self, name: str) -> StreamClient:
        """A new client queue; it starts with the latest state event, if there was one."""
        client = StreamClient(name, self.queue_messages)
        if self._last_state is not None:
            client.offer(self._last_state)
        self._clients.add(client)
        return client

    def unsubscribe(self, client: StreamClient) -> None:
        self._clients.discard(client)

    def drop(self, client: StreamClient, code: int, reason: str, *, reason_label: str) -> None:
        """Stop feeding ``client`` and tell its handler to close it with ``code`` and ``reason``."""
        if client not in self._clients:
            return
        self._clients.discard(client)
        client.close_code, client.close_reason = code, reason
        client.dropped.set()
        self.clients_dropped.inc(reason_label)
        log.info("live stream: dropped %s (%d %s)", client.name, code, reason)

    def count_sent(self, item: Outgoing) -> None:
        """A client's handler sent ``item``."""
        (self.frames_sent if item.kind == "frame" else self.events_sent).inc()

    def _deliver(self, item: Outgoing) -> None:
        if item.is_state:
            self._last_state = item
        for client in tuple(self._clients):
            if not client.offer(item):
                self.drop(client, CLOSE_TOO_SLOW,
                          f"too slow: {self.queue_messages} messages queued unread; reconnect", reason_label="slow")

    def _post(self, item: Outgoing) -> None:
        """From any thread: deliver ``item`` on the event loop (never waits for a client)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            if item.is_state:
                self._last_state = item
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between the check and the call
            loop.call_soon_threadsafe(self._deliver, item)

    # -- in-process frame listeners (any thread) ---------------------------------------------------

    def add_frame_listener(self, listener: FrameListener) -> Callable[[], None]:
        """Call ``listener(frame)`` on the reader thread with every frame (the dict the clients get as
        JSON); returns the function that removes it. A listener must return at once (keep the frame,
        hand it to its own thread): it runs on the thread that drains the ring. One that raises is
        logged and skipped. The 3D twin (``backend.services.twin``) reads the live data this way."""
        self._frame_listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._frame_listeners.remove(listener)

        return remove

    def _tell_listeners(self, frame: Mapping[str, object]) -> None:
        for listener in tuple(self._frame_listeners):
            try:
                listener(frame)
            except Exception:  # a broken listener must not stop the live stream
                log.exception("live stream: frame listener %r failed", listener)

    # -- events (any thread) ----------------------------------------------------------------------

    def publish_event(self, event: Mapping[str, object]) -> None:
        """Send a state or alarm event (module docstring) to every client; ConfigError if invalid."""
        payload = validate_event(event)
        with self._event_lock:
            self._event_seq += 1
            at = datetime.fromtimestamp(self._wall_clock(), UTC).isoformat(timespec="milliseconds")
            message = {"type": "event", "seq": self._event_seq, "at": at.replace("+00:00", "Z"), "event": payload}
            try:
                text = json.dumps(message, separators=(",", ":"), allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"stream event {payload!r} is not JSON-serialisable: {exc}") from exc
            self._post(Outgoing("event", text, is_state=payload["type"] == "state"))

    # -- the reader thread ------------------------------------------------------------------------

    def _run(self) -> None:
        source = RingSource(self._get_names, self._get_generation, self._clock)
        builder = FrameBuilder()
        period = 1.0 / self.frame_hz
        next_frame = self._clock() + period
        last_error = ""
        try:
            while not self._stop.wait(self._drain_s):
                try:
                    records, skipped = source.read()
                    if len(records):
                        self.latest = LatestRecord(records[-1], self._wall_clock())
                    builder.add(records, skipped)
                    if skipped:
                        self.records_skipped.inc(amount=skipped)
                    now = self._clock()
                    if now < next_frame:
                        continue
                    self.status = source.status()
                    self.live = source.attached
                    frame = builder.take(live=self.live)
                    self._tell_listeners(frame)
                    self._post(Outgoing("frame", json.dumps(frame, separators=(",", ":"), allow_nan=False)))
                    self.frames_built += 1
                    next_frame += period
                    if now - next_frame > period:  # fell behind (suspended?): resume the cadence, no burst
                        next_frame = now + period
                except Exception as exc:  # keep streaming; a bug must not silently end the live view
                    if str(exc) != last_error:
                        log.exception("live stream reader failed; retrying")
                        last_error = str(exc)
                    source.close()
                    self._stop.wait(0.1)
        finally:
            source.close()
            self.live, self.status = False, None
