"""Speed from encoder counts: an α-β (steady-state Kalman) tracking filter per axis.

Per tick ``k`` with period ``T_s``, measured angle ``θ_m = counts·2π/10000`` and the model's
acceleration ``a`` over the last tick (0 for a plain tracker)::

    θ⁻ = θ̂ + T_s·ω̂ + ½·T_s²·a,   ω⁻ = ω̂ + T_s·a        predict
    r  = θ_m − θ⁻                                      innovation [rad]
    θ̂  = θ⁻ + α·r,   ω̂ = ω⁻ + (β/T_s)·r                 correct

with the critically damped choice ``α = 1 − e^{−2ω_bT_s}``, ``β = (1 − e^{−ω_bT_s})²`` (bandwidth ≈ ω_b):
a second-order tracker that follows a constant acceleration with bounded lag and attenuates the
2π/10000 rad count quantisation (σ ≈ 1.8e-4 rad). With the model acceleration the prediction
follows the commanded motion and the correction only removes the model error, so a low bandwidth
rejects quantisation without lagging the motion.

State: a ``TRACKER`` record (``theta`` [rad], ``omega`` [rad/s]); :func:`track` is the kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.jit import Record, kernel

RAD_PER_COUNT = 2.0 * math.pi / 10_000

TRACKER = np.dtype([("theta", np.float64), ("omega", np.float64)], align=True)


@dataclass(frozen=True)
class AlphaBeta:
    """Gains of a tracker of bandwidth ``bandwidth_hz`` at period ``dt_s``."""

    alpha: float
    beta_over_dt: float
    dt_s: float

    @classmethod
    def design(cls, bandwidth_hz: float, dt_s: float) -> AlphaBeta:
        wb_t = 2.0 * math.pi * bandwidth_hz * dt_s
        alpha = 1.0 - math.exp(-2.0 * wb_t)
        beta = (1.0 - math.exp(-wb_t)) ** 2
        return cls(alpha, beta / dt_s, dt_s)


@kernel
def track(tr: Record, theta_meas: float, accel: float, dt: float, alpha: float, beta_over_dt: float) -> None:
    """One tracker update of ``tr`` (module docstring); ``accel`` [rad/s²] is the model acceleration."""
    pred = tr.theta + dt * tr.omega + (0.5 * dt * dt) * accel
    w_pred = tr.omega + dt * accel
    r = theta_meas - pred
    tr.theta = pred + alpha * r
    tr.omega = w_pred + beta_over_dt * r
