"""Shared memory between the control_core worker and its supervisor.

Three kinds of segment, each a ``multiprocessing.shared_memory`` block named ``f"{prefix}_{purpose}"``
(see :func:`segment_names`):

* :class:`TelemetryRing` / :class:`RingReader` — one telemetry record per tick, one writer (the
  worker), any number of readers (recorder, live stream), each with its own cursor.
* :class:`StatusBlock` — the line state, latched trip and first-out cause, active recipe and model,
  heartbeats both ways and timing statistics, read as one consistent snapshot.
* :class:`CommandChannel` — a mailbox from the supervisor to the worker; each command is
  acknowledged with a result.

Every segment starts with a 64-byte header of eight native uint64 words, word 0 a magic number that
names the kind and is written *last* by the creator, so an attach that races the creation fails with
:class:`SharedMemoryError` (retry) instead of reading a half-built header.

Memory ordering. The seqlocks below rely on stores becoming visible in program order and loads not
being reordered with other loads (x86-64 TSO), and on aligned 8-byte loads and stores being atomic.
Each protocol step is a separate numpy call, so neither CPython nor the C compiler reorders them.
On weakly ordered CPUs (aarch64) the protocols would need explicit fences.

Linux pitfalls handled here:

* Only the creator unlinks (``close()`` of the creating object); attaching objects only unmap.
* Python 3.11 registers *attached* segments with ``multiprocessing.resource_tracker`` too, so a
  reader's exit would unlink the writer's segment (bpo-39959; 3.11 has no ``track=False``).
  :func:`_attach_segment` suppresses that one registration rather than unregistering afterwards,
  because the tracker keeps one entry per name: when reader and creator share a tracker (children
  started by ``multiprocessing``), unregistering would also drop the creator's entry.
* A numpy view used after ``SharedMemory.close()`` reads unmapped memory and segfaults. The views
  live only inside these objects, every method returns copies, and ``close()`` drops the views
  before unmapping; any later call raises :class:`SharedMemoryError`.
* A worker killed with SIGKILL unlinks nothing: the supervisor calls :func:`cleanup` with the names.
"""

from __future__ import annotations

import contextlib
import enum
import json
import os
import re
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from types import TracebackType
from typing import Any, Final, Literal, Self

import numpy as np

from control_core.errors import ConfigError, SharedMemoryError
from control_core.runtime.pacing import TimingSummary
from control_core.runtime.telemetry import TELEMETRY_DTYPE, LineState, dtype_fingerprint

HEADER_BYTES: Final = 64
_VERSION: Final = 1
_NAME_RE: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,200}$")
_MAGIC_RING: Final = int.from_bytes(b"R2RRING1", "little")
_MAGIC_STATUS: Final = int.from_bytes(b"R2RSTAT1", "little")
_MAGIC_COMMANDS: Final = int.from_bytes(b"R2RCMDS1", "little")
# header words common to every segment
_H_MAGIC, _H_VERSION = 0, 1


# --- segment names and lifetime -----------------------------------------------------------------


@dataclass(frozen=True)
class SegmentNames:
    """The names of the three segments of one worker."""

    ring: str
    status: str
    commands: str

    def all(self) -> tuple[str, str, str]:
        """All three names, e.g. for :func:`cleanup`."""
        return (self.ring, self.status, self.commands)


def segment_names(prefix: str) -> SegmentNames:
    """Segment names ``f"{prefix}_ring"``, ``f"{prefix}_status"``, ``f"{prefix}_cmd"``.

    ``prefix`` must be 1–201 characters of ``[A-Za-z0-9_.-]`` starting with a letter or digit
    (POSIX shared-memory names live in one flat namespace, ``/dev/shm``).
    """
    if not _NAME_RE.fullmatch(prefix):
        raise ConfigError(
            f"shared-memory prefix={prefix!r} is invalid: use 1-201 characters of [A-Za-z0-9_.-], "
            "starting with a letter or digit"
        )
    return SegmentNames(ring=f"{prefix}_ring", status=f"{prefix}_status", commands=f"{prefix}_cmd")


def _check_name(name: str) -> None:
    if not _NAME_RE.fullmatch(name):
        raise ConfigError(f"shared-memory name={name!r} is invalid: use 1-201 characters of [A-Za-z0-9_.-]")


