"""Fault detector: GPR residual tests, the rule-based checks winders carry, isolation, latched trip.

Per tick ``k`` (floats for one session, arrays for a batch; PAPER-NOTES "GPR fault monitor")::

    e_i  = y_i − μ_i(x)                                    residual on the raw measurement
    Th_i = max(z·σ_i(x), floor_i),  z = z_{1−α/2}          σ-based band with a floor
    GPR fault on channel i  ⇔  |e_i| > Th_i for N consecutive samples

Rules beside the model, each with its own persistence (ticks):

* **web break** — load cell below ``max(limits.web_break_tension_n, 0.35·T_ref)`` for
  ``web_break_delay_s`` while the set point is at least ``WEB_BREAK_MIN_REF_N`` = 0.3 N (≈ 5.5σ of
  the load-cell noise: two healthy readings in a row that far down have probability ≈ 5e-8);
* **encoder stopped** — the counts of a roll do not change for ``ENCODER_STOP_TICKS`` ticks while that
  roll was turning faster than ``ENCODER_MIN_SPEED_RAD_S`` (3+ counts a tick: a zero increment is
  impossible from a healthy encoder);
* **frozen load cell** — ``FROZEN_TICKS`` bit-identical readings in a row (with σ ≈ 0.05 N and a
  1.5 mN LSB a repeat has probability ≈ 0.9 %, ten in a row ≈ 1e-20);
* **load-cell drift** — the tension filter's model-error state ``d̂`` (see estimation.kalman) is the
  disagreement between the load cell and the encoders' kinematics; a bias ramp ``b(t)`` shows as
  ``d̂ = ḃ + a·b``. Healthy ``d̂`` is the stiffness mismatch, ``≈ ρ·a·T`` with ``ρ = 1 − k_n/k`` fixed
  for a run; ``ρ̂`` is learned by least squares from steady samples (20 s memory, frozen while the
  rule is counting). The rule fires when ``|d̂ − ρ̂·a·T_ref| > DRIFT_BASE_N_S + f·a·T_ref`` (``f`` =
  0.25 until 1.5 s have been learned, 0.1 after) for ``DRIFT_TICKS`` ticks counted only
  while the set points have been steady for ``DRIFT_STEADY_S`` (the count is frozen, not reset,
  while they move);
* **wrong direction** — a roll turning against its reference for ``WRONG_WAY_TICKS``;
* **torque plausibility** (the analytic drive observer winders carry) — per roll, the measured speed
  change against what the commanded torque should produce on the nominal model, over a leaky window
  ``τ_w = TORQUE_WINDOW_S``::

      a_pred = (τ_cmd[k−1] − B_n·ω − τc·sgn ω ± T̂·R) / J_n(R)
      e[k]   = (ω[k] − ω[k−1]) − T_s·a_pred,   b ← b + (T_s/τ_b)·(e − b)     (τ_b = 0.5 s baseline)
      r[k]   = λ·r[k−1] + e[k] − b,           p[k] = λ·p[k−1] + T_s·|a_pred|

  fault when ``|r| > TORQUE_RESIDUAL_RAD_S + TORQUE_RELATIVE·p`` for ``TORQUE_TICKS`` (the relative
  term covers inertia mismatch and the measured-speed tracker's lag in transients; the baseline ``b``
  removes a constant model error such as a friction mismatch, which at 30 rad/s is worth more torque
  than the yarn). A drive that has lost power leaves the roll deaf to its command, and the command
  grows as soon as the position loop sees the first count of error — which is what bounds how fast
  any detector can see a power loss (the evidence tick).

The first detector to fire latches the trip (first-out); on a tie the order of ``Cause`` decides.
Isolation maps the cause — for a GPR channel, the signs of the three residuals — to a fault kind of
DESIGN.md §3.1. The speed models of the ``paper`` preset take the measured tension as input, so a
yarn break corrupts them too (PAPER-NOTES): a tension residual with the load cell near zero is a
yarn break whatever the speed residuals say.
"""

