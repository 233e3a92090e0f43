"""Set-point generation from a recipe profile: tension, line speed and its slope at time ``t``.

Piecewise-linear interpolation between the breakpoints of ``recipe.profile_table``; a forward-only
cursor makes each lookup O(1) in a run whose time only grows. Past the end the last values hold.
Taper (recipe ``rewind_taper_pct``)::

    T_sp = T · (1 − taper/100 · (R_r − R_core)/(R_max − R_core))
"""

from __future__ import annotations

import numpy as np

from control_core import params as P
from control_core.recipe import ProfileTable, Recipe, profile_table


class SetpointGenerator:
    def __init__(self, recipe: Recipe) -> None:
        self.table: ProfileTable = profile_table(recipe)
        self.core_m = recipe.rolls.core_radius_m
        self.span_m = P.MAX_ROLL_RADIUS_M - self.core_m
        self.i = 0
        self.n = len(self.table.t_s)

    def at(self, t_s: float, radius_r_m: float) -> tuple[float, float, float]:
        """``(tension_sp_n, speed_sp_m_s, accel_sp_m_s2)`` at ``t_s`` with the rewinder at ``radius_r_m``."""
        tb = self.table
        ts = tb.t_s
        i = self.i
        while i + 1 < self.n and ts[i + 1] <= t_s:
            i += 1
        self.i = i
        if i + 1 >= self.n:
            tension, speed, accel, taper = tb.tension_n[-1], tb.speed_m_s[-1], 0.0, tb.taper_pct[-1]
        else:
            width = ts[i + 1] - ts[i]
            if width <= 0.0:
                frac, slope = 1.0, 0.0
            else:
                frac = (t_s - ts[i]) / width
                slope = 1.0 / width
            tension = tb.tension_n[i] + frac * (tb.tension_n[i + 1] - tb.tension_n[i])
            speed = tb.speed_m_s[i] + frac * (tb.speed_m_s[i + 1] - tb.speed_m_s[i])
            accel = slope * (tb.speed_m_s[i + 1] - tb.speed_m_s[i])
            taper = tb.taper_pct[i + 1]
        if taper:
            tension *= 1.0 - 0.01 * taper * (radius_r_m - self.core_m) / self.span_m
        return tension, speed, accel

    def settling_mask(self, t_s: np.ndarray) -> np.ndarray:
        """True where ``t_s`` lies in a settling window ``[t_i, t_i + ramp_s + SETTLE_S)`` (excluded from
        steady-state metrics)."""
        tb = self.table
        mask = np.zeros(t_s.shape, dtype=bool)
        for start, until in zip(tb.segment_start_s, tb.settle_until_s, strict=True):
            mask |= (t_s >= start) & (t_s < until)
        return mask