def _create_segment(name: str, size: int) -> SharedMemory:
    _check_name(name)
    try:
        return SharedMemory(name=name, create=True, size=size)
    except FileExistsError as exc:
        raise SharedMemoryError(
            f"shared-memory segment {name!r} already exists (left by a killed worker? call cleanup())"
        ) from exc
    except OSError as exc:
        raise SharedMemoryError(f"cannot create shared-memory segment {name!r} ({size} bytes): {exc}") from exc


_ATTACH_LOCK: Final = threading.Lock()


def _attach_segment(name: str) -> SharedMemory:
    """Map an existing segment without registering it with the resource tracker (see module doc)."""
    _check_name(name)
    with _ATTACH_LOCK:
        original = resource_tracker.register

        def register(resource: str, rtype: str) -> None:
            if not (rtype == "shared_memory" and resource.lstrip("/") == name):
                original(resource, rtype)

        resource_tracker.register = register  # type: ignore[assignment]
        try:
            return SharedMemory(name=name, create=False)
        except FileNotFoundError as exc:
            raise SharedMemoryError(f"no shared-memory segment named {name!r}") from exc
        except OSError as exc:
            raise SharedMemoryError(f"cannot attach shared-memory segment {name!r}: {exc}") from exc
        finally:
            resource_tracker.register = original


def cleanup(names: Iterable[str]) -> list[str]:
    """Unlink the named segments if they exist; return the names that were removed.

    For the supervisor after its worker died without closing (SIGKILL, crash). Missing names are
    ignored, so calling it twice, or after the dead process's own resource tracker cleaned up, is fine.
    Processes that still map a segment keep their mapping; the name is gone for new attaches.
    """
    removed = []
    for name in names:
        _check_name(name)
        try:
            shm = SharedMemory(name=name, create=False)  # registers with this process's tracker...
        except FileNotFoundError:
            continue
        shm.close()
        try:
            shm.unlink()  # ...and unlink() unregisters it again
        except FileNotFoundError:
            resource_tracker.unregister(f"/{name}", "shared_memory")  # someone else won the race
            continue
        removed.append(name)
    return removed


