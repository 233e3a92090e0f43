"""The one reader of the telemetry ring and its fan-out, on a real in-process ring: every lossless consumer
gets every record in order (across worker generations), a stalled consumer slows nobody until its inbox is
full and then the wait is measured, latest-value consumers are fed on the reader's thread, a flush waits for
every lossless consumer to sync, and a ring a killed service left is recovered."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
from telemetry_helpers import publish, source_for

from backend.telemetry.reader import LANE_PERIOD_S, Batch, Delivery, TelemetryReader, _coalesced, _FlushMarker
from control_core.runtime.shm import TelemetryRing, cleanup, segment_names


@dataclass
class Collector:
    """A lossless consumer that keeps what it is given; ``hold`` stalls it until set."""

    name: str
    hold: threading.Event | None = None
    ticks: list[int] = field(default_factory=list)
    generations: list[int] = field(default_factory=list)
    finals: int = 0
    syncs: int = 0
    fail_first: bool = False

    def take(self, batch: Batch) -> None:
        if self.hold is not None:
            assert self.hold.wait(120.0), "held too long"
        self.generations.append(batch.generation)
        self.ticks.extend(int(t) for t in batch.records["tick"])
        self.finals += batch.final
        if self.fail_first and len(self.generations) == 1:
            raise RuntimeError("consumer bug")

    def idle(self) -> None:
        pass

    def sync(self) -> bool:
        self.syncs += 1
        return True


@dataclass
class Latest:
    name: str = "latest"
    last_tick: int | None = None
    threads: set[str] = field(default_factory=set)

    def offer(self, batch: Batch) -> None:
        self.threads.add(threading.current_thread().name)
        if len(batch.records):
            self.last_tick = int(batch.records["tick"][-1])


def test_every_lossless_consumer_gets_every_record_in_order_and_a_flush_waits_for_its_sync(
        ring: TelemetryRing) -> None:
    reader = TelemetryReader(source_for(ring))
    a, b, latest = Collector("a"), Collector("b", fail_first=True), Latest()
    reader.add_lossless(a)
    reader.add_lossless(b)
    reader.add_latest(latest)
    reader.start()
    try:
        for k in range(0, 3000, 250):
            publish(ring, k, 250, 1)
        assert reader.flush(5.0)
        assert a.ticks == list(range(3000)) and b.ticks == list(range(3000)), "a consumer's bug loses nothing"
        assert a.syncs >= 1 and b.syncs >= 1
        assert latest.last_tick == 2999 and latest.threads == {"r2r-telemetry-reader"}
        stats = reader.stats()
        by_name = {c.name: c for c in stats.consumers}
        assert by_name["a"].delivery is Delivery.LOSSLESS and by_name["a"].delivered_records == 3000
        assert by_name["b"].errors >= 1 and "consumer bug" in (by_name["b"].last_error or "")
        assert by_name["latest"].delivery is Delivery.LATEST and stats.skipped_records == 0
    finally:
        reader.stop()


def test_a_lane_takes_its_inbox_once_a_period_in_one_batch_per_run_of_continuing_batches(
        ring: TelemetryRing) -> None:
    """The ring is published to every 5 ms (5 records at 1 kHz) and the reader reads it every 10 ms; a lossless
    consumer is woken at most once a lane period (20 ms) and is handed what came meanwhile as one batch: every
    record, in order, in a quarter of the publications or fewer (never more, however loaded the machine)."""
    reader = TelemetryReader(source_for(ring))
    takes = Collector("takes")
    reader.add_lossless(takes)
    reader.start()
    try:
        t0 = time.monotonic()
        for k in range(0, 1000, 5):  # 1 s of a 1-kHz worker
            publish(ring, k, 5, 1)
            time.sleep(0.005)
        assert reader.flush(5.0)
        elapsed_s = time.monotonic() - t0
        assert takes.ticks == list(range(1000))
        assert len(takes.generations) <= elapsed_s / LANE_PERIOD_S + 2, (len(takes.generations), elapsed_s)
    finally:
        reader.stop()


def test_batches_are_joined_only_where_they_continue_one_another() -> None:
    def batch(gen: int, first: int, n: int, **kw: object) -> Batch:
        recs = np.zeros(n, dtype=[("tick", "i8")])
        recs["tick"] = np.arange(first, first + n)
        return Batch(gen, recs, **kw)  # type: ignore[arg-type]

    marker = _FlushMarker()
    inbox: list[Batch | _FlushMarker] = [
        batch(1, 0, 5), batch(1, 5, 5), batch(1, 10, 5, final=True), batch(2, 0, 5), batch(2, 5, 5),
        marker, batch(2, 10, 5), batch(2, 20, 5, skipped=5), batch(2, 25, 5, read_at_unix_s=9.0)]
    out = _coalesced(inbox)
    shapes = [m if isinstance(m, _FlushMarker) else (m.generation, [int(t) for t in m.records["tick"][[0, -1]]],
                                                      m.skipped, m.final) for m in out]
    assert shapes == [(1, [0, 14], 0, True), (2, [0, 9], 0, False), marker, (2, [10, 14], 0, False),
                      (2, [20, 29], 5, False)]
    assert isinstance(out[-1], Batch) and out[-1].read_at_unix_s == 9.0, "the later read's time"


def test_a_stalled_consumer_slows_nobody_until_its_inbox_is_full_then_holds_the_reader_measurably(
        ring: TelemetryRing) -> None:
    hold = threading.Event()
    reader = TelemetryReader(source_for(ring))
    stalled, other, latest = Collector("stalled", hold=hold), Collector("other"), Latest()
    reader.add_lossless(stalled, capacity_records=2000)
    reader.add_lossless(other)
    reader.add_latest(latest)
    reader.start()
    try:
        publish(ring, 0, 1500, 1)  # within the stalled consumer's inbox
        deadline = time.monotonic() + 10
        while len(other.ticks) < 1500 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert other.ticks == list(range(1500)) and latest.last_tick == 1499, "the others are not held up"
        assert reader.stats().consumers[0].blocked_s == 0.0
        publish(ring, 1500, 1300, 1)  # more than the stalled consumer's inbox holds: the reader waits for it
        deadline = time.monotonic() + 10
        while not reader.stats().consumers[0].waiting and time.monotonic() < deadline:
            time.sleep(0.01)
        assert reader.stats().consumers[0].waiting
        held_at = len(other.ticks)
        held = time.monotonic()
        while time.monotonic() - held < 0.3:  # held up behind the full inbox: the next lanes get nothing new
            assert len(other.ticks) == held_at < 2800
            time.sleep(0.02)
        hold.set()
        assert reader.flush(10.0)
        assert stalled.ticks == list(range(2800)) and other.ticks == list(range(2800))
        assert reader.stats().consumers[0].blocked_s > 0
    finally:
        hold.set()
        reader.stop()


def test_a_lost_worker_s_ring_is_drained_then_the_next_generation_is_read_from_its_start(
        ring: TelemetryRing) -> None:
    source = source_for(ring)
    reader = TelemetryReader(source)
    c = Collector("c")
    reader.add_lossless(c)
    reader.start()
    names2 = segment_names(f"{ring.name.removesuffix('_ring')}b")
    second = TelemetryRing.create(names2.ring, 4096)
    try:
        publish(ring, 0, 700, 1)
        source.alive = False
        assert reader.flush(5.0)
        assert c.finals == 1 and c.ticks == list(range(700))
        publish(second, 0, 300, 0)  # the new worker counts from 0, and published before we attached
        source.names = names2
        source.generation, source.alive = 2, True
        deadline = time.monotonic() + 5
        while len(c.ticks) < 1000 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert c.ticks == list(range(700)) + list(range(300)) and set(c.generations) == {1, 2}
    finally:
        reader.stop()
        second.close()
        cleanup(names2.all())


def test_a_ring_left_behind_is_recovered_as_generation_zero_before_the_reader_starts(ring: TelemetryRing) -> None:
    publish(ring, 0, 1234, 7)
    reader = TelemetryReader(source_for(ring))
    c = Collector("c")
    reader.add_lossless(c)
    try:
        assert reader.recover(segment_names(ring.name.removesuffix("_ring"))) == 1234
        assert c.ticks == list(range(1234)) and set(c.generations) == {0} and c.finals == 1 and c.syncs >= 1
        assert reader.recover(segment_names("r2r-no-such-ring")) == 0
    finally:
        reader.stop()
    assert np.all(np.diff(c.ticks) == 1)
