"""The live-data hub behind ``/api/v1/stream``: one ring reader, display frames, events, fan-out.

Data path. One reader thread attaches a :class:`~control_core.runtime.shm.RingReader` to the
worker's telemetry ring (``start="latest"``) and drains it about every millisecond, so it never
falls behind the 1 kHz tick. Every frame period (default 40 ms = 25 Hz; 20–50 Hz allowed) it turns
the records read since the previous frame into **one frame**: for every signal the minimum, the
maximum and the last value over those records (``backend.services.frames.summarize``), so a
one-tick spike shows up in the frame's ``max`` even though only one frame in 40 ticks reaches the
browser. The frame is encoded to JSON once and handed to the event loop, which offers the same string
to every client. The same records go to the **record observers** (:meth:`StreamHub.add_observer`;
the alarm sources), on the reader thread, which must only queue them.

Events. The hub subscribes to the service's :class:`~backend.services.events.EventBus`: every
``state``, ``alarm``, ``run``, ``job`` and ``model`` event is encoded once and offered to every client,
which numbers its own events ``seq`` = 1, 2, 3, ... with no gap. A new client first gets a
**snapshot** — one ``state`` event with the current line state, then one ``alarm`` event per standing
alarm (``snapshot()``: the line service and the alarm manager are asked, nothing is replayed) — and
then the live events; events published while the snapshot was taken are held back and delivered
after it, except the alarm events the snapshot already reflects (the alarm manager says up to which
bus ``seq``).

Topics. A client receives ``frames`` and every event topic until it sends ``{"subscribe": [...]}``,
which replaces its set; adding ``state`` or ``alarm`` sends a fresh snapshot of those.

Fan-out. The hub never awaits a client. Each client has two queues, and its sender takes the
waiting events (in order) before the waiting frames:

* **frames may be dropped** — at most ``queue_messages`` frames wait per client; a new frame
  pushes out the oldest waiting one (the client sees a gap in the frames' ``seq``);
* **events are never dropped** — a client that leaves an event unsent for more than ``event_lag_s``
  (it is not reading), or has more than ``event_queue_messages`` waiting, is closed with 1013 and the
  reason ``too slow for events: ...``; the others are not slowed. (A burst of events published at once
  is no reason to close anyone: what counts is how long a client leaves them waiting.)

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
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from backend.services.events import Event, EventBus, iso_utc
from backend.services.frames import STREAM_TOPICS, FrameBuilder
from backend.services.metrics import Counter, Registry
from backend.services.ring_source import GenerationFn, NamesFn, RingSource
from backend.services.stream_client import DEFAULT_EVENT_LAG_S, BusEvent, Outgoing, SnapshotFn, StreamClient
from control_core.errors import ConfigError
from control_core.runtime.shm import StatusSnapshot

log = logging.getLogger(__name__)

MIN_FRAME_HZ: Final = 20.0
MAX_FRAME_HZ: Final = 50.0
DEFAULT_FRAME_HZ: Final = 25.0
DEFAULT_QUEUE_MESSAGES: Final = 64
"""Frames waiting per client (≈ 2.6 s at 25 Hz) before the oldest is dropped."""
DEFAULT_EVENT_QUEUE_MESSAGES: Final = 10_000
"""Events waiting per client before the client is closed as too slow (a memory bound)."""
DRAIN_PERIOD_S: Final = 1e-3
CLOSE_TOO_SLOW: Final = 1013
CLOSE_GOING_AWAY: Final = 1001

FrameListener = Callable[[Mapping[str, object]], None]
RecordObserver = Callable[[np.ndarray], None]


@dataclass(frozen=True)
class LatestRecord:
    """The newest telemetry record the reader thread read, and when it read it."""

    record: np.void
    """One TELEMETRY_DTYPE record (a row of a fresh array the ring copied out; never shared memory)."""
    read_at_unix_s: float
    """Unix time [s] of the read (the record was published at most one drain period before)."""


class StreamHub:
    """Reads the live ring on one thread and fans frames and events out to the clients' queues.

    ``get_names`` gives the live worker's segment names (None: no worker); ``get_generation`` its
    restart counter. ``events`` is the bus whose events go out; ``snapshot`` what a new client is
    told first (module docstring). ``frame_hz`` (20–50) sets the frame rate; ``queue_messages`` the
    frames that may wait per client; ``event_lag_s`` how long, and ``event_queue_messages`` how many,
    events may wait before a client is closed as too slow. With a ``registry`` the
    hub exposes its counters, the client gauge and the worker's timing gauges (from the status block)
    on ``/metrics``. ``clock`` (monotonic) and ``wall_clock`` (Unix time, for :attr:`latest`) are
    injectable for tests.

    :meth:`start`, :meth:`stop`, :meth:`subscribe`, :meth:`open`, :meth:`set_topics`,
    :meth:`unsubscribe` and :meth:`drop` run on the event loop; :meth:`add_observer` before start.
    """

    def __init__(self, get_names: NamesFn, get_generation: GenerationFn, *, registry: Registry | None = None,
                 events: EventBus | None = None, snapshot: SnapshotFn | None = None,
                 frame_hz: float = DEFAULT_FRAME_HZ, queue_messages: int = DEFAULT_QUEUE_MESSAGES,
                 event_queue_messages: int = DEFAULT_EVENT_QUEUE_MESSAGES, event_lag_s: float = DEFAULT_EVENT_LAG_S,
                 drain_period_s: float = DRAIN_PERIOD_S, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        if not MIN_FRAME_HZ <= frame_hz <= MAX_FRAME_HZ:
            raise ConfigError(f"stream frame_hz={frame_hz} is out of range: need {MIN_FRAME_HZ:g} to {MAX_FRAME_HZ:g}")
        if not 2 <= queue_messages <= 10_000:
            raise ConfigError(f"stream queue_messages={queue_messages} is out of range: need 2 to 10000")
        if not 2 <= event_queue_messages <= 1_000_000:
            raise ConfigError(f"stream event_queue_messages={event_queue_messages} is out of range: "
                              "need 2 to 1000000")
        if not 0.1 <= event_lag_s <= 3600.0:
            raise ConfigError(f"stream event_lag_s={event_lag_s} is out of range: need 0.1 to 3600")
        if not 1e-4 <= drain_period_s <= 0.02:
            raise ConfigError(f"stream drain_period_s={drain_period_s} is out of range: need 0.0001 to 0.02")
        self._get_names, self._get_generation = get_names, get_generation
        self.frame_hz, self.queue_messages, self._drain_s = frame_hz, queue_messages, drain_period_s
        self.event_queue_messages, self.event_lag_s = event_queue_messages, event_lag_s
        self.events, self.snapshot = events, snapshot
        self._clock, self._wall_clock = clock, wall_clock
        self._clients: set[StreamClient] = set()
        self._observers: list[RecordObserver] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self._stop = threading.Event()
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
        self.frames_dropped = Counter("r2r_stream_frames_dropped_total",
                                      "Frames a slow client's queue pushed out (events are never dropped).")
        self.clients_dropped = Counter("r2r_stream_clients_dropped_total",
                                       "Stream clients closed by the server, by reason.", ("reason",))
        self.records_skipped = Counter("r2r_stream_records_skipped_total",
                                       "Telemetry records the stream reader lost to ring overruns.")
        if registry is not None:
            self._register(registry)

    # -- metrics ----------------------------------------------------------------------------------

    def _register(self, registry: Registry) -> None:
        for counter in (self.frames_sent, self.events_sent, self.frames_dropped, self.clients_dropped,
                        self.records_skipped):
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

    def add_observer(self, observer: RecordObserver) -> None:
        """``observer(records)`` with every batch of telemetry records the reader drained (each frame
        period), on the reader thread: it must return at once (queue them)."""
        self._observers.append(observer)

    async def start(self) -> None:
        """Start the reader thread and follow the event bus; frames and events go to the running loop."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._loop = asyncio.get_running_loop()
        if self.events is not None and self._unsubscribe is None:
            self._unsubscribe = self.events.subscribe(self._on_bus)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="r2r-stream-reader", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Stop the reader thread and close every client with 1001 (going away)."""
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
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
        """A new client; live events wait in its backlog until :meth:`open` has sent its snapshot."""
        client = StreamClient(name, self.queue_messages, self.event_queue_messages, self.event_lag_s)
        self._clients.add(client)
        return client

    async def open(self, client: StreamClient) -> None:
        """Send ``client`` its snapshot (the line state, then the standing alarms), then the events
        published meanwhile, and start its live feed. The snapshot is taken on a worker thread."""
        await self._send_snapshot(client, {"state", "alarm"})

    async def set_topics(self, client: StreamClient, topics: frozenset[str]) -> None:
        """Replace ``client``'s topics (confirmed with a ``subscribed`` message, after which no frame
        comes if ``frames`` is not among them); a newly added ``state`` or ``alarm`` topic gets a
        fresh snapshot of its own."""
        added = (topics - client.topics) & {"state", "alarm"}
        client.topics = topics
        if "frames" not in topics:
            client.frames.clear()  # frames off: none still waiting goes out after the confirmation
        client.push_control({"type": "subscribed", "topics": [t for t in STREAM_TOPICS if t in topics]})
        if added:
            client.pending = True
            await self._send_snapshot(client, added)

    async def _send_snapshot(self, client: StreamClient, parts: Collection[str]) -> None:
        snap = await asyncio.to_thread(self.snapshot) if self.snapshot is not None else None
        if client not in self._clients:
            return
        now = _iso_now()
        cutoff = 0
        if snap is not None:
            if "state" in parts and "state" in client.topics:
                client.push_event(now, "state", json.dumps(snap.state, separators=(",", ":"), allow_nan=False))
            if "alarm" in parts and "alarm" in client.topics:
                cutoff = snap.alarm_seq
                for alarm in snap.alarms:
                    data = {"action": "snapshot", **alarm}
                    client.push_event(now, "alarm", json.dumps(data, separators=(",", ":"), allow_nan=False))
        backlog, client.backlog = client.backlog, []
        client.pending = False
        for event in backlog:
            if event.topic == "alarm" and event.seq <= cutoff:
                continue  # already in the snapshot
            client.offer_event(event)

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
        if item.kind == "frame":
            self.frames_sent.inc()
        elif item.kind == "event":
            self.events_sent.inc()

    def _check(self, client: StreamClient) -> None:
        why = client.too_slow()
        if why is not None:
            self.drop(client, CLOSE_TOO_SLOW, f"too slow for events: {why}; reconnect", reason_label="slow")

    def _deliver_frame(self, item: Outgoing) -> None:
        for client in tuple(self._clients):
            before = client.frames_dropped
            client.offer_frame(item)
            if client.frames_dropped != before:
                self.frames_dropped.inc()
            self._check(client)  # at the frame rate: a client that stopped reading is noticed without new events

    def _deliver_event(self, event: BusEvent) -> None:
        for client in tuple(self._clients):
            client.offer_event(event)
            self._check(client)

    def _post(self, fn: Callable[[Any], None], item: object) -> None:
        """From any thread: run ``fn(item)`` on the event loop (never waits for a client)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between the check and the call
            loop.call_soon_threadsafe(fn, item)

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

    # -- events (the publisher's thread) ----------------------------------------------------------

    def _on_bus(self, event: Event) -> None:
        """Bus subscriber: encode the data once and hand the event to the loop (returns at once)."""
        data_json = json.dumps(event.data, separators=(",", ":"), allow_nan=False)
        self._post(self._deliver_event, BusEvent(event.seq, event.ts, event.topic, data_json))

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
                    batch, lost = builder.drain()
                    self._observe(batch)
                    frame = builder.frame(batch, lost, live=self.live)
                    self._tell_listeners(frame)
                    self._post(self._deliver_frame,
                               Outgoing("frame", json.dumps(frame, separators=(",", ":"), allow_nan=False)))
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

    def _observe(self, records: np.ndarray) -> None:
        if not len(records):
            return
        for observer in self._observers:
            try:
                observer(records)
            except Exception:
                log.exception("live stream: record observer %r failed", observer)


def _iso_now() -> str:
    return iso_utc(time.time())
