"""Process set-up for a real-time tick loop, and what the machine did to it.

:func:`prepare_realtime` is called once by the worker after start-up (everything imported, the
kernels compiled) and before its first paced tick:

* ``gc.freeze()`` after a full collection: the ~10⁵ objects of start-up (numpy, numba, the models)
  move to a permanent generation, so an automatic collection never walks them inside a tick; the
  tick itself allocates almost nothing the cyclic collector tracks.
* ``SCHED_FIFO`` at a middle priority when the process may have it (root or ``CAP_SYS_NICE``): the
  tick pre-empts ordinary processes of this machine. Linux's real-time throttling
  (``sched_rt_runtime_us``, 95 % by default) still bounds a runaway loop. Refused: the loop runs at
  normal priority and the reason is reported.
* optional CPU affinity (``cpu``): keep the loop on one core.
* a short GIL switch interval (``SWITCH_INTERVAL_S``, 0.1 ms instead of Python's 5 ms): when the
  worker's background thread (a start or a model load being prepared) holds the GIL, the loop gets
  it back within 0.1 ms instead of up to 5 ms. The background thread itself runs at normal priority
  on any CPU (:func:`background_thread_setup`), never at the loop's.

:func:`cpu_steal_ms` reads the time the hypervisor gave this VM's CPUs to someone else
(``/proc/stat``, "steal"): a stall no in-guest measure can prevent shows up there.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from typing import Any

FIFO_PRIORITY = 50
SWITCH_INTERVAL_S = 1e-4


def prepare_realtime(*, fifo: bool = True, cpu: int | None = None) -> dict[str, Any]:
    """Apply the set-up above; returns what was applied (and why not, where refused)."""
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    applied: dict[str, Any] = {"gc_frozen_objects": gc.get_freeze_count(), "switch_interval_s": SWITCH_INTERVAL_S}
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            applied["scheduler"] = f"SCHED_FIFO {FIFO_PRIORITY}"
        except (OSError, AttributeError) as exc:
            applied["scheduler"] = f"SCHED_OTHER (SCHED_FIFO refused: {exc})"
    else:
        applied["scheduler"] = "SCHED_OTHER"
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            applied["cpu"] = cpu
        except (OSError, ValueError) as exc:
            applied["cpu"] = f"not pinned ({exc})"
    return applied


def background_thread_setup() -> None:
    """Initializer of the worker's background thread: normal priority, any CPU of the process's set
    (a thread inherits the real-time policy and pinning of the loop that creates it)."""
    with suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with suppress(OSError, AttributeError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def describe(applied: dict[str, Any]) -> str:
    """One line for the status block and the health endpoint, e.g. ``SCHED_FIFO 50, CPU 1, GC frozen``."""
    parts = [str(applied.get("scheduler", "SCHED_OTHER"))]
    if isinstance(applied.get("cpu"), int):
        parts.append(f"CPU {applied['cpu']}")
    if applied.get("gc_frozen_objects"):
        parts.append("GC frozen")
    return ", ".join(parts)


def cpu_steal_ms() -> float:
    """Cumulative CPU steal time of all CPUs [ms] (``nan`` where ``/proc/stat`` has none)."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
    except OSError:
        return float("nan")
    if len(fields) < 9 or fields[0] != "cpu":
        return float("nan")
    return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")


@contextmanager
def realtime_section(*, fifo: bool = True, cpu: int | None = None) -> Iterator[dict[str, Any]]:
    """:func:`prepare_realtime` for a block of a longer-lived process (``r2r bench``): the scheduling
    policy and the CPU affinity are restored on exit."""
    policy = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    affinity = os.sched_getaffinity(0)
    switch = sys.getswitchinterval()
    try:
        yield prepare_realtime(fifo=fifo, cpu=cpu)
    finally:
        with suppress(OSError):
            os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, affinity)
        sys.setswitchinterval(switch)


_CANARY = """
import json, os, sys, time
from control_core.runtime.pacing import RateKeeper
seconds, cpu = float(sys.argv[1]), int(sys.argv[2])
for set_up in (lambda: os.sched_setaffinity(0, {cpu}),
               lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))):
    try:
        set_up()
    except OSError:
        pass  # as the loop it watches: pinned and FIFO where permitted
keeper = RateKeeper(1e-3)
stalls = []
for _ in range(int(seconds * 1000)):
    before, misses = keeper.wake_ns, keeper.deadline_misses
    keeper.wait()
    if keeper.deadline_misses != misses:
        stalls.append((before, keeper.wake_ns))
print(json.dumps(stalls))
"""


class Canary:
    """A bare pacing loop (no tick) in its own process on another CPU, at the same priority, whose
    deadline misses mark stalls of the machine rather than of the tick (see ``coincident``)."""

    def __init__(self, seconds: float, cpu: int) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _CANARY, str(seconds), str(cpu)],
                                     stdout=subprocess.PIPE, text=True)

    def stalls(self, timeout_s: float) -> list[tuple[int, int]]:
        """The canary's missed intervals ``(wake before, wake after)`` [ns, ``perf_counter_ns``]."""
        out, _ = self.proc.communicate(timeout=timeout_s)
        return [(int(a), int(b)) for a, b in json.loads(out or "[]")]


def coincident(ours: list[tuple[int, int]], theirs: list[tuple[int, int]]) -> int:
    """How many of ``ours`` intervals overlap one of ``theirs`` (both sorted by start)."""
    n, j = 0, 0
    for a, b in ours:
        while j < len(theirs) and theirs[j][1] < a:
            j += 1
        if j < len(theirs) and theirs[j][0] <= b:
            n += 1
    return n
