"""Pacing of the tick loop and its timing statistics.

* :class:`RateKeeper` — real-time pacing on a monotonic nanosecond clock, drift-free: the k-th
  deadline is ``t0 + k·period`` (integer nanoseconds, never a sum of measured intervals), reached by
  sleeping most of the remaining time and spinning the last ``spin_s``.
* :class:`Unpaced` — the same interface for headless simulation: never waits, still measures compute.
* :class:`TimingStats` — compute time and lateness of every tick in two fixed-size
  :class:`Histogram` s, giving p50/p99/max with no allocation per tick.
* :class:`FakeClock` — a manual clock and sleeper for tests of anything paced.

The tick loop is ``while running: tick(); lateness_s = pacer.wait()``; ``wait()`` measures the compute
time as the time since the previous ``wait()`` returned.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Protocol

from control_core.errors import ConfigError

Clock = Callable[[], int]
"""A monotonic clock in integer nanoseconds (``time.perf_counter_ns``)."""
Sleeper = Callable[[float], None]
"""Sleeps for a number of seconds (``time.sleep``)."""

_NS_PER_S: Final = 1_000_000_000

DEFAULT_SPIN_S: Final = 1e-4
"""Spin window before each deadline. Under SCHED_FIFO (``runtime.realtime``) a sleeping loop wakes
within ~50 µs nearly always, so 100 µs of spinning keeps the lateness p99 well under 100 µs while the
busy-wait takes ~10 % of a core instead of the ~30 % of a 300 µs window — a core the service on a
two-core machine needs; the deadline misses were no fewer with 300 µs (docs/BENCHMARKS.md)."""


class Histogram:
    """Counts of non-negative values [µs] in bins of at most ``resolution_us`` or ``relative`` width.

    Bins are linear, ``resolution_us`` wide, up to ``resolution_us / relative`` (50 µs by default),
    then log-spaced with edges growing by a factor ``1 + relative`` up to ``max_us``; one overflow bin
    holds larger values (and NaN). 865 bins by default. A percentile is reported as the upper edge of
    the bin holding it, capped at the exact maximum, so it errs high by at most one bin width:
    0.5 µs below 50 µs, 1 % above. :meth:`record` touches one list element and four scalars.
    """

    def __init__(self, resolution_us: float = 0.5, relative: float = 0.01, max_us: float = 100_000.0) -> None:
        if not resolution_us > 0:
            raise ConfigError(f"histogram resolution_us={resolution_us} must be > 0")
        if not 0 < relative < 1:
            raise ConfigError(f"histogram relative={relative} must be in (0, 1)")
        linear_top_us = resolution_us / relative
        if not max_us > linear_top_us:
            raise ConfigError(f"histogram max_us={max_us} must exceed resolution_us/relative={linear_top_us}")
        self._inv_resolution = 1.0 / resolution_us
        self._linear_top_us = linear_top_us
        self._inv_linear_top = 1.0 / linear_top_us
        self._inv_log_step = 1.0 / math.log1p(relative)
        self._max_us = max_us
        self._n_linear = round(linear_top_us / resolution_us)
        n_log = math.ceil(math.log(max_us / linear_top_us) * self._inv_log_step)
        self._overflow = self._n_linear + n_log
        edges = [(i + 1) * resolution_us for i in range(self._n_linear)]
        edges += [linear_top_us * (1.0 + relative) ** (j + 1) for j in range(n_log)]
        edges.append(math.inf)
        self._upper_edges = edges
        self._counts = [0] * len(edges)
        self.count = 0
        self.max_us = 0.0
        self.total_us = 0.0

    def record(self, value_us: float) -> None:
        """Add one value; negative values count as 0, values past ``max_us`` (and NaN) as overflow."""
        if value_us < self._linear_top_us:
            index = int(value_us * self._inv_resolution) if value_us > 0.0 else 0
        elif value_us < self._max_us:
            index = self._n_linear + int(math.log(value_us * self._inv_linear_top) * self._inv_log_step)
        else:
            index = self._overflow
        self._counts[index] += 1
        self.count += 1
        self.total_us += value_us
        if value_us > self.max_us:
            self.max_us = value_us

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0 ≤ q ≤ 100) [µs], NaN when empty; ``q = 100`` is the exact max."""
        if not 0 <= q <= 100:
            raise ConfigError(f"percentile q={q} must be in [0, 100]")
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.count))
        seen = 0
        for count, edge in zip(self._counts, self._upper_edges, strict=True):
            seen += count
            if seen >= rank:
                return min(edge, self.max_us)
        return self.max_us

    @property
    def n_bins(self) -> int:
        """Number of bins including the overflow bin."""
        return len(self._counts)

    def reset(self) -> None:
        """Forget every value (no reallocation)."""
        for i in range(len(self._counts)):
            self._counts[i] = 0
        self.count = 0
        self.max_us = 0.0
        self.total_us = 0.0


