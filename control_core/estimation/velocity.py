"""Speed from encoder counts: an α-β (steady-state Kalman) tracking filter per axis.

Per tick ``k`` with period ``T_s`` and measured angle ``θ_m = counts·2π/10000``::

    θ⁻ = θ̂ + T_s·ω̂                 predict
    r  = θ_m − θ⁻                   innovation [rad]
    θ̂  = θ⁻ + α·r,   ω̂ = ω̂ + (β/T_s)·r

With ``α = 2ζ·ω_b·T_s − (ω_b·T_s)²/2`` … we use the common critically-damped choice
``α = 1 − e^{−2ω_bT_s}``, ``β = (1 − e^{−ω_bT_s})²``, giving a second-order tracker of bandwidth
≈ ω_b that follows a constant acceleration with bounded lag and attenuates the 2π/10000 rad count
quantisation (σ ≈ 1.8e-4 rad) to a few hundredths of a rad/s at ω_b = 2π·60 rad/s.
Works on floats and arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

RAD_PER_COUNT = 2.0 * math.pi / 10_000


@dataclass(frozen=True)
class AlphaBeta:
    alpha: float
    beta_over_dt: float
    dt_s: float

    @classmethod
    def design(cls, bandwidth_hz: float, dt_s: float) -> AlphaBeta:
        wb_t = 2.0 * math.pi * bandwidth_hz * dt_s
        alpha = 1.0 - math.exp(-2.0 * wb_t)
        beta = (1.0 - math.exp(-wb_t)) ** 2
        return cls(alpha, beta / dt_s, dt_s)

    def step(self, theta: Any, omega: Any, theta_meas: Any, accel: Any = 0.0) -> tuple[Any, Any]:
        """One tracker update; returns ``(θ̂, ω̂)``.

        ``accel`` [rad/s²] is the model's acceleration over the last tick (``(τ − B·ω̂ ± T̂·R)/J``):
        with it the prediction follows the commanded motion and the correction only has to remove
        the model error, so a low bandwidth rejects count quantisation without lagging the motion.
        """
        dt = self.dt_s
        pred = theta + dt * omega + (0.5 * dt * dt) * accel
        w_pred = omega + dt * accel
        r = theta_meas - pred
        return pred + self.alpha * r, w_pred + self.beta_over_dt * r
