"""Fault detector: GPR residual tests, the rule-based checks winders carry, isolation, latched trip.

Per tick ``k`` (floats for one session, arrays for a batch; PAPER-NOTES "GPR fault monitor")::

    e_i  = y_i − μ_i(x)                                    residual on the raw measurement
    Th_i = max(z·σ_i(x), floor_i),  z = z_{1−α/2}          σ-based band with a floor
    GPR fault on channel i  ⇔  |e_i| > Th_i for N consecutive samples

Rules beside the model, each with its own persistence (ticks):

* **web break** — load cell below ``limits.web_break_tension_n`` for ``web_break_delay_s`` while the
  set point is at least ``WEB_BREAK_MARGIN_N`` above that level (so noise cannot reach it);
* **encoder stopped** — the counts of a roll do not change for ``ENCODER_STOP_TICKS`` ticks while that
  roll was turning faster than ``ENCODER_MIN_SPEED_RAD_S`` (3+ counts a tick: a zero increment is
  impossible from a healthy encoder);
* **frozen load cell** — ``FROZEN_TICKS`` bit-identical readings in a row (with σ ≈ 0.05 N and a
  1.5 mN LSB a repeat has probability ≈ 0.9 %, ten in a row ≈ 1e-20);
* **load-cell drift** — the tension filter's model-error state ``d̂`` (see estimation.kalman) is the
  disagreement between the load cell and the encoders' kinematics; a bias ramp ``b(t)`` shows as
  ``d̂ = ḃ + a·b``. Healthy ``d̂`` is the stiffness mismatch, ``≈ (1 − k_n/k)·a·T``; the rule fires when
  ``|d̂| > DRIFT_BASE_N_S + DRIFT_STIFFNESS_FRACTION·a·T_ref`` for ``DRIFT_TICKS`` while the set points
  have been steady for ``DRIFT_STEADY_S``;
* **wrong direction** — a roll turning against its reference for ``WRONG_WAY_TICKS``.

The first detector to fire latches the trip (first-out); on a tie the order of ``Cause`` decides.
Isolation maps the cause — for a GPR channel, the signs of the three residuals — to a fault kind of
DESIGN.md §3.1. The speed models of the ``paper`` preset take the measured tension as input, so a
yarn break corrupts them too (PAPER-NOTES): a tension residual with the load cell near zero is a
yarn break whatever the speed residuals say.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from control_core.ops import Ops


class Cause(IntEnum):
    """First-out causes, in tie-break priority order (lower value wins on the same tick)."""

    NONE = 0
    ENCODER_STOPPED_U = 1
    ENCODER_STOPPED_R = 2
    LOADCELL_FROZEN = 3
    WEB_BREAK = 4
    GPR_TENSION = 5
    GPR_OMEGA_U = 6
    GPR_OMEGA_R = 7
    WRONG_WAY_U = 8
    WRONG_WAY_R = 9
    LOADCELL_DRIFT = 10


CHANNEL = {
    Cause.ENCODER_STOPPED_U: "encoder_u", Cause.ENCODER_STOPPED_R: "encoder_r", Cause.LOADCELL_FROZEN: "loadcell",
    Cause.WEB_BREAK: "tension", Cause.GPR_TENSION: "tension", Cause.GPR_OMEGA_U: "omega_u",
    Cause.GPR_OMEGA_R: "omega_r", Cause.WRONG_WAY_U: "omega_u", Cause.WRONG_WAY_R: "omega_r",
    Cause.LOADCELL_DRIFT: "loadcell",
}

WEB_BREAK_MARGIN_N = 0.3
ENCODER_STOP_TICKS = 2
ENCODER_MIN_SPEED_RAD_S = 2.0
FROZEN_TICKS = 10
DRIFT_BASE_N_S = 0.05
DRIFT_STIFFNESS_FRACTION = 0.25
DRIFT_TICKS = 50
DRIFT_STEADY_S = 1.0
WRONG_WAY_TICKS = 20
WRONG_WAY_MIN_RAD_S = 1.0
ARM_AFTER_S = 0.3


@dataclass(frozen=True)
class DetectorSettings:
    """From the recipe (``monitor``, ``limits``) and the model's floors."""

    z: float
    consecutive: int
    floors: tuple[float, float, float] = (0.05, 0.3, 0.3)
    web_break_tension_n: float = 0.05
    web_break_ticks: int = 2
    gpr_enabled: bool = True