@dataclass(frozen=True)
class TimingSummary:
    """Percentiles of tick compute time and lateness [µs] over ``count`` ticks (NaN when empty)."""

    count: int
    compute_p50_us: float
    compute_p99_us: float
    compute_max_us: float
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float


class TimingStats:
    """Compute time and lateness of each tick, in two :class:`Histogram` s."""

    def __init__(self) -> None:
        self.compute = Histogram()
        self.lateness = Histogram()

    def record(self, compute_us: float, lateness_us: float) -> None:
        """Add one tick."""
        self.compute.record(compute_us)
        self.lateness.record(lateness_us)

    def summary(self) -> TimingSummary:
        """p50/p99/max of both channels (about 50 µs; call it at status rate, not every tick)."""
        empty = self.compute.count == 0
        return TimingSummary(
            count=self.compute.count,
            compute_p50_us=self.compute.percentile(50),
            compute_p99_us=self.compute.percentile(99),
            compute_max_us=math.nan if empty else self.compute.max_us,
            lateness_p50_us=self.lateness.percentile(50),
            lateness_p99_us=self.lateness.percentile(99),
            lateness_max_us=math.nan if empty else self.lateness.max_us,
        )

    def reset(self) -> None:
        """Forget every tick."""
        self.compute.reset()
        self.lateness.reset()


class Pacer(Protocol):
    """What the tick loop needs from a pacer (real-time, unpaced, or paced by hardware)."""

    @property
    def period_s(self) -> float: ...

    ticks: int
    deadline_misses: int
    consecutive_misses: int
    last_compute_s: float
    last_lateness_s: float

    def wait(self) -> float: ...

    def reset(self) -> None: ...


def _check_period(period_s: float) -> int:
    if not 1e-5 <= period_s <= 10.0:
        raise ConfigError(f"pacing period_s={period_s} is out of range: need 1e-5 <= period_s <= 10")
    return round(period_s * _NS_PER_S)


class _PacerBase:
    """What both pacers share: the period, the clock, the stats sink and the counters."""

    def __init__(self, period_s: float, clock: Clock, stats: TimingStats | None) -> None:
        self._period_ns = _check_period(period_s)
        self._clock = clock
        self.stats = stats

    @property
    def period_s(self) -> float:
        """The tick period [s] (headless: the simulation's ``dt``)."""
        return self._period_ns / _NS_PER_S

    @property
    def wake_ns(self) -> int:
        """Clock value when the last ``wait()`` returned (the start of the current tick)."""
        return self._wake_ns

    def _zero(self) -> None:
        """Start measuring now, with every counter at zero."""
        self._wake_ns = self._clock()
        self.ticks = 0
        self.deadline_misses = 0
        self.consecutive_misses = 0
        self.max_consecutive_misses = 0
        self.last_compute_s = 0.0
        self.last_lateness_s = 0.0


