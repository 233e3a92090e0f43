"""Condition alarms on telemetry (pure): on/off delays, deadband, every source, batch independence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.alarming.conditions import (
    _CHANNEL_COLUMN,
    ConditionMonitor,
    ConditionSettings,
    Debounce,
    RunLimits,
    Transition,
    first_run_end,
)
from control_core.recipe import builtin_recipe
from control_core.runtime.telemetry import LineState, empty_records

LIMITS = RunLimits.of(builtin_recipe("paper-fig8").model_copy(
    update={"limits": builtin_recipe("paper-fig8").limits.model_copy(
        update={"tension_high_n": 1.5, "tension_low_n": 0.5, "speed_error_max_rad_s": 2.0})}))


def records(n: int, *, start_tick: int = 0, state: LineState = LineState.RUNNING, run_id: int = 7,
            tension_n: float | np.ndarray = 1.0) -> np.ndarray:
    rec = empty_records(n)
    rec["tick"] = np.arange(start_tick, start_tick + n)
    rec["t_s"] = rec["tick"] * 1e-3
    rec["tension_est_n"] = rec["tension_meas_n"] = tension_n
    rec["state"], rec["run_id"] = int(state), run_id
    rec["radius_u_m"], rec["radius_r_m"] = 0.06, 0.04
    rec["line_speed_ref_m_s"] = 0.3
    rec["threshold_tension_n"] = rec["threshold_omega_u_rad_s"] = rec["threshold_omega_r_rad_s"] = 0.2
    return rec


def limits_of(run_id: int) -> RunLimits | None:
    return LIMITS if run_id == 7 else None


def kinds(transitions: list[Transition]) -> list[tuple[str, bool]]:
    return [(t.kind, t.raised) for t in transitions]


def test_first_run_end_counts_consecutive_trues_across_batches() -> None:
    c = np.array([True, True, False, True, True, True])
    assert first_run_end(c, 0, 3) == (5, 0)
    assert first_run_end(c, 0, 4) == (None, 3)
    assert first_run_end(c, 1, 3) == (1, 0)  # one carried true + the first two: 3 at index 1
    assert first_run_end(np.array([False]), 5, 1) == (None, 0)
    assert first_run_end(np.zeros(0, bool), 4, 2) == (None, 4)


def test_debounce_needs_the_on_delay_to_raise_and_the_off_delay_to_clear() -> None:
    d = Debounce(on_ticks=3, off_ticks=2)
    up = np.array([1, 1, 0, 1, 1, 1, 1], bool)
    assert list(d.step(up, ~up)) == [(5, True)]
    down = np.array([0, 1, 0, 1, 1, 0], bool)  # clear condition true at 1, 3, 4
    assert list(d.step(~down, down)) == [(4, False)]
    assert not d.active


def chatter(n: int, seed: int = 3) -> np.ndarray:
    """Tension that wanders across 1.5 N: a 7 Hz swing of ±30 mN plus ±20 mN noise around 1.52 N."""
    t = np.arange(n) * 1e-3
    return 1.52 + 0.03 * np.sin(2 * math.pi * 7 * t) + np.random.default_rng(seed).uniform(-0.02, 0.02, n)


def test_a_chattering_signal_is_held_to_one_alarm_by_the_delays_and_deadband() -> None:
    x = chatter(10_000)
    crossings = int(np.count_nonzero(np.diff(x > 1.5)))
    assert crossings > 100  # it really crosses the limit, many times
    held = ConditionMonitor(ConditionSettings(on_delay_s=0.05, off_delay_s=1.0, deadband_pct=5.0))
    out = [t for t in held.feed(records(10_000, tension_n=x), limits_of) if t.kind == "tension_high"]
    assert kinds(out) == [("tension_high", True)]
    bare = ConditionMonitor(ConditionSettings(on_delay_s=0.001, off_delay_s=0.001, deadband_pct=0.0))
    raw = [t for t in bare.feed(records(10_000, tension_n=x), limits_of) if t.kind == "tension_high" and t.raised]
    assert len(raw) > 50, "without delays and deadband the same signal would chatter"


def test_tension_high_raises_after_the_on_delay_and_clears_below_the_deadband() -> None:
    mon = ConditionMonitor(ConditionSettings(on_delay_s=0.1, off_delay_s=0.2, deadband_pct=5.0))
    x = np.concatenate((np.full(500, 1.0), np.full(1000, 1.6), np.full(300, 1.45), np.full(1000, 1.0)))
    out = mon.feed(records(len(x), tension_n=x), limits_of)
    assert [(t.kind, t.raised, t.tick) for t in out] == [
        ("tension_high", True, 500 + 99),  # 100 ticks above the limit
        ("tension_high", False, 1800 + 199)]  # 1.45 N is inside the deadband (1.425 N): no clear there
    assert out[0].message == "Tension high: 1.60 N, limit 1.50 N"
    assert out[0].values == {"tick": 599, "tension_n": 1.6, "limit_n": 1.5} and out[0].run_id == 7


def test_batches_of_any_size_give_the_same_transitions() -> None:
    x = np.concatenate((chatter(3000), np.full(2000, 0.3), np.full(2000, 1.0)))
    rec = records(len(x), tension_n=x)
    cfg = ConditionSettings(on_delay_s=0.05, off_delay_s=0.3)
    whole = ConditionMonitor(cfg).feed(rec, limits_of)
    rng = np.random.default_rng(11)
    for _ in range(5):
        cuts = np.sort(rng.choice(np.arange(1, len(x)), size=200, replace=False))
        mon = ConditionMonitor(cfg)
        pieces = [t for part in np.split(rec, cuts) for t in mon.feed(part, limits_of)]
        assert pieces == whole
    assert kinds(whole) == [("tension_high", True), ("tension_low", True), ("tension_high", False),
                            ("tension_low", False)]  # in time order: low raises 50 ticks in, high clears at 300


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(1, 60)), min_size=1, max_size=40),
       st.integers(1, 30), st.integers(1, 30), st.integers(1, 50))
def test_debounce_transitions_alternate_and_respect_the_delays(segments: list[tuple[bool, int]], on: int, off: int,
                                                               chunk: int) -> None:
    cond = np.concatenate([np.full(n, v) for v, n in segments])
    d = Debounce(on, off)
    found = [(i + start, a) for start in range(0, len(cond), chunk)
             for i, a in d.step(cond[start:start + chunk], ~cond[start:start + chunk])]
    states = [a for _, a in found]
    assert states == [i % 2 == 0 for i in range(len(states))]  # raise, clear, raise, ...
    for i, active in found:
        need = on if active else off
        window = cond[i - need + 1:i + 1]
        assert i - need + 1 >= 0 and bool(np.all(window == active))


def test_a_gap_in_the_ticks_restarts_the_delays() -> None:
    mon = ConditionMonitor(ConditionSettings(on_delay_s=0.1))
    assert mon.feed(records(60, tension_n=2.0), limits_of) == []
    assert mon.feed(records(60, start_tick=1000, tension_n=2.0), limits_of) == []  # 60 + 60 ticks, not consecutive
    assert kinds(mon.feed(records(40, start_tick=1060, tension_n=2.0), limits_of)) == [("tension_high", True)]


def test_states_and_runs_that_are_not_watched_count_as_normal() -> None:
    mon = ConditionMonitor(ConditionSettings(on_delay_s=0.01, off_delay_s=0.01))
    low = records(100, tension_n=0.2)
    assert kinds(mon.feed(low, limits_of)) == [("tension_low", True)]
    idle = records(100, start_tick=100, state=LineState.IDLE, run_id=0, tension_n=0.2)
    assert kinds(mon.feed(idle, limits_of)) == [("tension_low", False)]  # no run: back to normal
    stopping = records(100, start_tick=200, state=LineState.STOPPING, tension_n=0.2)
    (hidden,) = mon.feed(stopping, limits_of)  # suppressed while stopping (the first edition): not raised
    assert (hidden.kind, hidden.raised, hidden.suppressed_state) == ("tension_low", True, "stopping")
    assert kinds(mon.feed(records(100, start_tick=300, run_id=99, tension_n=0.2), limits_of)) == []  # unknown run


def test_speed_deviation_per_roll() -> None:
    mon = ConditionMonitor(ConditionSettings(on_delay_s=0.05, off_delay_s=0.05))
    rec = records(300)
    rec["omega_r_ref_rad_s"] = 10.0
    rec["omega_r_rad_s"] = np.where(np.arange(300) < 150, 13.0, 10.0)
    out = mon.feed(rec, limits_of)
    assert kinds(out) == [("speed_deviation_rewinder", True), ("speed_deviation_rewinder", False)]
    assert out[0].message == "Rewinder speed deviation: +3.0 rad/s from its reference 10.0 rad/s, limit 2.0 rad/s"


class _EveryRatioComputed(ConditionMonitor):
    """The reference: the pre-warning windows carried through records of no run by computing every ratio."""

    def _keep_ratios(self, kind: str, r: np.ndarray) -> None:
        if kind.startswith("prewarning_"):
            self._ratio_window(_CHANNEL_COLUMN[kind.removeprefix("prewarning_")], r)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["run", "idle", "unknown"]), st.integers(1, 250)), min_size=1, max_size=12),
       st.integers(1, 400), st.integers(0, 2**31))
def test_the_prewarning_window_carried_through_idle_records_is_the_computed_one(
        segments: list[tuple[str, int]], batch: int, seed: int) -> None:
    """Records of no run (run 0) or of a run with unknown limits (run 9) only carry each pre-warning window on;
    while none of them is running, that is shifting zeros in (the idle fast path). Against computing every ratio:
    the same transitions and the same kept windows, whatever the batch size."""
    rng = np.random.default_rng(seed)
    parts, tick = [], 0
    for what, n in segments:
        state = LineState.IDLE if what == "idle" else LineState(rng.choice([int(LineState.RUNNING),
                                                                             int(LineState.STOPPING)]))
        rec = records(n, start_tick=tick, state=state, run_id={"run": 7, "idle": 0, "unknown": 9}[what])
        rec["residual_tension_n"] = rng.normal(0.0, 0.15, n)
        parts.append(rec)
        tick += n
    rec = np.concatenate(parts)
    cfg = ConditionSettings(prewarning_fraction=0.5, prewarning_window_s=0.1, on_delay_s=0.01, off_delay_s=0.01)
    fast, ref = ConditionMonitor(cfg), _EveryRatioComputed(cfg)
    cuts = np.arange(batch, len(rec), batch)
    out_fast = [t for part in np.split(rec, cuts) for t in fast.feed(part, limits_of)]
    out_ref = [t for part in np.split(rec, cuts) for t in ref.feed(part, limits_of)]
    assert out_fast == out_ref
    assert fast._ratios.keys() == ref._ratios.keys()
    for channel, kept in ref._ratios.items():
        assert np.array_equal(fast._ratios[channel], kept), channel


def test_monitor_prewarning_on_the_mean_residual_over_its_band() -> None:
    mon = ConditionMonitor(ConditionSettings(prewarning_fraction=0.5, prewarning_window_s=0.1, off_delay_s=0.05))
    rec = records(1000)
    rng = np.random.default_rng(5)
    band = 0.2
    e = rng.normal(0.0, band / 3.9, 1000)  # healthy: |e|/Th averages ≈ 0.2
    e[400:700] = 0.7 * band + rng.normal(0.0, 0.02, 300)  # a developing fault at 70 % of the band
    rec["residual_tension_n"] = e
    out = [t for t in mon.feed(rec, limits_of) if t.kind == "prewarning_tension"]
    assert kinds(out) == [("prewarning_tension", True), ("prewarning_tension", False)]
    assert 430 <= out[0].tick <= 480, out[0].tick  # once the 100-tick mean passes 0.5
    assert out[0].message.startswith("Monitor pre-warning on tension: residual +0.1")
    rec["threshold_tension_n"] = math.inf  # not armed: never a warning
    assert [t for t in ConditionMonitor().feed(rec, limits_of) if t.kind.startswith("prewarning")] == []


def test_roll_near_core_by_the_radius_estimate_and_the_line_speed() -> None:
    """Unwinder at 20.5 mm over a 20 mm core: ``t = (R² − Rc²)/(c·v)`` with ``c = t²/(π·W)``."""
    mon = ConditionMonitor(ConditionSettings(roll_warning_s=60.0, on_delay_s=0.01, off_delay_s=0.01))
    rec = records(100)
    rec["radius_u_m"] = 0.0205
    c = LIMITS.wound_area_rate_m
    expected = (0.0205**2 - LIMITS.core_radius_m**2) / (c * 0.3)
    assert expected < 60.0
    out = mon.feed(rec, limits_of)
    assert kinds(out) == [("unwinder_near_core", True)]
    assert out[0].values["time_left_s"] == pytest.approx(expected, abs=0.1)
    stopped = records(100, start_tick=100)
    stopped["line_speed_ref_m_s"], stopped["radius_u_m"] = 0.0, 0.0205
    assert mon.feed(stopped, limits_of) == []  # standing still: held, not cleared
    fresh = records(100, start_tick=200)  # a new roll (60 mm): hours of yarn left
    assert kinds(mon.feed(fresh, limits_of)) == [("unwinder_near_core", False)]
    reverse = records(100, start_tick=300)
    reverse["line_speed_ref_m_s"], reverse["radius_r_m"] = -0.3, 0.0205  # reversing: the rewinder shrinks
    assert kinds(mon.feed(reverse, limits_of)) == [("rewinder_near_core", True)]
    full = records(100, start_tick=400)
    full["radius_r_m"] = 0.0899
    assert ("rewinder_near_full", True) in kinds(mon.feed(full, limits_of))


def test_driven_states_are_consecutive_codes() -> None:
    from backend.alarming.conditions import DRIVEN

    assert tuple(range(DRIVEN[0], DRIVEN[-1] + 1)) == DRIVEN
