"""The stream reader's handle on the live worker's telemetry ring and status block (reader thread only)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Final

import numpy as np

from control_core.errors import SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames, StatusBlock, StatusSnapshot
from control_core.runtime.telemetry import TELEMETRY_DTYPE

log = logging.getLogger(__name__)

READ_MAX_RECORDS: Final = 4096
RETRY_ATTACH_S: Final = 0.2
STALE_PROBE_S: Final = 0.5

NamesFn = Callable[[], SegmentNames | None]
GenerationFn = Callable[[], int]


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
