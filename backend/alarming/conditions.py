"""Condition alarms evaluated on the telemetry the worker publishes (pure: no I/O, no clock).

Every record the stream hub's reader drains (all 1000 a second) is handed here in batches, so the
alarms see every tick without adding work to the 1 kHz worker. Time is counted in **ticks** of the
records (1 ms), not wall clock, so delays are exact however late the backend runs.

Each source turns a batch into two boolean arrays per tick — *raise* (the condition is past its
limit) and *clear* (it is back inside the limit by the deadband) — and :class:`Debounce` applies the
on/off delays::

    inactive ──(raise true for on_ticks consecutive ticks)──▶ active
    active   ──(clear true for off_ticks consecutive ticks)──▶ inactive

A signal chattering around its limit is held to one alarm: it must stay past the limit for the on
delay to raise, and inside ``limit ∓ deadband`` for the off delay to clear. Sources (docs/ALARMS.md):

* ``tension_high``: ``tension_est_n > limits.tension_high_n`` while starting, running or stopping;
  clear below ``tension_high_n − d``; ``d = deadband_pct/100 · limit``.
* ``tension_low``: ``tension_est_n < limits.tension_low_n`` while driven; clear above ``low + d``.
* ``speed_deviation_{unwinder,rewinder}``: ``|ω − ω_ref| > limits.speed_error_max_rad_s`` while driven.
  (The first edition of the database suppresses both while starting, stopping, jogging and threading: so they
  alarm while running, as before the database.)
* ``prewarning_{tension,omega_u,omega_r}``: the mean of ``|e|/Th`` (residual over its band, the
  monitor's own test is ``|e| > Th``) over the last ``prewarning_ticks`` ticks exceeds
  ``prewarning_fraction`` while running; clear below ``fraction · (1 − deadband_pct/100)``.
* ``{unwinder,rewinder}_near_core`` / ``_near_full``: the time until the shrinking roll reaches its
  core, or the growing roll the maximum radius, at the current line speed,
  ``t = (R² − R_core²)/(c·|v|)`` resp. ``(R_max² − R²)/(c·|v|)`` with ``c = t_yarn²/(π·W)``
  (the recipe's yarn; the wound-length integral of docs/PAPER.md §4.2), below ``roll_warning_s``; held
  while the line is not running or ``|v| < 1 cm/s``; clear above ``roll_warning_s · (1 + pct/100)``.

Outside the states a source watches, its condition counts as normal (clear true), so an alarm does
not outlive the state it belongs to — except the roll sources, which hold (the roll is still there).

Each kind's delays, deadband and service-owned limit (the pre-warning fraction, the roll warning time) come from
the master alarm database (``tuning(kind)``, a :class:`~backend.alarming.tuning.Tuning`), read at every batch:
a change applies from the next occurrence. **State-based suppression**: ticks whose machine state the kind is
suppressed in do not count towards raising the alarm (and count as normal for clearing it); a second debounce
on the unmasked condition sees the excursions those ticks hid, each reported as a :class:`Transition` with
``suppressed_state`` (journalled, not raised). An excursion that goes on after the state ends raises the alarm
after the on-delay counted from the end of the state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from backend.alarming.guidance import SUPPRESS_STATES
from backend.alarming.tuning import MACHINE_STATES, Tuning, machine_states
from control_core import params as P
from control_core.recipe import Recipe
from control_core.runtime.telemetry import LineState

TICK_S: Final = P.CONTROL_DT_S
RUNNING: Final = int(LineState.RUNNING)
DRIVEN: Final = (int(LineState.STARTING), int(LineState.RUNNING), int(LineState.STOPPING))
"""Consecutive codes (checked by a test)."""
MIN_SPEED_M_S: Final = 0.01
ROLLS: Final = ("unwinder", "rewinder")


@dataclass(frozen=True)
class ConditionSettings:
    """Delays, deadband and warning levels (``R2R_ALARM_*`` settings; docs/ALARMS.md)."""

    on_delay_s: float = 0.5
    off_delay_s: float = 1.0
    deadband_pct: float = 5.0
    prewarning_fraction: float = 0.5
    prewarning_window_s: float = 0.2
    roll_warning_s: float = 60.0

    def ticks(self, seconds: float) -> int:
        return max(1, round(seconds / TICK_S))


@dataclass(frozen=True)
class RunLimits:
    """What the sources need of a run's recipe snapshot."""

    tension_high_n: float
    tension_low_n: float
    speed_error_max_rad_s: float
    core_radius_m: float
    wound_area_rate_m: float
    max_radius_m: float = P.MAX_ROLL_RADIUS_M

    @classmethod
    def of(cls, recipe: Recipe) -> RunLimits:
        lim = recipe.limits
        return cls(lim.tension_high_n, lim.tension_low_n, lim.speed_error_max_rad_s, recipe.rolls.core_radius_m,
                   recipe.plant_params().wound_area_rate_m)


