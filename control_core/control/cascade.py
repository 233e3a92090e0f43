"""The cascade controller's tick: estimation → outer tension loop → reference generator → position loops.

Equations and gains: ``control_core.control.design``. Per tick ``k`` (period ``T_s``)::

    θ_m      = counts·2π/10000                       encoder angle
    θ̂, ω̂     ← α-β tracker(θ_m)                      velocity from counts
    R̂_u, R̂_r = R₀ ∓ (c/2)·θ_m                        wound-length integral
    T̂        ← Kalman(y, ω̂_u, ω̂_r; τ[k−1])            (or 1-state, low-pass, raw)
    T_f      ← ω_ff/(s+ω_ff)·T_ref                    reference filter (zoh)
    u        = u_ff + u_fb − d̂,   |u| ≤ u_max          rewinder speed correction [rad/s]
    θ_ref,u  += T_s·v/R̂_u,  θ_ref,r += T_s·(v/R̂_r + u)  (PAPER-NOTES: θ_ref[k] = θ_ref[k−1] + T_s·ω_ref + θ_c)
    τ_i      = J_n(R̂_i)·α_ref + B_n·ω_ref + τc·sgn ω_ref ∓ T_f·R̂_i + PID_i(θ_ref − θ_m)

The same code runs on floats (one session) and arrays (a batch); see ``control_core.ops``.
``enabled = 0`` (a latched trip or an idle line) freezes every integrator and the references, so a
reset restarts from the measured state without a bump; the torque itself is zeroed by the safety gate.
"""

from __future__ import annotations

import math
from typing import Any

from control_core import params as P
from control_core.control.design import CascadeDesign, position_gains
from control_core.estimation.kalman import (
    KalmanState,
    KinematicState,
    LowPass,
    RandomWalk1,
    TensionModel,
    kinematic_step,
    unrolled_step,
)
from control_core.estimation.radius import RadiusModel
from control_core.estimation.velocity import RAD_PER_COUNT, AlphaBeta
from control_core.ops import Ops

MEASURED_SPEED_BANDWIDTH_HZ = 40.0
"""Bandwidth of the torque-independent speed tracker whose output the monitor and telemetry use."""


