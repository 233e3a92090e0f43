"""The telemetry ring: one writer (:class:`TelemetryRing`), any number of readers (:class:`RingReader`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from typing import Any, Final, Literal, Self

import numpy as np

from control_core.errors import ConfigError, SharedMemoryError
from control_core.runtime.shm.segment import (
    _H_MAGIC,
    _H_VERSION,
    _MAGIC_RING,
    _VERSION,
    HEADER_BYTES,
    _attach_checked,
    _create_segment,
    _header,
    _Segment,
)
from control_core.runtime.telemetry import TELEMETRY_DTYPE, dtype_fingerprint

# --- telemetry ring -----------------------------------------------------------------------------

# ring header words
_R_CAPACITY, _R_SLOT_BYTES, _R_FINGERPRINT, _R_WRITE_INDEX, _R_WRITER_PID = 2, 3, 4, 5, 6
SLOT_DTYPE: Final = np.dtype([("seq", np.uint64), ("rec", TELEMETRY_DTYPE)], align=True)
MAX_CAPACITY: Final = 1 << 24


@dataclass
class _RingViews:
    header: np.ndarray
    seq: np.ndarray  # (capacity,) uint64, strided
    rec: np.ndarray  # (capacity,) TELEMETRY_DTYPE, strided: the writer assigns into it
    rec_bytes: np.ndarray  # (capacity, itemsize) uint8: the reader copies rows of raw bytes


class _RingBase(_Segment[_RingViews]):
    _views: _RingViews | None

    def __init__(self, shm: SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        header = _header(shm)
        capacity = int(header[_R_CAPACITY])
        slots = np.ndarray((capacity,), dtype=SLOT_DTYPE, buffer=shm.buf, offset=HEADER_BYTES)
        raw = np.ndarray((capacity, SLOT_DTYPE.itemsize), dtype=np.uint8, buffer=shm.buf, offset=HEADER_BYTES)
        rec_offset = SLOT_DTYPE.fields["rec"][1]  # type: ignore[index]
        self._capacity = capacity
        self._views = _RingViews(
            header=header,
            seq=slots["seq"],
            rec=slots["rec"],
            rec_bytes=raw[:, rec_offset : rec_offset + TELEMETRY_DTYPE.itemsize],
        )


    @property
    def capacity(self) -> int:
        """Number of slots; a reader more than this many records behind loses the excess."""
        return self._capacity

    @property
    def write_index(self) -> int:
        """Number of records published so far (the global index of the next record)."""
        return int(self._v().header[_R_WRITE_INDEX])


class TelemetryRing(_RingBase):
    """The writer end of the telemetry ring; it creates (and on close unlinks) the segment.

    Memory layout: the 64-byte header (magic, version, capacity, slot size, dtype fingerprint,
    write index, writer pid), then ``capacity`` slots of :data:`SLOT_DTYPE` (232 bytes): a uint64
    sequence word followed by one :data:`TELEMETRY_DTYPE` record.

    Seqlock protocol for record ``n`` (global index; slot ``n % capacity``), in this order:

    1. ``seq[slot] = 2n + 1`` — odd: the slot is being rewritten;
    2. copy the record into the slot;
    3. ``seq[slot] = 2n + 2`` — even, and encodes *which* record the slot holds;
    4. ``header.write_index = n + 1``.

    Because the sequence word encodes the record index, it only ever grows, so a reader can tell
    "record n, complete" from "being rewritten" and from "already overwritten by n + capacity"
    without ABA ambiguity.
    """

    @classmethod
    def create(cls, name: str, capacity: int) -> Self:
        """Create the segment ``name`` with ``capacity`` slots (2 ≤ capacity ≤ 2**24)."""
        if not 2 <= capacity <= MAX_CAPACITY:
            raise ConfigError(f"ring capacity={capacity} is out of range: need 2 <= capacity <= 2**24")
        shm = _create_segment(name, HEADER_BYTES + capacity * SLOT_DTYPE.itemsize)
        header = _header(shm)
        header[_R_CAPACITY] = capacity
        header[_R_SLOT_BYTES] = SLOT_DTYPE.itemsize
        header[_R_FINGERPRINT] = dtype_fingerprint(TELEMETRY_DTYPE)
        header[_R_WRITE_INDEX] = 0
        header[_R_WRITER_PID] = os.getpid()
        header[_H_VERSION] = _VERSION
        header[_H_MAGIC] = _MAGIC_RING  # last: marks the header complete
        del header
        return cls(shm, owner=True)

    def __init__(self, shm: SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        self._next = int(self._v().header[_R_WRITE_INDEX])

    def write(self, record: tuple[Any, ...] | np.ndarray | np.void) -> int:
        """Publish one record and return its global index.

        ``record`` is a tuple in :data:`TELEMETRY_DTYPE` field order, a ``np.void`` of that dtype or
        a 0-d / length-1 array of it (the fastest: a plain memory copy). No allocation beyond the
        Python integers of the sequence words. If the record cannot be converted the exception
        propagates and nothing is published (the index is reused by the next write).
        """
        v = self._views
        if v is None:
            raise self._closed_error()
        n = self._next
        slot = n % self._capacity
        v.seq[slot] = 2 * n + 1  # odd: slot being rewritten
        v.rec[slot] = record
        v.seq[slot] = 2 * n + 2  # even: record n complete
        v.header[_R_WRITE_INDEX] = n + 1
        self._next = n + 1
        return n


class RingReader(_RingBase):
    """A reader of the telemetry ring with its own cursor (the global index of the next record).

    :meth:`read_new` copies the records between the cursor and the write index in three passes —
    all sequence words, then all records, then all sequence words again — and keeps a record only if
    both reads of its sequence word equal ``2n + 2`` (record ``n``, complete, unchanged while copied).
    Anything else means the writer lapped this reader and record ``n`` is gone for good (its slot
    now holds ``n + capacity`` or is being rewritten with it): the record is counted as skipped,
    never retried and never returned torn. When the cursor is more than ``capacity`` behind, the
    reader jumps to ``capacity / 8`` records past the oldest slot (headroom, so that a reader that
    fell behind does not keep copying the slots the writer is overwriting) and counts the jump as
    skipped. Records
    are returned in strictly increasing index order; returned plus skipped always equals the
    distance the cursor advanced.
    """

    @classmethod
    def attach(cls, name: str, start: Literal["oldest", "latest"] = "oldest") -> Self:
        """Attach to the ring ``name``.

        ``start="oldest"`` begins with the oldest record still in the ring (what a recorder wants);
        ``"latest"`` with the next record written (what a live display wants). Records written before
        attaching and already overwritten are not counted as skipped.
        """
        if start not in ("oldest", "latest"):
            raise ConfigError(f"start={start!r} must be 'oldest' or 'latest'")
        def check(header: np.ndarray, shm: SharedMemory) -> None:
            if int(header[_R_FINGERPRINT]) != dtype_fingerprint(TELEMETRY_DTYPE):
                raise SharedMemoryError(f"ring {name!r} was written with another telemetry record layout")
            if int(header[_R_SLOT_BYTES]) != SLOT_DTYPE.itemsize:
                raise SharedMemoryError(f"ring {name!r} has {int(header[_R_SLOT_BYTES])}-byte slots")
            if shm.size < HEADER_BYTES + int(header[_R_CAPACITY]) * SLOT_DTYPE.itemsize:
                raise SharedMemoryError(f"ring {name!r} is smaller than its header says")

        return cls(_attach_checked(name, _MAGIC_RING, check), start=start)

    def __init__(self, shm: SharedMemory, *, start: Literal["oldest", "latest"]) -> None:
        super().__init__(shm, owner=False)
        w = self.write_index
        self._cursor = w if start == "latest" else max(0, w - self._capacity)
        self._skipped_total = 0
        self._torn_total = 0
        self._empty = np.zeros(0, dtype=TELEMETRY_DTYPE)
        self._empty.flags.writeable = False

    @property
    def cursor(self) -> int:
        """Global index of the next record this reader will look at."""
        return self._cursor

    @property
    def skipped_total(self) -> int:
        """Records this reader lost to overruns since it attached."""
        return self._skipped_total

    @property
    def torn_total(self) -> int:
        """Of those, records rejected because the writer rewrote the slot while it was being copied."""
        return self._torn_total

    def lag(self) -> int:
        """Records published but not yet read (may exceed the capacity when overrun)."""
        return self.write_index - self._cursor

    def _slot_ranges(self, begin: int, end: int) -> list[tuple[int, int]]:
        """The slot ranges holding global indices ``[begin, end)``: one, or two when it wraps."""
        first = begin % self._capacity
        last = first + (end - begin)
        if last <= self._capacity:
            return [(first, last)]
        return [(first, self._capacity), (0, last - self._capacity)]

    def _read_seq(self, ranges: list[tuple[int, int]]) -> np.ndarray:
        seq = self._v().seq
        return np.concatenate([seq[a:b] for a, b in ranges])

    def _copy_records(self, ranges: list[tuple[int, int]]) -> np.ndarray:
        """Copy the records of ``ranges`` out of shared memory as raw rows (a seam for the tests)."""
        rec_bytes = self._v().rec_bytes
        n = sum(b - a for a, b in ranges)
        records = np.empty(n, dtype=TELEMETRY_DTYPE)
        rows = records.view(np.uint8).reshape(n, TELEMETRY_DTYPE.itemsize)
        pos = 0
        for a, b in ranges:
            rows[pos : pos + b - a] = rec_bytes[a:b]
            pos += b - a
        return records

    def read_new(self, max_n: int = 4096) -> tuple[np.ndarray, int]:
        """Return ``(records, skipped)``: up to ``max_n`` new records in order, and how many were lost.

        ``records`` is a fresh array of :data:`TELEMETRY_DTYPE` (never a view of shared memory) and
        ``skipped`` the number of records between the old and the new cursor that were overwritten
        before they could be copied. With nothing new it returns an empty read-only array and 0.
        """
        if max_n < 1:
            raise ConfigError(f"max_n={max_n} must be >= 1")
        w = int(self._v().header[_R_WRITE_INDEX])
        cursor = self._cursor
        if w == cursor:
            return self._empty, 0
        if w < cursor:
            raise SharedMemoryError(f"ring {self._name!r} write index went backwards ({w} < {cursor})")
        begin = cursor
        if cursor < w - self._capacity:  # lapped: resume with headroom, or chase the writer forever
            begin = w - self._capacity + self._capacity // 8
        end = min(w, begin + max_n)
        ranges = self._slot_ranges(begin, end)
        expected = 2 * np.arange(begin, end, dtype=np.uint64) + np.uint64(2)
        before = self._read_seq(ranges)  # 1: sequence words
        records = self._copy_records(ranges)  # 2: the records
        after = self._read_seq(ranges)  # 3: sequence words again
        intact = (before == expected) & (after == expected)
        skipped = begin - cursor
        if not intact.all():
            if bool(((before < expected) | (after < expected)).any()):
                raise SharedMemoryError(f"ring {self._name!r}: a published slot holds an older record")
            self._torn_total += int(((before == expected) & ~intact).sum())
            skipped += int((~intact).sum())
            records = records[intact]
        self._cursor = end
        self._skipped_total += skipped
        return records, skipped