@dataclass(frozen=True)
class Transition:
    """A source changed state at record ``tick``: ``raised`` (with its operator sentence) or cleared."""

    kind: str
    raised: bool
    tick: int
    run_id: int | None
    message: str = ""
    values: dict[str, Any] = field(default_factory=dict)
    suppressed_state: str | None = None
    """Set on an excursion the machine state suppressed: it is journalled, not raised."""


def first_run_end(cond: np.ndarray, carry: int, need: int) -> tuple[int | None, int]:
    """The first index where ``cond`` has been true for ``need`` consecutive entries (counting the
    ``carry`` trues that ended the previous batch), and the run of trues at the end of ``cond``.

    ``r_i = i − f_i (+ carry while no false yet)``, ``f_i`` the last false index ≤ i (−1 if none).
    """
    n = len(cond)
    if n == 0:
        return None, carry
    if not cond.any():  # the usual case: nothing past its limit
        return None, 0
    if cond.all():
        return (max(need - carry, 1) - 1, 0) if carry + n >= need else (None, carry + n)
    idx = np.arange(n)
    last_false = np.maximum.accumulate(np.where(cond, -1, idx))
    runs = idx - last_false + np.where(last_false < 0, carry, 0)
    hits = np.flatnonzero(runs >= need)
    if len(hits):
        return int(hits[0]), 0
    return None, int(runs[-1])


@dataclass
class Debounce:
    """On/off-delay state of one condition (module docstring); ``run`` carries across batches."""

    on_ticks: int
    off_ticks: int
    active: bool = False
    run: int = 0

    def step(self, raise_cond: np.ndarray, clear_cond: np.ndarray) -> Iterator[tuple[int, bool]]:
        """Yield ``(index, now_active)`` for every transition within this batch, in order."""
        pos, n = 0, len(raise_cond)
        while pos < n:
            cond, need = (clear_cond, self.off_ticks) if self.active else (raise_cond, self.on_ticks)
            hit, self.run = first_run_end(cond[pos:], self.run, need)
            if hit is None:
                return
            pos += hit
            self.active = not self.active
            yield pos, self.active
            pos += 1

    def reset(self) -> None:
        self.run = 0


Describe = Callable[[np.ndarray, int, RunLimits, Tuning], tuple[str, dict[str, Any]]]
Evaluate = Callable[[np.ndarray, RunLimits, Tuning], tuple[np.ndarray, np.ndarray]]


@dataclass
class Source:
    """One condition alarm: ``evaluate(records, limits, tuning) -> (raise, clear)`` plus its sentence.
    ``debounce`` decides the alarm (suppressed ticks masked); ``raw`` sees every excursion (module docstring)."""

    kind: str
    debounce: Debounce
    evaluate: Evaluate
    describe: Describe
    tuning: Tuning
    raw: Debounce = field(default_factory=lambda: Debounce(1, 1))

    def retune(self, tuning: Tuning, ticks: Callable[[float], int]) -> None:
        """Take a new tuning (a changed configuration version); the counts carry on."""
        if tuning != self.tuning:
            self.tuning = tuning
            for d in (self.debounce, self.raw):
                d.on_ticks, d.off_ticks = ticks(tuning.on_delay_s), ticks(tuning.off_delay_s)


def _driven(states: np.ndarray) -> np.ndarray:
    """Starting, running or stopping (the codes 1–3)."""
    return (states >= DRIVEN[0]) & (states <= DRIVEN[-1])