from __future__ import annotations

import math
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
    TORQUE_U = 11
    TORQUE_R = 12


CHANNEL = {
    Cause.ENCODER_STOPPED_U: "encoder_u", Cause.ENCODER_STOPPED_R: "encoder_r", Cause.LOADCELL_FROZEN: "loadcell",
    Cause.WEB_BREAK: "tension", Cause.GPR_TENSION: "tension", Cause.GPR_OMEGA_U: "omega_u",
    Cause.GPR_OMEGA_R: "omega_r", Cause.WRONG_WAY_U: "omega_u", Cause.WRONG_WAY_R: "omega_r",
    Cause.LOADCELL_DRIFT: "loadcell", Cause.TORQUE_U: "omega_u", Cause.TORQUE_R: "omega_r",
}

WEB_BREAK_FRACTION = 0.35
WEB_BREAK_MIN_REF_N = 0.3
ENCODER_STOP_TICKS = 2
ENCODER_MIN_SPEED_RAD_S = 2.0
FROZEN_TICKS = 10
DRIFT_BASE_N_S = 0.05
DRIFT_STIFFNESS_FRACTION = 0.25
DRIFT_TICKS = 20
DRIFT_STEADY_S = 0.5
DRIFT_LEARN_S = 1.5
DRIFT_LEARN_TAU_S = 20.0
DRIFT_LEARN_MIN_N_S = 0.2
DRIFT_LEARNED_FRACTION = 0.1
WRONG_WAY_TICKS = 20
WRONG_WAY_MIN_RAD_S = 1.0
TORQUE_WINDOW_S = 0.02
TORQUE_RESIDUAL_RAD_S = 0.3
TORQUE_RELATIVE = 0.35
TORQUE_TICKS = 3
TORQUE_BASELINE_S = 0.5
ARM_AFTER_S = 0.3


