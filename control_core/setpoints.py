"""Set-point generation: tension, line speed and its slope at run time ``t``, one kernel over a
``SETPOINTS`` record.

Three programs, the first active one wins:

* **stop** — a controlled stop from ``(t₀, T, v₀)``: tension held, speed ramped to zero at
  ``STOP_DECEL_M_S2``::

      v(t) = v₀ − sgn(v₀)·a_stop·(t − t₀)   until   t − t₀ ≥ |v₀|/a_stop,   then 0

* **override** — an operator's set-point change ``(t₀, ramp, T_a → T_b, v_a → v_b)``, a linear ramp::

      f = clip((t − t₀)/ramp, 0, 1),   T = T_a + f·(T_b − T_a),   v = v_a + f·(v_b − v_a)

* **profile** — piecewise-linear interpolation between the breakpoints of
  ``recipe.profile_table`` (or a random session plan); a forward-only cursor makes each lookup
  O(1) in a run whose time only grows. Past the end the last values hold. Taper (recipe
  ``rewind_taper_pct``)::

      T_sp = T · (1 − taper/100 · (R_r − R_core)/(R_max − R_core))

The slope ``a = dv/dt`` [m/s²] is the feed-forward acceleration of the controller.
"""

from __future__ import annotations

import math

import numpy as np

from control_core import params as P
from control_core.jit import Record, field_names, kernel
from control_core.recipe import ProfileTable

MAX_BREAKPOINTS = 1 + 2 * 500
"""A recipe has at most 500 segments: two breakpoints each, plus the start."""
STOP_DECEL_M_S2 = 0.5
"""Line deceleration of a controlled stop (and of the end of a profile)."""

_f8 = np.float64
SETPOINTS = np.dtype(
    [("n", np.int64), ("cursor", np.int64)]
    + [(n, _f8, (MAX_BREAKPOINTS,)) for n in ("t_s", "tension_n", "speed_m_s", "taper_pct")]
    + [(n, _f8) for n in ("core_m", "span_m", "stop_active", "stop_t0_s", "stop_tension_n", "stop_v0_m_s",
                          "ov_active", "ov_t0_s", "ov_ramp_s", "ov_ta_n", "ov_tb_n", "ov_va_m_s", "ov_vb_m_s")],
    align=True)


def init_setpoints(sp: Record, t_s: np.ndarray, tension_n: np.ndarray, speed_m_s: np.ndarray,
                   taper_pct: np.ndarray | None = None, core_m: float = P.CORE_RADIUS_M) -> None:
    """Fill a ``SETPOINTS`` record with breakpoints (times ascending) and no stop or override."""
    n = len(t_s)
    if not 1 <= n <= MAX_BREAKPOINTS:
        raise ValueError(f"{n} set-point breakpoints: must be within 1–{MAX_BREAKPOINTS}")
    for name in field_names(SETPOINTS):
        sp[name] = 0
    sp["n"] = n
    sp["t_s"][:n], sp["tension_n"][:n], sp["speed_m_s"][:n] = t_s, tension_n, speed_m_s
    sp["taper_pct"][:n] = 0.0 if taper_pct is None else taper_pct
    sp["core_m"], sp["span_m"] = core_m, P.MAX_ROLL_RADIUS_M - core_m


def init_profile(sp: Record, table: ProfileTable, core_m: float) -> None:
    """A recipe's profile (``recipe.profile_table``) into a ``SETPOINTS`` record."""
    init_setpoints(sp, np.array(table.t_s), np.array(table.tension_n), np.array(table.speed_m_s),
                   np.array(table.taper_pct), core_m)


@kernel
def setpoint_at(sp: Record, t_s: float, radius_r_m: float) -> tuple[float, float, float]:
    """``(tension_sp_n, speed_sp_m_s, accel_sp_m_s2)`` at run time ``t_s`` (module docstring)."""
    if sp.stop_active > 0.5:
        dur = abs(sp.stop_v0_m_s) / STOP_DECEL_M_S2
        if t_s - sp.stop_t0_s >= dur:
            return sp.stop_tension_n, 0.0, 0.0
        a = -math.copysign(STOP_DECEL_M_S2, sp.stop_v0_m_s)
        return sp.stop_tension_n, sp.stop_v0_m_s + a * (t_s - sp.stop_t0_s), a
    if sp.ov_active > 0.5:
        ramp = sp.ov_ramp_s
        f = 1.0 if ramp <= 0 else min(max((t_s - sp.ov_t0_s) / ramp, 0.0), 1.0)
        accel = (sp.ov_vb_m_s - sp.ov_va_m_s) / ramp if 0 < f < 1 and ramp > 0 else 0.0
        return sp.ov_ta_n + f * (sp.ov_tb_n - sp.ov_ta_n), sp.ov_va_m_s + f * (sp.ov_vb_m_s - sp.ov_va_m_s), accel
    ts = sp.t_s
    i, n = sp.cursor, sp.n
    while i + 1 < n and ts[i + 1] <= t_s:
        i += 1
    sp.cursor = i
    if i + 1 >= n:
        tension, speed, accel, taper = sp.tension_n[n - 1], sp.speed_m_s[n - 1], 0.0, sp.taper_pct[n - 1]
    else:
        width = ts[i + 1] - ts[i]
        if width <= 0.0:
            frac, slope = 1.0, 0.0
        else:
            frac = (t_s - ts[i]) / width
            slope = 1.0 / width
        tension = sp.tension_n[i] + frac * (sp.tension_n[i + 1] - sp.tension_n[i])
        speed = sp.speed_m_s[i] + frac * (sp.speed_m_s[i + 1] - sp.speed_m_s[i])
        accel = slope * (sp.speed_m_s[i + 1] - sp.speed_m_s[i])
        taper = sp.taper_pct[i + 1]
    if taper != 0.0:
        tension *= 1.0 - 0.01 * taper * (radius_r_m - sp.core_m) / sp.span_m
    return tension, speed, accel


def settling_mask(table: ProfileTable, t_s: np.ndarray) -> np.ndarray:
    """True where ``t_s`` lies in a settling window ``[t_i, t_i + ramp_s + SETTLE_S)`` (excluded from
    steady-state metrics)."""
    mask = np.zeros(t_s.shape, dtype=bool)
    for start, until in zip(table.segment_start_s, table.settle_until_s, strict=True):
        mask |= (t_s >= start) & (t_s < until)
    return mask