def isolate(cause: int, e_t: float, e_u: float, e_r: float, y_n: float, web_break_n: float) -> str:
    """Fault kind from the first-out cause and the residual signature at detection."""
    c = Cause(cause)
    if c is Cause.ENCODER_STOPPED_U:
        return "encoder_loss_unwinder"
    if c is Cause.ENCODER_STOPPED_R:
        return "encoder_loss_rewinder"
    if c is Cause.LOADCELL_FROZEN:
        return "loadcell_stuck"
    if c is Cause.LOADCELL_DRIFT:
        return "loadcell_drift"
    if c is Cause.WEB_BREAK or (c is Cause.GPR_TENSION and y_n < 2.0 * web_break_n + 0.1 and e_t < 0):
        return "yarn_break"
    if c in (Cause.GPR_OMEGA_U, Cause.WRONG_WAY_U):
        return "unwinder_power_loss"
    if c in (Cause.GPR_OMEGA_R, Cause.WRONG_WAY_R):
        return "rewinder_power_loss"
    if c is Cause.GPR_TENSION:
        # the unwinder dragged (tension up) or the rewinder falling behind (tension down)
        return "unwinder_power_loss" if e_t > 0 else "rewinder_power_loss"
    return "none"


class Detector:
    """Residual tests + rules + first-out latch for one session (floats) or a batch (arrays)."""

    def __init__(self, settings: DetectorSettings, ops: Ops, zero: Any = 0.0, dt_s: float = 1e-3) -> None:
        self.s = settings
        self.ops = ops
        self.batched = not isinstance(zero, float)
        self.dt_s = dt_s
        self._flags: list[Any] = [False] * len(Cause)
        z = zero + 0.0
        self.n_gpr = [z + 0.0, z + 0.0, z + 0.0]
        self.n_web = z + 0.0
        self.n_enc_u = z + 0.0
        self.n_enc_r = z + 0.0
        self.n_frozen = z + 0.0
        self.n_drift = z + 0.0
        self.n_wrong_u = z + 0.0
        self.n_wrong_r = z + 0.0
        self.steady_s = z + 0.0
        self.prev_counts_u = z + 0.0
        self.prev_counts_r = z + 0.0
        self.prev_y = z + np.nan
        self.prev_ref_t = z + np.nan
        self.prev_ref_v = z + np.nan
        self.tripped = z + 0.0
        self.cause = z + 0.0
        self.trip_tick = z - 1.0
        self.residual = [z + 0.0, z + 0.0, z + 0.0]
        self.threshold = [z + np.inf, z + np.inf, z + np.inf]
        self.at_trip_residual = [z + 0.0, z + 0.0, z + 0.0]
        self.at_trip_y = z + 0.0

    def step(self, k: int, *, y_n: Any, counts_u: Any, counts_r: Any, omega_u: Any, omega_r: Any,
             omega_ref_u: Any, omega_ref_r: Any, tension_ref_n: Any, speed_ref_m_s: Any, transport_a: Any,
             rate_est_n_s: Any, mean: Any = None, var: Any = None, meas: Any = None) -> Any:
        """One tick of every test; returns the latched-trip flag (1.0 = tripped, floats or array).

        ``mean``, ``var``, ``meas``: the three GPR predictions, variances and the measured targets
        ``(T, ω_u, ω_r)`` — sequences of three floats/arrays, or ``None`` when no model is loaded.
        ``rate_est_n_s``: the tension filter's model-error state ``d̂`` (or ``None``).
        """
        ops, s = self.ops, self.s
        armed = 1.0 if k * self.dt_s >= ARM_AFTER_S else 0.0
        fire: list[Any] = self._flags
        for i in range(len(fire)):
            fire[i] = False
        # --- GPR residual tests ------------------------------------------------------------------
        if mean is not None and s.gpr_enabled:
            for i in range(3):
                e = meas[i] - mean[i]
                th = ops.maximum(s.z * ops.sqrt(var[i]), s.floors[i])
                self.residual[i], self.threshold[i] = e, th
                self.n_gpr[i] = (self.n_gpr[i] + 1.0) * (ops.fabs(e) > th)
            fire[Cause.GPR_TENSION] = self.n_gpr[0] >= s.consecutive
            fire[Cause.GPR_OMEGA_U] = self.n_gpr[1] >= s.consecutive
            fire[Cause.GPR_OMEGA_R] = self.n_gpr[2] >= s.consecutive
        # --- web break ---------------------------------------------------------------------------
        low = (y_n < s.web_break_tension_n) * (tension_ref_n >= s.web_break_tension_n + WEB_BREAK_MARGIN_N)
        self.n_web = (self.n_web + 1.0) * low
        fire[Cause.WEB_BREAK] = self.n_web >= s.web_break_ticks
        # --- encoders stopped while turning --------------------------------------------------------
        still_u = counts_u == self.prev_counts_u
        still_r = counts_r == self.prev_counts_r
        turning_u = (self.n_enc_u > 0) + (ops.fabs(omega_u) > ENCODER_MIN_SPEED_RAD_S) > 0
        turning_r = (self.n_enc_r > 0) + (ops.fabs(omega_r) > ENCODER_MIN_SPEED_RAD_S) > 0
        self.n_enc_u = (self.n_enc_u + 1.0) * still_u * turning_u
        self.n_enc_r = (self.n_enc_r + 1.0) * still_r * turning_r
        self.prev_counts_u, self.prev_counts_r = counts_u, counts_r
        fire[Cause.ENCODER_STOPPED_U] = self.n_enc_u >= ENCODER_STOP_TICKS
        fire[Cause.ENCODER_STOPPED_R] = self.n_enc_r >= ENCODER_STOP_TICKS
        # --- frozen load cell ----------------------------------------------------------------------
        self.n_frozen = (self.n_frozen + 1.0) * (y_n == self.prev_y)
        self.prev_y = y_n
        fire[Cause.LOADCELL_FROZEN] = self.n_frozen >= FROZEN_TICKS - 1
        # --- drift: load cell against the encoders' kinematics --------------------------------------
        same = (tension_ref_n == self.prev_ref_t) * (speed_ref_m_s == self.prev_ref_v)
        self.steady_s = (self.steady_s + self.dt_s) * same
        self.prev_ref_t, self.prev_ref_v = tension_ref_n, speed_ref_m_s
        if rate_est_n_s is not None:
            limit = DRIFT_BASE_N_S + DRIFT_STIFFNESS_FRACTION * transport_a * tension_ref_n
            over = (ops.fabs(rate_est_n_s) > limit) * (self.steady_s >= DRIFT_STEADY_S)
            self.n_drift = (self.n_drift + 1.0) * over
            fire[Cause.LOADCELL_DRIFT] = self.n_drift >= DRIFT_TICKS
        # --- wrong direction -----------------------------------------------------------------------
        wrong_u = (omega_u * omega_ref_u < 0) * (ops.fabs(omega_u) > WRONG_WAY_MIN_RAD_S) * (
            ops.fabs(omega_ref_u) > WRONG_WAY_MIN_RAD_S)
        wrong_r = (omega_r * omega_ref_r < 0) * (ops.fabs(omega_r) > WRONG_WAY_MIN_RAD_S) * (
            ops.fabs(omega_ref_r) > WRONG_WAY_MIN_RAD_S)
        self.n_wrong_u = (self.n_wrong_u + 1.0) * wrong_u
        self.n_wrong_r = (self.n_wrong_r + 1.0) * wrong_r
        fire[Cause.WRONG_WAY_U] = self.n_wrong_u >= WRONG_WAY_TICKS
        fire[Cause.WRONG_WAY_R] = self.n_wrong_r >= WRONG_WAY_TICKS
        # --- first-out latch (list index = cause = priority) ---------------------------------------
        if not self.batched and not any(fire):
            return self.tripped
        new_cause: Any = 0.0 * self.cause
        for cause in range(len(fire) - 1, 0, -1):  # lowest code written last wins
            new_cause = ops.where(fire[cause], float(cause), new_cause)
        fresh = (self.tripped == 0) * (new_cause > 0) * armed
        self.cause = ops.where(fresh, new_cause, self.cause)
        self.trip_tick = ops.where(fresh, float(k), self.trip_tick)
        for i in range(3):
            self.at_trip_residual[i] = ops.where(fresh, self.residual[i], self.at_trip_residual[i])
        self.at_trip_y = ops.where(fresh, y_n, self.at_trip_y)
        self.tripped = ops.maximum(self.tripped, fresh * 1.0)
        return self.tripped

    def reset(self) -> None:
        """Clear the latch (an explicit operator reset); counters restart."""
        z = 0.0 * self.tripped
        self.tripped, self.cause, self.trip_tick = z, z, z - 1.0
        self.n_gpr = [z, z, z]
        self.n_web = self.n_enc_u = self.n_enc_r = self.n_frozen = self.n_drift = z
        self.n_wrong_u = self.n_wrong_r = z

    def isolation(self, i: int | None = None) -> str:
        """Isolated fault kind of the latched trip (session ``i`` of a batch)."""
        pick = (lambda x: x) if i is None else (lambda x: x[i])
        return isolate(int(pick(self.cause)), float(pick(self.at_trip_residual[0])),
                       float(pick(self.at_trip_residual[1])), float(pick(self.at_trip_residual[2])),
                       float(pick(self.at_trip_y)), self.s.web_break_tension_n)