class RateKeeper(_PacerBase):
    """Drift-free real-time pacing at ``period_s``.

    Deadlines are ``d_k = t0 + k·period`` with ``t0`` the clock at construction or :meth:`reset`.
    ``wait()`` for deadline ``d_k``:

    1. compute time ``c = now − (when the previous wait returned)``;
    2. if ``d_k`` is ahead: sleep ``d_k − now − spin_s`` (if positive), then spin on the clock
       until ``now ≥ d_k``; lateness ``ℓ = now − d_k`` (sleep overshoot, scheduling delay);
    3. if ``ℓ > period`` the loop has missed whole periods: those deadlines are skipped
       (``k += ⌊ℓ / period⌋``, counted in ``skipped_periods``) so the loop stays on the grid instead
       of running a burst of late ticks back to back;
    4. a deadline miss is ``ℓ > period`` or ``c > period``; ``consecutive_misses`` counts misses in a
       row (the worker trips the line past a configured number) and resets on a tick in time.

    ``clock`` and ``sleeper`` are injected; tests pass a :class:`FakeClock`. ``stats``, if given,
    receives every tick's compute time and lateness.
    """

    def __init__(
        self,
        period_s: float,
        clock: Clock = time.perf_counter_ns,
        sleeper: Sleeper = time.sleep,
        *,
        spin_s: float = DEFAULT_SPIN_S,
        stats: TimingStats | None = None,
    ) -> None:
        super().__init__(period_s, clock, stats)
        if not 0 <= spin_s <= period_s:
            raise ConfigError(f"spin_s={spin_s} is out of range: need 0 <= spin_s <= period_s={period_s}")
        self._spin_ns = round(spin_s * _NS_PER_S)
        self._sleeper = sleeper
        self.reset()

    def reset(self) -> None:
        """Restart the grid at the current time and zero the counters."""
        self._zero()
        self._t0_ns = self._wake_ns
        self._k = 0
        self.skipped_periods = 0

    @property
    def next_deadline_ns(self) -> int:
        """Clock value of the deadline the next ``wait()`` waits for."""
        return self._t0_ns + (self._k + 1) * self._period_ns

    def wait(self) -> float:
        """Wait for the next deadline; return this tick's lateness [s] (≥ 0)."""
        clock = self._clock
        period_ns = self._period_ns
        now = clock()
        compute_ns = now - self._wake_ns
        self._k += 1
        deadline = self._t0_ns + self._k * period_ns
        remaining = deadline - now
        if remaining > 0:
            if remaining > self._spin_ns:
                self._sleeper((remaining - self._spin_ns) / _NS_PER_S)
            now = clock()
            while now < deadline:
                now = clock()
        lateness_ns = now - deadline
        if lateness_ns > period_ns:
            skipped = lateness_ns // period_ns
            self._k += skipped
            self.skipped_periods += skipped
        self._wake_ns = now
        self.ticks += 1
        if lateness_ns > period_ns or compute_ns > period_ns:
            self.deadline_misses += 1
            self.consecutive_misses += 1
            if self.consecutive_misses > self.max_consecutive_misses:
                self.max_consecutive_misses = self.consecutive_misses
        else:
            self.consecutive_misses = 0
        self.last_compute_s = compute_ns / _NS_PER_S
        self.last_lateness_s = lateness_ns / _NS_PER_S
        if self.stats is not None:
            self.stats.record(compute_ns / 1000.0, lateness_ns / 1000.0)
        return self.last_lateness_s


class Unpaced(_PacerBase):
    """The :class:`RateKeeper` interface for headless runs: never waits, lateness 0, no misses.

    It still measures each tick's compute time (the time between successive ``wait()`` calls).
    """

    def __init__(
        self, period_s: float, clock: Clock = time.perf_counter_ns, *, stats: TimingStats | None = None
    ) -> None:
        super().__init__(period_s, clock, stats)
        self.reset()

    def reset(self) -> None:
        """Zero the counters."""
        self._zero()

    def wait(self) -> float:
        """Return at once with lateness 0.0, after recording the compute time."""
        now = self._clock()
        compute_ns = now - self._wake_ns
        self._wake_ns = now
        self.ticks += 1
        self.last_compute_s = compute_ns / _NS_PER_S
        if self.stats is not None:
            self.stats.record(compute_ns / 1000.0, 0.0)
        return 0.0


class FakeClock:
    """A manual nanosecond clock with a matching sleeper, for tests.

    ``clock()`` returns the current time and then advances it by ``read_cost_ns`` (so a spin loop
    terminates); ``sleep(s)`` advances by ``s`` plus ``oversleep_ns`` (the OS waking late) and
    records the request; ``advance(ns)`` stands for compute time.
    """

    def __init__(self, start_ns: int = 0, *, read_cost_ns: int = 1_000, oversleep_ns: int = 0) -> None:
        if read_cost_ns < 1:
            raise ConfigError(f"read_cost_ns={read_cost_ns} must be >= 1 or a spin loop never ends")
        self.now_ns = start_ns
        self.read_cost_ns = read_cost_ns
        self.oversleep_ns = oversleep_ns
        self.sleeps_s: list[float] = []

    def clock(self) -> int:
        """Current time [ns]; each read costs ``read_cost_ns``."""
        now = self.now_ns
        self.now_ns += self.read_cost_ns
        return now

    def sleep(self, seconds: float) -> None:
        """Advance by ``seconds`` plus the oversleep."""
        self.sleeps_s.append(seconds)
        self.now_ns += round(seconds * _NS_PER_S) + self.oversleep_ns

    def advance(self, ns: int) -> None:
        """Let ``ns`` nanoseconds pass (compute time of a simulated tick)."""
        self.now_ns += ns