class ConditionMonitor:
    """Every condition source over record batches; :meth:`feed` returns the transitions. ``tuning(kind)`` gives
    each kind's tuning from the master alarm database (default: the settings' delays and deadband, and the first
    edition's state suppression, ``backend.alarming.guidance.SUPPRESS_STATES``)."""

    def __init__(self, settings: ConditionSettings | None = None,
                 tuning: Callable[[str], Tuning] | None = None) -> None:
        self.settings = s = settings or ConditionSettings()
        self.tuning_of = tuning or self._default_tuning
        self.window = s.ticks(s.prewarning_window_s)
        self._ratios: dict[str, np.ndarray] = {}
        made: list[tuple[str, Evaluate, Describe]] = [
            ("tension_high", self._tension_high, self._say_tension_high),
            ("tension_low", self._tension_low, self._say_tension_low),
            *((f"speed_deviation_{roll}", self._speed(roll), self._say_speed(roll)) for roll in ROLLS),
            *((f"prewarning_{ch}", self._prewarning(ch), self._say_prewarning(ch))
              for ch in ("tension", "omega_u", "omega_r")),
            *((f"{roll}_near_{end}", self._roll(roll, end), self._say_roll(roll, end))
              for roll in ROLLS for end in ("core", "full")),
        ]
        self.sources: list[Source] = []
        for kind, evaluate, describe in made:  # the database's tuning is read from the first batch on
            t = self._default_tuning(kind)
            on, off = s.ticks(t.on_delay_s), s.ticks(t.off_delay_s)
            self.sources.append(Source(kind, Debounce(on, off), evaluate, describe, t, Debounce(on, off)))
        self._last_tick: int | None = None

    def _default_tuning(self, kind: str) -> Tuning:
        s = self.settings
        limit = s.prewarning_fraction if kind.startswith("prewarning_") else \
            s.roll_warning_s if kind.endswith(("_core", "_full")) else None
        on = 0.0 if kind.startswith("prewarning_") else s.on_delay_s
        return Tuning(on, s.off_delay_s, s.deadband_pct, limit, SUPPRESS_STATES.get(kind, ()))

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(src.kind for src in self.sources)

    def feed(self, records: np.ndarray, limits_of: Callable[[int], RunLimits | None]) -> list[Transition]:
        """Evaluate a batch of telemetry records (tick order); ``limits_of(run_id)`` gives a run's limits.
        The transitions come in tick order.

        A gap in the ticks (records the reader lost, or a new worker) restarts every delay count.
        Records of no run, or of a run whose limits are unknown, count as normal for every source
        except the roll sources, which hold.
        """
        out: list[Transition] = []
        if len(records) == 0:
            return out
        ticks = records["tick"]
        if self._last_tick is None or int(ticks[0]) != self._last_tick + 1:
            self._restart()
        self._last_tick = int(ticks[-1])
        for src in self.sources:
            src.retune(self.tuning_of(src.kind), self.settings.ticks)
        run_ids = records["run_id"]
        cuts = np.flatnonzero(np.diff(run_ids) != 0) + 1
        for seg in np.split(records, cuts):
            run_id = int(seg["run_id"][0])
            limits = limits_of(run_id) if run_id else None
            codes = machine_states(seg)
            for src in self.sources:
                if limits is None:
                    normal = not src.kind.endswith(("_core", "_full"))
                    raise_c, clear_c = np.zeros(len(seg), bool), np.full(len(seg), normal)
                    self._keep_ratios(src.kind, seg)
                else:
                    raise_c, clear_c = src.evaluate(seg, limits, src.tuning)
                hidden = src.tuning.suppressed_mask(codes)
                for i, active in src.debounce.step(raise_c & ~hidden, clear_c | hidden):
                    tick = int(seg["tick"][i])
                    if active and limits is not None:
                        message, values = src.describe(seg, i, limits, src.tuning)
                        out.append(Transition(src.kind, True, tick, run_id or None, message,
                                              {"tick": tick, **values}))
                    else:
                        out.append(Transition(src.kind, False, tick, run_id or None))
                for i, active in src.raw.step(raise_c, clear_c):
                    if active and hidden[i] and limits is not None:
                        tick = int(seg["tick"][i])
                        message, values = src.describe(seg, i, limits, src.tuning)
                        out.append(Transition(src.kind, True, tick, run_id or None, message, {"tick": tick, **values},
                                              suppressed_state=MACHINE_STATES[int(codes[i])]))
        out.sort(key=lambda t: t.tick)  # in time order (stable: on a tie, in the order of the sources)
        return out

    def _restart(self) -> None:
        for src in self.sources:
            src.debounce.reset()
            src.raw.reset()
        self._ratios.clear()

    # --- the sources ------------------------------------------------------------------------------
    @staticmethod
    def _tension_high(r: np.ndarray, lim: RunLimits, t: Tuning) -> tuple[np.ndarray, np.ndarray]:
        x, watched = r["tension_est_n"], _driven(r["state"])
        return watched & (x > lim.tension_high_n), ~watched | (x < lim.tension_high_n * (1 - t.deadband))

    @staticmethod
    def _tension_low(r: np.ndarray, lim: RunLimits, t: Tuning) -> tuple[np.ndarray, np.ndarray]:
        """Watched while driven; while starting, stopping, jogging and threading suppressed by the database."""
        x, watched = r["tension_est_n"], _driven(r["state"])
        return watched & (x < lim.tension_low_n), ~watched | (x > lim.tension_low_n * (1 + t.deadband))

    @staticmethod
    def _speed(roll: str) -> Evaluate:
        axis = roll[0]

        def evaluate(r: np.ndarray, lim: RunLimits, t: Tuning) -> tuple[np.ndarray, np.ndarray]:
            """Watched while driven (the ramps of starting and stopping suppressed by the database)."""
            err = np.abs(r[f"omega_{axis}_rad_s"] - r[f"omega_{axis}_ref_rad_s"])
            watched, limit = _driven(r["state"]), lim.speed_error_max_rad_s
            return watched & (err > limit), ~watched | (err < limit * (1 - t.deadband))

        return evaluate

    def _ratio_window(self, channel: str, r: np.ndarray) -> np.ndarray:
        """Mean of ``|e|/Th`` over the last ``window`` ticks at every record (0 where not armed or not
        running); NaN until the window has filled."""
        e, th = np.abs(r[f"residual_{channel}"]), r[f"threshold_{channel}"]
        ok = np.isfinite(e) & np.isfinite(th) & (th > 0) & (r["state"] == RUNNING)
        ratio = np.where(ok, e / np.where(ok, th, 1.0), 0.0)
        prev = self._ratios.get(channel, np.zeros(0))
        joined = np.concatenate((prev, ratio))
        csum = np.concatenate(([0.0], np.cumsum(joined)))
        w = self.window
        ends = np.arange(len(prev) + 1, len(joined) + 1)
        mean = np.where(ends >= w, (csum[ends] - csum[np.maximum(ends - w, 0)]) / w, np.nan)
        self._ratios[channel] = joined[-(w - 1):] if w > 1 else np.zeros(0)
        return mean

    def _keep_ratios(self, kind: str, r: np.ndarray) -> None:
        """Carry a prewarning source's window through records it does not evaluate (no run, or its limits
        unknown), so that the window is full when they come."""
        if not kind.startswith("prewarning_"):
            return
        channel = _CHANNEL_COLUMN[kind.removeprefix("prewarning_")]
        if np.any(r["state"] == RUNNING):
            self._ratio_window(channel, r)
            return
        # Nothing running: every ratio is 0 (``_ratio_window``), so the kept last ``window − 1`` ratios only
        # shift zeros in — the same result without the cumulative sums (what an idle line costs at 50 Hz).
        keep, n = self.window - 1, len(r)
        if keep <= 0 or n >= keep:
            self._ratios[channel] = np.zeros(max(keep, 0))
        else:
            prev = self._ratios.get(channel, np.zeros(0))
            self._ratios[channel] = np.concatenate((prev[-(keep - n):], np.zeros(n)))

    def _fraction(self, t: Tuning) -> float:
        return t.limit if t.limit is not None else self.settings.prewarning_fraction

    def _warning_s(self, t: Tuning) -> float:
        return t.limit if t.limit is not None else self.settings.roll_warning_s

    def _prewarning(self, channel: str) -> Evaluate:
        column = _CHANNEL_COLUMN[channel]

        def evaluate(r: np.ndarray, lim: RunLimits, t: Tuning) -> tuple[np.ndarray, np.ndarray]:
            mean = self._ratio_window(column, r)
            f = self._fraction(t)
            running = r["state"] == RUNNING
            return running & (mean > f), ~running | (mean < f * (1 - t.deadband))

        return evaluate

    def _roll(self, roll: str, end: str) -> Evaluate:
        def evaluate(r: np.ndarray, lim: RunLimits, t: Tuning) -> tuple[np.ndarray, np.ndarray]:
            t_left = _time_left_s(r, lim, roll, end)
            known = np.isfinite(t_left)
            warn = self._warning_s(t)
            return known & (t_left < warn), known & (t_left > warn * (1 + t.deadband))

        return evaluate

    # --- the operator's sentences -----------------------------------------------------------------
    @staticmethod
    def _say_tension_high(r: np.ndarray, i: int, lim: RunLimits, t: Tuning) -> tuple[str, dict[str, Any]]:
        x = float(r["tension_est_n"][i])
        return (f"Tension high: {x:.2f} N, limit {lim.tension_high_n:.2f} N",
                {"tension_n": round(x, 4), "limit_n": lim.tension_high_n})

    @staticmethod
    def _say_tension_low(r: np.ndarray, i: int, lim: RunLimits, t: Tuning) -> tuple[str, dict[str, Any]]:
        x = float(r["tension_est_n"][i])
        return (f"Tension low: {x:.2f} N, limit {lim.tension_low_n:.2f} N",
                {"tension_n": round(x, 4), "limit_n": lim.tension_low_n})

    @staticmethod
    def _say_speed(roll: str) -> Describe:
        axis = roll[0]

        def say(r: np.ndarray, i: int, lim: RunLimits, t: Tuning) -> tuple[str, dict[str, Any]]:
            w, ref = float(r[f"omega_{axis}_rad_s"][i]), float(r[f"omega_{axis}_ref_rad_s"][i])
            return (f"{roll.capitalize()} speed deviation: {w - ref:+.1f} rad/s from its reference "
                    f"{ref:.1f} rad/s, limit {lim.speed_error_max_rad_s:.1f} rad/s",
                    {"omega_rad_s": round(w, 3), "omega_ref_rad_s": round(ref, 3),
                     "limit_rad_s": lim.speed_error_max_rad_s})

        return say

    def _say_prewarning(self, channel: str) -> Describe:
        column, unit = _CHANNEL_COLUMN[channel], _CHANNEL_UNIT[channel]

        def say(r: np.ndarray, i: int, lim: RunLimits, t: Tuning) -> tuple[str, dict[str, Any]]:
            e, th = float(r[f"residual_{column}"][i]), float(r[f"threshold_{column}"][i])
            f = self._fraction(t)
            return (f"Monitor pre-warning on {channel}: residual {e:+.3f} {unit}, band ±{th:.3f} {unit} "
                    f"(averaging over {f:.0%} of the band for {self.settings.prewarning_window_s:g} s)",
                    {f"residual_{column}": round(e, 6), f"threshold_{column}": round(th, 6), "fraction": f})

        return say

    def _say_roll(self, roll: str, end: str) -> Describe:
        def say(r: np.ndarray, i: int, lim: RunLimits, t: Tuning) -> tuple[str, dict[str, Any]]:
            t_left = float(_time_left_s(r[i:i + 1], lim, roll, end)[0])
            radius = float(r[f"radius_{roll[0]}_m"][i])
            target = lim.core_radius_m if end == "core" else lim.max_radius_m
            what = "reaches its core" if end == "core" else "is full"
            return (f"{roll.capitalize()} {what} in {t_left:.0f} s at the current speed: radius "
                    f"{radius * 1e3:.1f} mm, {'core' if end == 'core' else 'maximum'} {target * 1e3:.1f} mm",
                    {"radius_m": round(radius, 6), "limit_radius_m": target, "time_left_s": round(t_left, 1)})

        return say