@dataclass(frozen=True)
class DetectorSettings:
    """From the recipe (``monitor``, ``limits``) and the model's floors."""

    z: float
    consecutive: int
    floors: tuple[float, float, float] = (0.02, 0.05, 0.05)
    web_break_tension_n: float = 0.05
    web_break_ticks: int = 2
    gpr_enabled: bool = True
    nominal: Any = None  # PlantParams of the controller (enables the torque-plausibility rule)
    rules: bool = True  # False: the GPR residual tests alone (for comparing what the models contribute)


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
    if c in (Cause.GPR_OMEGA_U, Cause.WRONG_WAY_U, Cause.TORQUE_U):
        return "unwinder_power_loss"
    if c in (Cause.GPR_OMEGA_R, Cause.WRONG_WAY_R, Cause.TORQUE_R):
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
        self._no_flags = [False] * len(Cause)
        n = settings.nominal
        #: per axis: (J_core, B, τc, sign of the yarn torque, cause) and the material term of J(R)
        self._axes = () if n is None else (
            (n.j_core_u_kg_m2, n.b_u_n_m_s, n.coulomb_u_n_m, 1.0, Cause.TORQUE_U),
            (n.j_core_r_kg_m2, n.b_r_n_m_s, n.coulomb_r_n_m, -1.0, Cause.TORQUE_R))
        self._material = 0.0 if n is None else 0.5 * np.pi * n.package_density_kg_m3 * n.winding_width_m
        self._core4 = 0.0 if n is None else n.core_radius_m**4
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
        self.s_dx = z + 0.0
        self.s_xx = z + 0.0
        self.learn_s = z + 0.0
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
        self.lam = float(np.exp(-dt_s / TORQUE_WINDOW_S))
        self.tq_r = [z + 0.0, z + 0.0]
        self.tq_p = [z + 0.0, z + 0.0]
        self.tq_n = [z + 0.0, z + 0.0]
        self.tq_b = [z + 0.0, z + 0.0]
        self.kb = dt_s / TORQUE_BASELINE_S
        self.prev_w: list[Any] = [None, None]
        self.prev_tau = [z + 0.0, z + 0.0]

    def step(self, k: int, *, y_n: Any, counts_u: Any, counts_r: Any, omega_u: Any, omega_r: Any,
             omega_ref_u: Any, omega_ref_r: Any, tension_ref_n: Any, speed_ref_m_s: Any, transport_a: Any,
             rate_est_n_s: Any, mean: Any = None, var: Any = None, meas: Any = None,
             torque: tuple[Any, Any, Any, Any, Any] | None = None) -> Any:
        """One tick of every test; returns the latched-trip flag (1.0 = tripped, floats or array).

        ``mean``, ``var``, ``meas``: the three GPR predictions, variances and the measured targets
        ``(T, ω_u, ω_r)`` — sequences of three floats/arrays, or ``None`` when no model is loaded.
        ``rate_est_n_s``: the tension filter's model-error state ``d̂`` (or ``None``).
        ``torque``: ``(τ_u, τ_r, R̂_u, R̂_r, T̂)`` of this tick (commands computed now, applied next) for
        the torque-plausibility rule; ``None`` disables it.
        """
        if not self.batched:
            return self._step_scalar(k, y_n, counts_u, counts_r, omega_u, omega_r, omega_ref_u, omega_ref_r,
                                     tension_ref_n, speed_ref_m_s, transport_a, rate_est_n_s, mean, var, meas, torque)
        ops, s = self.ops, self.s
        armed = 1.0 if k * self.dt_s >= ARM_AFTER_S else 0.0
        fire: list[Any] = self._flags
        fire[:] = self._no_flags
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
        if not s.rules:
            return self._latch(k, fire, armed, y_n)
        # --- web break ---------------------------------------------------------------------------
        level = ops.maximum(s.web_break_tension_n, WEB_BREAK_FRACTION * tension_ref_n)
        low = (y_n < level) * (tension_ref_n >= WEB_BREAK_MIN_REF_N)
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
            x = transport_a * tension_ref_n  # the scale of the stiffness-mismatch term a·T [N/s]
            learned = self.learn_s >= DRIFT_LEARN_S
            rho = self.s_dx / ops.maximum(self.s_xx, 1e-9) * learned
            frac = ops.where(learned, DRIFT_LEARNED_FRACTION, DRIFT_STIFFNESS_FRACTION)
            dev = rate_est_n_s - rho * x
            limit = DRIFT_BASE_N_S + frac * x
            steady = self.steady_s >= DRIFT_STEADY_S
            over = ops.fabs(dev) > limit
            # while set points move the count is frozen, not reset: a drift persists across segments
            self.n_drift = ops.where(steady, (self.n_drift + 1.0) * over, self.n_drift)
            # learn this run's mismatch ratio ρ = d̂/(a·T) (least squares through 0, 20 s memory) from
            # steady, in-band samples only, so a drift that has started is not learned away
            learn = steady * (x > DRIFT_LEARN_MIN_N_S) * (self.n_drift == 0)
            k_l = self.dt_s / DRIFT_LEARN_TAU_S * learn
            self.s_dx = self.s_dx + k_l * (rate_est_n_s * x - self.s_dx)
            self.s_xx = self.s_xx + k_l * (x * x - self.s_xx)
            self.learn_s = self.learn_s + self.dt_s * learn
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
        # --- torque plausibility ----------------------------------------------------------------------
        if torque is not None and s.nominal is not None:
            self._torque_rule(fire, omega_u, omega_r, torque)
        return self._latch(k, fire, armed, y_n)

    def _step_scalar(self, k: int, y_n: float, counts_u: float, counts_r: float, omega_u: float, omega_r: float,
                     omega_ref_u: float, omega_ref_r: float, tension_ref_n: float, speed_ref_m_s: float,
                     transport_a: float, rate_est_n_s: float | None, mean: Any, var: Any, meas: Any,
                     torque: tuple[Any, Any, Any, Any, Any] | None) -> float:
        """``step`` for one session written with plain branches (the tick's form, ≈ 3× faster).

        Same tests, thresholds and first-out order as the array path; ``tests/monitor`` runs both on
        the same input streams and requires identical decisions.
        """
        s = self.s
        fire = self._flags
        fire[:] = self._no_flags
        if mean is not None and s.gpr_enabled:
            res, thr, cnt = self.residual, self.threshold, self.n_gpr
            for i in range(3):
                e = meas[i] - mean[i]
                th = s.z * math.sqrt(var[i])
                if th < s.floors[i]:
                    th = s.floors[i]
                res[i], thr[i] = e, th
                cnt[i] = cnt[i] + 1.0 if abs(e) > th else 0.0
                fire[Cause.GPR_TENSION + i] = cnt[i] >= s.consecutive
        if s.rules:
            level = max(s.web_break_tension_n, WEB_BREAK_FRACTION * tension_ref_n)
            low = y_n < level and tension_ref_n >= WEB_BREAK_MIN_REF_N
            self.n_web = self.n_web + 1.0 if low else 0.0
            fire[Cause.WEB_BREAK] = self.n_web >= s.web_break_ticks
            if counts_u == self.prev_counts_u and (self.n_enc_u > 0 or abs(omega_u) > ENCODER_MIN_SPEED_RAD_S):
                self.n_enc_u += 1.0
            else:
                self.n_enc_u = 0.0
            if counts_r == self.prev_counts_r and (self.n_enc_r > 0 or abs(omega_r) > ENCODER_MIN_SPEED_RAD_S):
                self.n_enc_r += 1.0
            else:
                self.n_enc_r = 0.0
            self.prev_counts_u, self.prev_counts_r = counts_u, counts_r
            fire[Cause.ENCODER_STOPPED_U] = self.n_enc_u >= ENCODER_STOP_TICKS
            fire[Cause.ENCODER_STOPPED_R] = self.n_enc_r >= ENCODER_STOP_TICKS
            self.n_frozen = self.n_frozen + 1.0 if y_n == self.prev_y else 0.0
            self.prev_y = y_n
            fire[Cause.LOADCELL_FROZEN] = self.n_frozen >= FROZEN_TICKS - 1
            same = tension_ref_n == self.prev_ref_t and speed_ref_m_s == self.prev_ref_v
            self.steady_s = self.steady_s + self.dt_s if same else 0.0
            self.prev_ref_t, self.prev_ref_v = tension_ref_n, speed_ref_m_s
            if rate_est_n_s is not None:
                self._drift_scalar(fire, rate_est_n_s, transport_a * tension_ref_n)
            wrong_u = omega_u * omega_ref_u < 0 and abs(omega_u) > WRONG_WAY_MIN_RAD_S \
                and abs(omega_ref_u) > WRONG_WAY_MIN_RAD_S
            wrong_r = omega_r * omega_ref_r < 0 and abs(omega_r) > WRONG_WAY_MIN_RAD_S \
                and abs(omega_ref_r) > WRONG_WAY_MIN_RAD_S
            self.n_wrong_u = self.n_wrong_u + 1.0 if wrong_u else 0.0
            self.n_wrong_r = self.n_wrong_r + 1.0 if wrong_r else 0.0
            fire[Cause.WRONG_WAY_U] = self.n_wrong_u >= WRONG_WAY_TICKS
            fire[Cause.WRONG_WAY_R] = self.n_wrong_r >= WRONG_WAY_TICKS
            if torque is not None and s.nominal is not None:
                self._torque_rule(fire, omega_u, omega_r, torque)
        if self.tripped or not any(fire) or k * self.dt_s < ARM_AFTER_S:
            return self.tripped
        cause = fire.index(True)
        self.cause, self.trip_tick, self.tripped = float(cause), float(k), 1.0
        self.at_trip_residual = list(self.residual)
        self.at_trip_y = y_n
        return self.tripped

    def _drift_scalar(self, fire: list[Any], d_hat: float, x: float) -> None:
        learned = self.learn_s >= DRIFT_LEARN_S
        rho = self.s_dx / max(self.s_xx, 1e-9) if learned else 0.0
        limit = DRIFT_BASE_N_S + (DRIFT_LEARNED_FRACTION if learned else DRIFT_STIFFNESS_FRACTION) * x
        steady = self.steady_s >= DRIFT_STEADY_S
        if steady:
            self.n_drift = self.n_drift + 1.0 if abs(d_hat - rho * x) > limit else 0.0
            if x > DRIFT_LEARN_MIN_N_S and self.n_drift == 0:
                k_l = self.dt_s / DRIFT_LEARN_TAU_S
                self.s_dx += k_l * (d_hat * x - self.s_dx)
                self.s_xx += k_l * (x * x - self.s_xx)
                self.learn_s += self.dt_s
        fire[Cause.LOADCELL_DRIFT] = self.n_drift >= DRIFT_TICKS

    def _latch(self, k: int, fire: list[Any], armed: float, y_n: Any) -> Any:
        """First-out latch (list index = cause = priority); returns the latched-trip flag."""
        ops = self.ops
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

    def _torque_rule(self, fire: list[Any], omega_u: Any, omega_r: Any, torque: tuple[Any, Any, Any, Any, Any]) -> None:
        ops, dt, lam, mat, core4 = self.ops, self.dt_s, self.lam, self._material, self._core4
        tau_u, tau_r, r_u, r_r, t_hat = torque
        for i, (j_core, b, coul, sign, cause) in enumerate(self._axes):
            w, tau_now, radius = (omega_u, tau_u, r_u) if i == 0 else (omega_r, tau_r, r_r)
            w_prev = self.prev_w[i]
            if w_prev is not None:
                r2 = radius * radius
                j = j_core + mat * (r2 * r2 - core4)
                a_pred = (self.prev_tau[i] - b * w_prev - coul * ops.clip(w_prev * 2.0, -1.0, 1.0)
                          + sign * t_hat * radius) / j
                e = (w - w_prev) - dt * a_pred  # this tick's speed change the model did not predict
                # slow baseline: a constant model error (friction or inertia mismatch) is not a fault
                self.tq_b[i] = self.tq_b[i] + self.kb * (e - self.tq_b[i])
                self.tq_r[i] = lam * self.tq_r[i] + (e - self.tq_b[i])
                self.tq_p[i] = lam * self.tq_p[i] + dt * ops.fabs(a_pred)
                over = ops.fabs(self.tq_r[i]) > TORQUE_RESIDUAL_RAD_S + TORQUE_RELATIVE * self.tq_p[i]
                self.tq_n[i] = (self.tq_n[i] + 1.0) * over
                fire[cause] = self.tq_n[i] >= TORQUE_TICKS
            self.prev_w[i] = w
            self.prev_tau[i] = tau_now

    def reset(self) -> None:
        """Clear the latch (an explicit operator reset); counters restart."""
        z = 0.0 * self.tripped
        self.tripped, self.cause, self.trip_tick = z, z, z - 1.0
        self.n_gpr = [z, z, z]
        self.n_web = self.n_enc_u = self.n_enc_r = self.n_frozen = self.n_drift = z
        self.n_wrong_u = self.n_wrong_r = z
        self.tq_r, self.tq_p, self.tq_n, self.tq_b = [z, z], [z, z], [z, z], [z, z]
        self.prev_w = [None, None]

    def isolation(self, i: int | None = None) -> str:
        """Isolated fault kind of the latched trip (session ``i`` of a batch)."""
        pick = (lambda x: x) if i is None else (lambda x: x[i])
        return isolate(int(pick(self.cause)), float(pick(self.at_trip_residual[0])),
                       float(pick(self.at_trip_residual[1])), float(pick(self.at_trip_residual[2])),
                       float(pick(self.at_trip_y)), self.s.web_break_tension_n)
