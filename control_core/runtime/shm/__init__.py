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

Modules: :mod:`.segment` (names, create/attach, header, :func:`cleanup`), :mod:`.ring`,
:mod:`.status`, :mod:`.commands`; everything public is re-exported here.
"""

from control_core.runtime.shm.commands import (
    DEFAULT_PAYLOAD_BYTES,
    MESSAGE_BYTES,
    Command,
    CommandChannel,
    CommandKind,
    CommandResult,
)
from control_core.runtime.shm.ring import MAX_CAPACITY, SLOT_DTYPE, RingReader, TelemetryRing
from control_core.runtime.shm.segment import HEADER_BYTES, SegmentNames, cleanup, segment_names
from control_core.runtime.shm.status import (
    ID_BYTES,
    KIND_BYTES,
    STATUS_DTYPE,
    TEXT_BYTES,
    StatusBlock,
    StatusSnapshot,
)

__all__ = [
    "DEFAULT_PAYLOAD_BYTES", "HEADER_BYTES", "ID_BYTES", "KIND_BYTES", "MAX_CAPACITY", "MESSAGE_BYTES",
    "SLOT_DTYPE", "STATUS_DTYPE", "TEXT_BYTES", "Command", "CommandChannel", "CommandKind", "CommandResult",
    "RingReader", "SegmentNames", "StatusBlock", "StatusSnapshot", "TelemetryRing", "cleanup", "segment_names",
]