_CHANNEL_COLUMN: Final = {"tension": "tension_n", "omega_u": "omega_u_rad_s", "omega_r": "omega_r_rad_s"}
_CHANNEL_UNIT: Final = {"tension": "N", "omega_u": "rad/s", "omega_r": "rad/s"}


def _time_left_s(r: np.ndarray, lim: RunLimits, roll: str, end: str) -> np.ndarray:
    """Seconds until ``roll`` reaches its core (``end="core"``, while it shrinks) or the maximum radius
    (``"full"``, while it grows) at the reference line speed; NaN where that does not apply (not
    running, speed below 1 cm/s, or the roll moving the other way). Module docstring for the maths."""
    v = r["line_speed_ref_m_s"]
    radius = r[f"radius_{roll[0]}_m"]
    shrinking = (v > 0) if roll == "unwinder" else (v < 0)
    moving = (r["state"] == RUNNING) & (np.abs(v) >= MIN_SPEED_M_S)
    applies = moving & (shrinking if end == "core" else ~shrinking)
    c = lim.wound_area_rate_m
    room = radius**2 - lim.core_radius_m**2 if end == "core" else lim.max_radius_m**2 - radius**2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_left = np.maximum(room, 0.0) / (c * np.abs(v))
    return np.where(applies, t_left, math.nan)