class CascadeController:
    """Stateful shell around the cascade tick (floats or arrays; see module docstring).

    Args:
        design: gains and bandwidths (``design_cascade``).
        radius_u0_m, radius_r0_m: initial radii the operator entered (recipe ``rolls``).
        tension0_n: the pre-tension at start (first set point).
        ops: ``FloatOps`` or ``ArrayOps``; ``zero`` is ``0.0`` or ``np.zeros(n)``.
    """

    def __init__(self, design: CascadeDesign, *, radius_u0_m: Any, radius_r0_m: Any, tension0_n: Any,
                 ops: Ops, zero: Any = 0.0) -> None:
        n = design.nominal
        self.d = design
        self.ops = ops
        self.radius = RadiusModel(radius_u0_m=radius_u0_m, radius_r0_m=radius_r0_m,
                                  half_c_m=0.5 * n.wound_area_rate_m, core_m=n.core_radius_m)
        self.vel = AlphaBeta.design(design.velocity_bandwidth_hz, design.dt_s)
        # the monitor's speed measurement: a plain tracker that knows nothing of the commanded torque,
        # so a drive that stops delivering torque cannot pull the "measurement" along with the command
        self.vel_meas = AlphaBeta.design(MEASURED_SPEED_BANDWIDTH_HZ, design.dt_s)
        self.kf = KalmanState(zero, tension0_n, design.kalman, design.kalman_rate_state)
        self.kk = KinematicState(zero, tension0_n, design.kinematic)
        self.rw1 = RandomWalk1()
        self.lp = LowPass.design(design.lowpass_hz, design.dt_s)
        self.material = 0.5 * math.pi * n.package_density_kg_m3 * n.winding_width_m
        self.core_r4 = n.core_radius_m**4
        z = zero + 0.0
        self.theta_u = z + 0.0
        self.theta_m_u = z + 0.0
        self.theta_m_r = z + 0.0
        self.omega_u_meas = z + 0.0
        self.omega_r_meas = z + 0.0
        self.th_prev_u = z + 0.0
        self.th_prev_r = z + 0.0
        self.theta_r = z + 0.0
        self.omega_u = z + 0.0
        self.omega_r = z + 0.0
        self.radius_u = z + radius_u0_m
        self.radius_r = z + radius_r0_m
        self.tension_est = z + tension0_n
        self.p1 = z + design.kalman.p0_tension_n2
        self.t_filt = z + tension0_n
        self.int_fb = z + 0.0
        self.dob_t = z + tension0_n
        self.dob_u = z + 0.0
        self.u = z + 0.0
        self.u_lp = z + 0.0
        self.theta_ref_u = z + 0.0
        self.theta_ref_r = z + 0.0
        self.int_u = z + 0.0
        self.int_r = z + 0.0
        self.tau_u = z + 0.0
        self.tau_r = z + 0.0
        self.omega_ref_u = z + 0.0
        self.omega_ref_r = z + 0.0
        self.ratio_residual = z + 0.0

    def rate_estimate(self) -> Any:
        """The tension filter's model-error state ``d̂`` [N/s] (``None`` for filters without one)."""
        if self.d.tension_filter == "kinematic":
            return self.kk.x1
        if self.d.tension_filter == "kalman3" and self.d.kalman_rate_state:
            return self.kf.x3
        return None

    def step(self, counts_u: Any, counts_r: Any, loadcell_n: Any, tension_sp_n: Any, speed_sp_m_s: Any,
             accel_sp_m_s2: Any, enabled: Any) -> tuple[Any, Any]:
        """One tick; returns the torque commands ``(τ_u, τ_r)`` [N·m] before the safety gate."""
        d, ops, n = self.d, self.ops, self.d.nominal
        dt = d.dt_s
        # --- sense → estimate ---------------------------------------------------------------------
        th_u = counts_u * RAD_PER_COUNT
        th_r = counts_r * RAD_PER_COUNT
        r_u, r_r = self.radius_u, self.radius_r  # radii of the last tick, for the model terms
        ru2, rr2 = r_u * r_u, r_r * r_r
        j_u = n.j_core_u_kg_m2 + self.material * (ru2 * ru2 - self.core_r4)
        j_r = n.j_core_r_kg_m2 + self.material * (rr2 * rr2 - self.core_r4)
        t_prev = self.tension_est
        acc_u = (self.tau_u - n.b_u_n_m_s * self.omega_u + t_prev * r_u) / j_u
        acc_r = (self.tau_r - n.b_r_n_m_s * self.omega_r - t_prev * r_r) / j_r
        self.theta_u, self.omega_u = self.vel.step(self.theta_u, self.omega_u, th_u, acc_u)
        self.theta_r, self.omega_r = self.vel.step(self.theta_r, self.omega_r, th_r, acc_r)
        self.theta_m_u, self.omega_u_meas = self.vel_meas.step(self.theta_m_u, self.omega_u_meas, th_u)
        self.theta_m_r, self.omega_r_meas = self.vel_meas.step(self.theta_m_r, self.omega_r_meas, th_r)
        w_u, w_r = self.omega_u, self.omega_r
        r_u, r_r = self.radius.radii(th_u, th_r, ops)
        self.radius_u, self.radius_r = r_u, r_r
        k_s = n.span_stiffness_n_per_m
        inv_len = 1.0 / n.span_length_m
        filt = d.tension_filter
        if filt == "kalman3":
            v_take = ops.maximum(r_r * w_r, 0.0) + ops.maximum(-r_u * w_u, 0.0)
            sgn_u = ops.clip(w_u * 2.0, -1.0, 1.0)
            sgn_r = ops.clip(w_r * 2.0, -1.0, 1.0)
            model = TensionModel(a=v_take * inv_len, k_ru=k_s * r_u, k_rr=k_s * r_r, ru_ju=r_u / j_u,
                                 rr_jr=r_r / j_r, bu_ju=n.b_u_n_m_s / j_u, br_jr=n.b_r_n_m_s / j_r,
                                 accel_u=(self.tau_u - n.coulomb_u_n_m * sgn_u) / j_u,
                                 accel_r=(self.tau_r - n.coulomb_r_n_m * sgn_r) / j_r)
            unrolled_step(self.kf, model, loadcell_n, w_u, w_r, dt, d.kalman, d.kalman_rate_state)
            t_hat = self.kf.x0
        elif filt == "kinematic":
            v_take = ops.maximum(r_r * w_r, 0.0) + ops.maximum(-r_u * w_u, 0.0)
            stretch = k_s * (r_r * (th_r - self.th_prev_r) - r_u * (th_u - self.th_prev_u))
            kinematic_step(self.kk, loadcell_n, stretch, v_take * inv_len, dt, d.kinematic)
            t_hat = self.kk.x0
        elif filt == "kalman1":
            t_hat, self.p1 = self.rw1.step(self.tension_est, self.p1, loadcell_n)
        elif filt == "lowpass":
            t_hat = self.lp.step(self.tension_est, loadcell_n)
        else:
            t_hat = loadcell_n
        self.tension_est = t_hat
        self.th_prev_u, self.th_prev_r = th_u, th_r
        strain = t_hat * inv_len / k_s
        self.ratio_residual = self.radius.ratio_step(self.ratio_residual, r_u, w_u, r_r, w_r, strain, dt, ops)
        # --- outer tension loop -----------------------------------------------------------------
        en = enabled
        t_ref = tension_sp_n
        pf = d.ff_pole
        t_f_dot = (1.0 - pf) / dt * (t_ref - self.t_filt)
        self.t_filt = self.t_filt + en * (1.0 - pf) * (t_ref - self.t_filt)
        t_f = self.t_filt
        k_r = k_s * r_r
        a_n = ops.fabs(speed_sp_m_s) * inv_len
        u_ff = (t_f_dot + a_n * t_f) / k_r
        err = t_f - t_hat
        kp = d.omega_fb_rad_s / k_r
        u_fb = kp * err + self.int_fb
        # disturbance observer: d̂ = Q·[(s + a)/(k_s R_r)·T̂] − Q·u
        pd = d.dob_pole
        wd = d.omega_dob_rad_s
        self.dob_t = self.dob_t + en * (1.0 - pd) * (t_hat - self.dob_t)
        self.dob_u = self.dob_u + en * (1.0 - pd) * (self.u - self.dob_u)
        d_hat = (wd * t_hat + (a_n - wd) * self.dob_t) / k_r - self.dob_u if wd > 0.0 else 0.0
        u_raw = u_ff + u_fb - d_hat
        lim = d.correction_limit_rad_s
        u = ops.clip(u_raw, -lim, lim)
        free = (ops.fabs(u_raw) < lim) * en
        self.u = en * u
        # the paper's low-pass ahead of the position loop: keeps hum and noise out of the torque
        self.u_lp = self.u_lp + en * (1.0 - d.correction_pole) * (u - self.u_lp)
        u = self.u_lp
        # --- reference generator (radius compensation) -----------------------------------------
        w_ref_u = speed_sp_m_s / r_u
        w_ref_r = speed_sp_m_s / r_r + u
        self.omega_ref_u, self.omega_ref_r = w_ref_u, w_ref_r
        self.theta_ref_u = ops.where(en > 0.5, self.theta_ref_u + dt * w_ref_u, th_u)
        self.theta_ref_r = ops.where(en > 0.5, self.theta_ref_r + dt * w_ref_r, th_r)
        # --- inner position loops (inertia scheduled) -------------------------------------------
        wn, zeta, rho = d.pos_omega_n_rad_s, d.pos_zeta, d.pos_integral_ratio
        kp_u, ki_u, kd_u = position_gains(j_u, n.b_u_n_m_s, wn, zeta, rho)
        kp_r, ki_r, kd_r = position_gains(j_r, n.b_r_n_m_s, wn, zeta, rho)
        e_u = self.theta_ref_u - th_u
        e_r = self.theta_ref_r - th_r
        lim_t = P.TORQUE_LIMIT_N_M
        ff_u = (j_u * accel_sp_m_s2 / r_u + n.b_u_n_m_s * w_ref_u
                + n.coulomb_u_n_m * ops.clip(w_ref_u * 2.0, -1.0, 1.0) - t_f * r_u)
        ff_r = (j_r * accel_sp_m_s2 / r_r + n.b_r_n_m_s * w_ref_r
                + n.coulomb_r_n_m * ops.clip(w_ref_r * 2.0, -1.0, 1.0) + t_f * r_r)
        raw_u = ff_u + kp_u * e_u + kd_u * (w_ref_u - w_u) + ki_u * self.int_u
        raw_r = ff_r + kp_r * e_r + kd_r * (w_ref_r - w_r) + ki_r * self.int_r
        tau_u = ops.clip(raw_u, -lim_t, lim_t)
        tau_r = ops.clip(raw_r, -lim_t, lim_t)
        # anti-windup: integrate only while unsaturated and enabled
        sat_u = ops.fabs(raw_u) < lim_t
        sat_r = ops.fabs(raw_r) < lim_t
        self.int_u = self.int_u + en * sat_u * dt * e_u
        self.int_r = self.int_r + en * sat_r * dt * e_r
        self.int_fb = self.int_fb + free * sat_r * dt * kp * a_n * err
        self.tau_u, self.tau_r = en * tau_u, en * tau_r
        return self.tau_u, self.tau_r