class _Segment:
    """Lifetime of one mapping: subclasses keep their numpy views in ``_views`` and nowhere else."""

    _views: Any

    def __init__(self, shm: SharedMemory, *, owner: bool) -> None:
        self._shm: SharedMemory | None = shm
        self._owner = owner
        self._name = shm.name

    @property
    def name(self) -> str:
        """The segment's name (without the leading slash)."""
        return self._name

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run; every other method then raises SharedMemoryError."""
        return self._shm is None

    def _closed_error(self) -> SharedMemoryError:
        return SharedMemoryError(f"shared-memory segment {self._name!r} is closed")

    def close(self) -> None:
        """Drop the numpy views, unmap, and unlink if this object created the segment. Idempotent."""
        shm, self._shm = self._shm, None
        if shm is None:
            return
        self._views = None
        try:
            shm.close()
        except BufferError as exc:  # a view escaped: a bug here, not in the caller
            raise SharedMemoryError(f"segment {self._name!r} still has views exported") from exc
        finally:
            if self._owner:
                try:
                    shm.unlink()
                except FileNotFoundError:
                    resource_tracker.unregister(f"/{self._name}", "shared_memory")

    def __del__(self) -> None:
        # Dropped without close(): unmap (views first, or SharedMemory's own __del__ fails on the
        # exported buffer) but do not unlink; the resource tracker unlinks at exit with a warning.
        shm, self._shm = getattr(self, "_shm", None), None
        if shm is not None:
            self._views = None
            with contextlib.suppress(BufferError, OSError):
                shm.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _header(shm: SharedMemory) -> np.ndarray:
    return np.ndarray((HEADER_BYTES // 8,), dtype=np.uint64, buffer=shm.buf)


def _check_header(name: str, header: np.ndarray, magic: int) -> None:
    if int(header[_H_MAGIC]) != magic:
        raise SharedMemoryError(f"segment {name!r} is not initialised or is not the expected kind")
    if int(header[_H_VERSION]) != _VERSION:
        raise SharedMemoryError(
            f"segment {name!r} has layout version {int(header[_H_VERSION])}, this build reads {_VERSION}"
        )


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


class _RingBase(_Segment):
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

    def _v(self) -> _RingViews:
        if self._views is None:
            raise self._closed_error()
        return self._views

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
    write index, writer pid), then ``capacity`` slots of :data:`SLOT_DTYPE` (200 bytes): a uint64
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
        shm = _attach_segment(name)
        try:
            header = _header(shm)
            _check_header(name, header, _MAGIC_RING)
            if int(header[_R_FINGERPRINT]) != dtype_fingerprint(TELEMETRY_DTYPE):
                raise SharedMemoryError(f"ring {name!r} was written with another telemetry record layout")
            if int(header[_R_SLOT_BYTES]) != SLOT_DTYPE.itemsize:
                raise SharedMemoryError(f"ring {name!r} has {int(header[_R_SLOT_BYTES])}-byte slots")
            if shm.size < HEADER_BYTES + int(header[_R_CAPACITY]) * SLOT_DTYPE.itemsize:
                raise SharedMemoryError(f"ring {name!r} is smaller than its header says")
            del header
        except BaseException:
            shm.close()
            raise
        return cls(shm, start=start)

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


# --- status block -------------------------------------------------------------------------------

# status header words
_S_FINGERPRINT, _S_SEQ, _S_WORKER_HB, _S_SUPERVISOR_HB, _S_TICK = 2, 3, 4, 5, 6
TEXT_BYTES: Final = 120
ID_BYTES: Final = 64
KIND_BYTES: Final = 32
STATUS_DTYPE: Final = np.dtype(
    [
        ("state", np.int32),
        ("tripped", np.uint8),
        ("first_out_code", np.int32),
        ("cause_text", f"S{TEXT_BYTES}"),
        ("fault_kind", f"S{KIND_BYTES}"),
        ("recipe_id", f"S{ID_BYTES}"),
        ("recipe_version", np.int64),
        ("model_id", f"S{ID_BYTES}"),
        ("worker_pid", np.int64),
        ("compute_p50_us", np.float64),
        ("compute_p99_us", np.float64),
        ("compute_max_us", np.float64),
        ("lateness_p99_us", np.float64),
        ("lateness_max_us", np.float64),
        ("deadline_misses", np.uint64),
        ("consecutive_misses", np.uint64),
    ],
    align=True,
)


@dataclass(frozen=True)
class StatusSnapshot:
    """One consistent read of the status block (units in the names; strings already decoded).

    ``worker_heartbeat``, ``supervisor_heartbeat`` and ``tick`` are single atomic words read next to
    the seqlocked part, not inside it: each is exact, but they may be one tick apart from the rest.
    """

    state: LineState
    tripped: bool
    first_out_code: int
    cause_text: str
    fault_kind: str
    recipe_id: str
    recipe_version: int
    model_id: str
    worker_pid: int
    compute_p50_us: float
    compute_p99_us: float
    compute_max_us: float
    lateness_p99_us: float
    lateness_max_us: float
    deadline_misses: int
    consecutive_misses: int
    worker_heartbeat: int
    supervisor_heartbeat: int
    tick: int


def _fit_utf8(text: str, size: int) -> bytes:
    """``text`` as UTF-8, truncated to ``size`` bytes without splitting a character."""
    return text.encode("utf-8")[:size].decode("utf-8", "ignore").encode("utf-8")


@dataclass
class _StatusViews:
    header: np.ndarray
    payload: np.ndarray  # 0-d STATUS_DTYPE


class StatusBlock(_Segment):
    """The worker's status, written by the worker, read by anyone; heartbeats in both directions.

    Memory layout: the 64-byte header (magic, version, fingerprint, seqlock word, worker heartbeat,
    supervisor heartbeat, tick), then one :data:`STATUS_DTYPE` record.

    Writers: the worker alone calls :meth:`update` and :meth:`beat_worker`; the supervisor alone
    calls :meth:`beat_supervisor`. The heartbeats and the tick are single aligned words (atomic, no
    lock). The record is seqlocked: :meth:`update` makes the sequence word odd, writes the fields,
    makes it even; :meth:`snapshot` reads the word, copies the record, reads the word again and
    retries until both reads are equal and even.
    """

    _views: _StatusViews | None

    @classmethod
    def create(cls, name: str) -> Self:
        """Create the block (state IDLE, counters 0, ``worker_pid`` this process); unlinked on close."""
        shm = _create_segment(name, HEADER_BYTES + STATUS_DTYPE.itemsize)
        header = _header(shm)
        header[_S_FINGERPRINT] = dtype_fingerprint(STATUS_DTYPE)
        header[_H_VERSION] = _VERSION
        header[_H_MAGIC] = _MAGIC_STATUS
        del header
        block = cls(shm, owner=True)
        block.update(state=LineState.IDLE, worker_pid=os.getpid())
        return block

    @classmethod
    def attach(cls, name: str) -> Self:
        """Attach to an existing block (never unlinks it)."""
        shm = _attach_segment(name)
        try:
            header = _header(shm)
            _check_header(name, header, _MAGIC_STATUS)
            if int(header[_S_FINGERPRINT]) != dtype_fingerprint(STATUS_DTYPE):
                raise SharedMemoryError(f"status block {name!r} has another layout")
            del header
        except BaseException:
            shm.close()
            raise
        return cls(shm, owner=False)

    def __init__(self, shm: SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        payload = np.ndarray((), dtype=STATUS_DTYPE, buffer=shm.buf, offset=HEADER_BYTES)
        self._views = _StatusViews(header=_header(shm), payload=payload)

    def _v(self) -> _StatusViews:
        if self._views is None:
            raise self._closed_error()
        return self._views

    def update(
        self,
        *,
        state: LineState | None = None,
        tripped: bool | None = None,
        first_out_code: int | None = None,
        cause_text: str | None = None,
        fault_kind: str | None = None,
        recipe_id: str | None = None,
        recipe_version: int | None = None,
        model_id: str | None = None,
        worker_pid: int | None = None,
        timing: TimingSummary | None = None,
        deadline_misses: int | None = None,
        consecutive_misses: int | None = None,
    ) -> None:
        """Worker side: change the given fields as one atomic update (others keep their values).

        Strings are stored as UTF-8 truncated to their field (``cause_text`` 120 bytes, ids 64,
        ``fault_kind`` — the isolated kind of the latched trip, an alarm kind of the service — 32).
        ``timing`` sets the compute p50/p99/max and lateness p99/max fields.
        """
        changes: dict[str, object] = {}
        if state is not None:
            try:
                changes["state"] = int(LineState(state))
            except ValueError as exc:
                raise ConfigError(f"status state={state!r} is not a LineState code") from exc
        if tripped is not None:
            changes["tripped"] = int(bool(tripped))
        if first_out_code is not None:
            changes["first_out_code"] = first_out_code
        if cause_text is not None:
            changes["cause_text"] = _fit_utf8(cause_text, TEXT_BYTES)
        if fault_kind is not None:
            changes["fault_kind"] = _fit_utf8(fault_kind, KIND_BYTES)
        if recipe_id is not None:
            changes["recipe_id"] = _fit_utf8(recipe_id, ID_BYTES)
        if recipe_version is not None:
            changes["recipe_version"] = recipe_version
        if model_id is not None:
            changes["model_id"] = _fit_utf8(model_id, ID_BYTES)
        if worker_pid is not None:
            changes["worker_pid"] = worker_pid
        if timing is not None:
            changes["compute_p50_us"] = timing.compute_p50_us
            changes["compute_p99_us"] = timing.compute_p99_us
            changes["compute_max_us"] = timing.compute_max_us
            changes["lateness_p99_us"] = timing.lateness_p99_us
            changes["lateness_max_us"] = timing.lateness_max_us
        if deadline_misses is not None:
            changes["deadline_misses"] = deadline_misses
        if consecutive_misses is not None:
            changes["consecutive_misses"] = consecutive_misses
        v = self._v()
        staged = v.payload.copy()  # convert every value before touching shared memory
        try:
            for key, value in changes.items():
                staged[key] = value
        except (OverflowError, ValueError, TypeError) as exc:
            raise ConfigError(f"status update {changes!r} does not fit the status block: {exc}") from exc
        seq = int(v.header[_S_SEQ])
        v.header[_S_SEQ] = seq + 1  # odd: being written
        v.payload[...] = staged
        v.header[_S_SEQ] = seq + 2  # even: consistent

    def beat_worker(self, tick: int) -> None:
        """Worker side, every tick: store the tick and advance the worker heartbeat by one."""
        v = self._views
        if v is None:
            raise self._closed_error()
        v.header[_S_TICK] = tick
        v.header[_S_WORKER_HB] += 1

    def beat_supervisor(self) -> None:
        """Supervisor side: advance the supervisor heartbeat by one (the worker's watchdog reads it)."""
        self._v().header[_S_SUPERVISOR_HB] += 1

    @property
    def worker_heartbeat(self) -> int:
        """Monotonic counter advanced by the worker each tick."""
        return int(self._v().header[_S_WORKER_HB])

    @property
    def supervisor_heartbeat(self) -> int:
        """Monotonic counter advanced by the supervisor."""
        return int(self._v().header[_S_SUPERVISOR_HB])

    def snapshot(self, stuck_after_s: float = 0.5) -> StatusSnapshot:
        """A consistent copy of the block.

        Retries while the writer is mid-update, yielding the CPU after a few tries (a writer
        preempted with the sequence word odd needs the core this reader would spin on). Raises
        SharedMemoryError when the sequence word stays at one odd value for ``stuck_after_s``:
        the worker died between the two stores of an update.
        """
        v = self._v()
        deadline = time.monotonic() + stuck_after_s
        last_seq = -1
        tries = 0
        while True:
            before = int(v.header[_S_SEQ])
            record = v.payload.copy()
            after = int(v.header[_S_SEQ])
            if before == after and not before & 1:
                break
            tries += 1
            if after != last_seq:  # the writer is making progress: not stuck
                last_seq = after
                deadline = time.monotonic() + stuck_after_s
            elif time.monotonic() > deadline:
                raise SharedMemoryError(f"status block {self._name!r} stuck mid-update (writer died?)")
            if tries > 16:
                time.sleep(0 if tries < 64 else 50e-6)
        fields = dict(zip(STATUS_DTYPE.names or (), record.item(), strict=True))  # NULs stripped
        for key in ("cause_text", "fault_kind", "recipe_id", "model_id"):
            fields[key] = fields[key].decode("utf-8", "replace")
        fields["state"] = LineState(fields["state"])
        fields["tripped"] = bool(fields["tripped"])
        return StatusSnapshot(
            **fields,
            worker_heartbeat=int(v.header[_S_WORKER_HB]),
            supervisor_heartbeat=int(v.header[_S_SUPERVISOR_HB]),
            tick=int(v.header[_S_TICK]),
        )


# --- command channel ----------------------------------------------------------------------------


class CommandKind(enum.IntEnum):
    """What a command asks the worker to do; the payload (JSON) is defined by the worker."""

    START = 1
    """Start a run; payload: the recipe JSON."""
    STOP = 2
    """Controlled stop; no payload."""
    ESTOP = 3
    """Emergency stop: latch a trip, zero torque now; no payload."""
    RESET = 4
    """Clear a latched trip (the line returns to IDLE); no payload."""
    SETPOINT = 5
    """Change a setpoint of the running recipe; payload: the changed setpoints."""
    LOAD_MODEL = 6
    """Load a monitor model; payload: its path (and id)."""
    INJECT_FAULT = 7
    """Simulator only: inject a fault; payload: the fault kind and parameters."""


@dataclass(frozen=True)
class Command:
    """A command as the worker receives it."""

    command_id: int
    kind: CommandKind
    payload: bytes

    def json(self) -> Any:
        """The payload decoded as JSON (None for an empty payload)."""
        return json.loads(self.payload) if self.payload else None


@dataclass(frozen=True)
class CommandResult:
    """The worker's acknowledgement of one command."""

    command_id: int
    ok: bool
    message: str


# command header words
_C_SLOTS, _C_PAYLOAD_BYTES, _C_POSTED, _C_TAKEN = 2, 3, 4, 5
MESSAGE_BYTES: Final = 240
DEFAULT_PAYLOAD_BYTES: Final = 16 * 1024
_RESULT_CACHE: Final = 256


def _command_slot_dtype(payload_bytes: int) -> np.dtype[np.void]:
    return np.dtype(
        [
            ("command_id", np.uint64),
            ("result_id", np.uint64),
            ("kind", np.uint32),
            ("payload_len", np.uint32),
            ("ok", np.uint8),
            ("message", f"S{MESSAGE_BYTES}"),
            ("payload", np.uint8, (payload_bytes,)),
        ],
        align=True,
    )


@dataclass
class _CommandViews:
    header: np.ndarray
    slots: np.ndarray


class CommandChannel(_Segment):
    """Mailbox from the supervisor (one sender) to the worker (one receiver), with acknowledgements.

    Memory layout: the 64-byte header (magic, version, slot count, payload size, ``posted`` = ids
    sent so far, ``taken`` = ids the receiver has picked up), then ``slots`` fixed-size slots
    (command id, result id, kind, payload length, ok flag, result message, payload bytes).

    Protocol. Command ids count 1, 2, 3, ...; command ``k`` lives in slot ``(k - 1) % slots``.

    * :meth:`send` (supervisor) refuses a slot whose previous command is not acknowledged yet
      (SharedMemoryError "channel full"), keeps that old result in a local cache, fills the slot
      and *then* publishes by setting ``posted = k``.
    * :meth:`poll` (worker, every tick) compares ``posted`` with its own count of taken commands —
      one integer compare when nothing is pending — and copies out each new command.
    * :meth:`ack` (worker) writes ``ok`` and the message, *then* ``result_id = k``.
    * :meth:`wait_result` (supervisor) polls ``result_id == k`` with a deadline, sleeping from 20 µs
      up to 1 ms between checks (never past the deadline).

    Each word has one writer and each field is published by a later aligned store, so no lock is
    needed across processes. ``send`` and ``wait_result`` take a thread lock so that several threads
    of the supervisor may share one channel.
    """

    _views: _CommandViews | None

    @classmethod
    def create(cls, name: str, *, slots: int = 16, payload_bytes: int = DEFAULT_PAYLOAD_BYTES) -> Self:
        """Create the channel: ``1 <= slots <= 1024``, ``64 <= payload_bytes <= 1 MiB``."""
        if not 1 <= slots <= 1024:
            raise ConfigError(f"command channel slots={slots} is out of range: need 1 <= slots <= 1024")
        if not 64 <= payload_bytes <= 1 << 20:
            raise ConfigError(f"command payload_bytes={payload_bytes} is out of range: need 64 to 1048576")
        slot_dtype = _command_slot_dtype(payload_bytes)
        shm = _create_segment(name, HEADER_BYTES + slots * slot_dtype.itemsize)
        header = _header(shm)
        header[_C_SLOTS] = slots
        header[_C_PAYLOAD_BYTES] = payload_bytes
        header[_H_VERSION] = _VERSION
        header[_H_MAGIC] = _MAGIC_COMMANDS
        del header
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> Self:
        """Attach to an existing channel; a receiver resumes after the last command taken."""
        shm = _attach_segment(name)
        try:
            header = _header(shm)
            _check_header(name, header, _MAGIC_COMMANDS)
            slot_bytes = _command_slot_dtype(int(header[_C_PAYLOAD_BYTES])).itemsize
            if shm.size < HEADER_BYTES + int(header[_C_SLOTS]) * slot_bytes:
                raise SharedMemoryError(f"command channel {name!r} is smaller than its header says")
            del header
        except BaseException:
            shm.close()
            raise
        return cls(shm, owner=False)

    def __init__(self, shm: SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        header = _header(shm)
        self._n_slots = int(header[_C_SLOTS])
        self._payload_bytes = int(header[_C_PAYLOAD_BYTES])
        dtype = _command_slot_dtype(self._payload_bytes)
        slots = np.ndarray((self._n_slots,), dtype=dtype, buffer=shm.buf, offset=HEADER_BYTES)
        self._views = _CommandViews(header=header, slots=slots)
        self._taken = int(header[_C_TAKEN])
        self._pending: set[int] = set()
        self._results: OrderedDict[int, CommandResult] = OrderedDict()
        self._lock = threading.Lock()

    def _v(self) -> _CommandViews:
        if self._views is None:
            raise self._closed_error()
        return self._views

    @property
    def payload_bytes(self) -> int:
        """Largest payload a command may carry."""
        return self._payload_bytes

    # supervisor side

    def send(self, kind: CommandKind, payload: bytes | str | Mapping[str, Any] | None = None) -> int:
        """Post a command and return its id; a mapping is sent as JSON, a str as UTF-8."""
        try:
            kind = CommandKind(kind)
        except ValueError as exc:
            known = [k.name for k in CommandKind]
            raise ConfigError(f"command kind={kind!r} is unknown: use one of {known}") from exc
        if payload is None:
            data = b""
        elif isinstance(payload, bytes):
            data = payload
        elif isinstance(payload, str):
            data = payload.encode("utf-8")
        else:
            data = json.dumps(payload, separators=(",", ":")).encode("utf-8")
        if len(data) > self._payload_bytes:
            raise ConfigError(f"command payload is {len(data)} bytes; the limit is {self._payload_bytes}")
        with self._lock:
            v = self._v()
            command_id = int(v.header[_C_POSTED]) + 1
            slot = v.slots[(command_id - 1) % self._n_slots]  # a view of one slot
            previous = int(slot["command_id"])
            if previous:
                if int(slot["result_id"]) != previous:
                    raise SharedMemoryError(
                        f"command channel {self._name!r} full: command {previous} not acknowledged yet"
                    )
                self._cache(self._read_result(slot, previous))
            slot["result_id"] = 0
            slot["kind"] = int(kind)
            slot["payload_len"] = len(data)
            slot["payload"][: len(data)] = np.frombuffer(data, dtype=np.uint8)
            slot["command_id"] = command_id
            del slot
            v.header[_C_POSTED] = command_id  # publish
        return command_id

    def result(self, command_id: int) -> CommandResult | None:
        """The acknowledgement of ``command_id`` if the worker has given it, else None."""
        with self._lock:
            cached = self._results.get(command_id)
            if cached is not None:
                return cached
            v = self._v()
            if not 1 <= command_id <= int(v.header[_C_POSTED]):
                raise ConfigError(f"command_id={command_id} was never sent on {self._name!r}")
            slot = v.slots[(command_id - 1) % self._n_slots]
            if int(slot["command_id"]) != command_id:
                raise ConfigError(f"command_id={command_id} is too old: its result was discarded")
            if int(slot["result_id"]) != command_id:
                return None
            return self._read_result(slot, command_id)

    def wait_result(self, command_id: int, timeout_s: float) -> CommandResult:
        """Block until the worker acknowledges ``command_id``; TimeoutError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        pause_s = 20e-6
        while True:
            found = self.result(command_id)
            if found is not None:
                return found
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0:
                raise TimeoutError(f"command {command_id} not acknowledged within {timeout_s} s")
            time.sleep(min(pause_s, remaining_s))
            pause_s = min(2 * pause_s, 1e-3)

    def _read_result(self, slot: np.ndarray, command_id: int) -> CommandResult:
        message = bytes(slot["message"]).decode("utf-8", "replace")
        return CommandResult(command_id=command_id, ok=bool(slot["ok"]), message=message)

    def _cache(self, result: CommandResult) -> None:
        self._results[result.command_id] = result
        while len(self._results) > _RESULT_CACHE:
            self._results.popitem(last=False)

    # worker side

    def poll(self) -> list[Command]:
        """New commands since the last poll, in order (an empty list costs one integer compare).

        A command of a kind this build does not know is acknowledged as failed at once and not
        returned.
        """
        v = self._views
        if v is None:
            raise self._closed_error()
        if v.header[_C_POSTED] == self._taken:
            return []
        posted = int(v.header[_C_POSTED])
        commands = []
        for command_id in range(self._taken + 1, posted + 1):
            slot = v.slots[(command_id - 1) % self._n_slots]
            if int(slot["command_id"]) != command_id:
                raise SharedMemoryError(f"command channel {self._name!r}: slot of {command_id} overwritten")
            payload = bytes(slot["payload"][: int(slot["payload_len"])])
            code = int(slot["kind"])
            self._pending.add(command_id)
            if code in CommandKind._value2member_map_:
                commands.append(Command(command_id, CommandKind(code), payload))
            else:
                self.ack(command_id, False, f"unknown command kind code {code}")
        self._taken = posted
        v.header[_C_TAKEN] = posted
        return commands

    def ack(self, command_id: int, ok: bool, message: str = "") -> None:
        """Acknowledge a polled command; ``message`` is stored as UTF-8, truncated to 240 bytes."""
        if command_id not in self._pending:
            raise ConfigError(f"command_id={command_id} is not pending on {self._name!r}")
        slot = self._v().slots[(command_id - 1) % self._n_slots]
        slot["ok"] = int(bool(ok))
        slot["message"] = _fit_utf8(message, MESSAGE_BYTES)
        slot["result_id"] = command_id  # publish the result
        self._pending.discard(command_id)

    def abandon_unacknowledged(self, message: str = "worker restarted before acknowledging") -> int:
        """Worker side, after attaching in place of a dead worker: fail the commands it took but never
        acknowledged, so the supervisor is not left waiting and their slots free up. Returns how many.
        """
        v = self._v()
        count = 0
        for command_id in range(max(1, self._taken - self._n_slots + 1), self._taken + 1):
            slot = v.slots[(command_id - 1) % self._n_slots]
            if int(slot["command_id"]) == command_id and int(slot["result_id"]) != command_id:
                self._pending.add(command_id)
                self.ack(command_id, False, message)
                count += 1
        return count
