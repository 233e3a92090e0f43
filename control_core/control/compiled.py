"""The cascade controller's tick compiled with numba (one session), for the worker's 1 kHz loop.

The equations are those of :meth:`control_core.control.cascade.CascadeController.step` (estimation →
outer tension loop → reference generator → inertia-scheduled position loops; see there), written in
the same operation order over a flat ``float64`` state vector (``S_*``) and a settings vector
(``K_*``), so the compiled and the Python controller give the same torques to rounding.
``tests/control/test_control_compiled.py`` holds them together over whole runs.

Tension filters: all of ``CascadeController``'s — ``kinematic`` (default), the paper's ``kalman3``,
``kalman1``, ``lowpass`` and ``raw``; :func:`supports` guards a design with a filter added later.

:func:`control_step` also writes the monitor's ``vals`` vector (``control_core.monitor.compiled``)
and returns the filter's model-error state ``d̂`` (``nan`` when the filter has none).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control.cascade import MEASURED_SPEED_BANDWIDTH_HZ
from control_core.control.design import CascadeDesign
from control_core.errors import ConfigError
from control_core.estimation.kalman import LowPass, RandomWalk1
from control_core.estimation.radius import RadiusModel
from control_core.estimation.velocity import RAD_PER_COUNT, AlphaBeta
from control_core.jit import clip, kernel, pymax
from control_core.monitor import compiled as MC

FILTERS = {"kinematic": 0, "kalman3": 1, "kalman1": 2, "lowpass": 3, "raw": 4}

STATE_NAMES = (
    "theta_u", "omega_u", "theta_r", "omega_r", "theta_m_u", "omega_u_meas", "theta_m_r", "omega_r_meas",
    "radius_u", "radius_r", "tension_est", "kk_x0", "kk_x1", "kk_p00", "kk_p01", "kk_p11", "p1", "th_prev_u",
    "th_prev_r", "ratio_residual", "t_filt", "int_fb", "dob_t", "dob_u", "u", "u_lp", "theta_ref_u",
    "theta_ref_r", "int_u", "int_r", "tau_u", "tau_r", "omega_ref_u", "omega_ref_r",
    "kf_x0", "kf_x1", "kf_x2", "kf_x3", "kf_p00", "kf_p01", "kf_p02", "kf_p03", "kf_p11", "kf_p12", "kf_p13",
    "kf_p22", "kf_p23", "kf_p33",
)
"""The state vector, named as the attributes of ``CascadeController`` (``kk_*``: the kinematic filter,
``kf_*``: the paper's Kalman filter ``KalmanState``)."""
(S_TH_U, S_W_U, S_TH_R, S_W_R, S_THM_U, S_WM_U, S_THM_R, S_WM_R, S_R_U, S_R_R, S_T_EST, S_KX0, S_KX1, S_KP00,
 S_KP01, S_KP11, S_P1, S_THP_U, S_THP_R, S_RATIO, S_TFILT, S_INTFB, S_DOBT, S_DOBU, S_U, S_ULP, S_THREF_U,
 S_THREF_R, S_INT_U, S_INT_R, S_TAU_U, S_TAU_R, S_WREF_U, S_WREF_R, S_KF_X0, S_KF_X1, S_KF_X2, S_KF_X3, S_KF_P00,
 S_KF_P01, S_KF_P02, S_KF_P03, S_KF_P11, S_KF_P12, S_KF_P13, S_KF_P22, S_KF_P23, S_KF_P33) = range(len(STATE_NAMES))

CONFIG_NAMES = (
    "dt", "j_core_u", "j_core_r", "b_u", "b_r", "coul_u", "coul_r", "material", "core_r4", "k_s", "inv_len",
    "vel_alpha", "vel_beta_dt", "meas_alpha", "meas_beta_dt", "r_u0", "r_r0", "half_c", "core", "ratio_tau",
    "ratio_min_w", "kk_r", "kk_q_t", "kk_q_d", "rw_q", "rw_r", "lp_beta", "ff_pole", "dob_pole", "omega_dob",
    "omega_fb", "corr_lim", "corr_pole", "pos_wn", "pos_zeta", "pos_rho", "torque_lim", "filter",
    "kf_r_t", "kf_r_w", "kf_q_t", "kf_q_w", "kf_q_d", "kf_rate",
)
(K_DT, K_JCU, K_JCR, K_BU, K_BR, K_CU, K_CR, K_MAT, K_CR4, K_KS, K_INVL, K_VA, K_VB, K_MA, K_MB, K_RU0, K_RR0,
 K_HALFC, K_CORE, K_RTAU, K_RMIN, K_KKR, K_KKQT, K_KKQD, K_RWQ, K_RWR, K_LPB, K_FFP, K_DOBP, K_WDOB, K_WFB, K_CLIM,
 K_CPOLE, K_WN, K_ZETA, K_RHO, K_TLIM, K_FILTER, K_KF_RT, K_KF_RW, K_KF_QT, K_KF_QW, K_KF_QD,
 K_KF_RATE) = range(len(CONFIG_NAMES))

def supports(design: CascadeDesign) -> bool:
    """Whether :func:`control_step` implements the design's tension filter."""
    return design.tension_filter in FILTERS


def controller_config(d: CascadeDesign, radius_u0_m: float, radius_r0_m: float) -> np.ndarray:
    """The settings vector (``K_*``) of a design, with the same derived constants as the Python controller."""
    n = d.nominal
    vel = AlphaBeta.design(d.velocity_bandwidth_hz, d.dt_s)
    meas = AlphaBeta.design(MEASURED_SPEED_BANDWIDTH_HZ, d.dt_s)
    rad = RadiusModel(radius_u0_m=radius_u0_m, radius_r0_m=radius_r0_m, half_c_m=0.5 * n.wound_area_rate_m,
                      core_m=n.core_radius_m)
    rw1, lp = RandomWalk1(), LowPass.design(d.lowpass_hz, d.dt_s)
    values = {
        "dt": d.dt_s, "j_core_u": n.j_core_u_kg_m2, "j_core_r": n.j_core_r_kg_m2, "b_u": n.b_u_n_m_s,
        "b_r": n.b_r_n_m_s, "coul_u": n.coulomb_u_n_m, "coul_r": n.coulomb_r_n_m,
        "material": 0.5 * math.pi * n.package_density_kg_m3 * n.winding_width_m, "core_r4": n.core_radius_m**4,
        "k_s": n.span_stiffness_n_per_m, "inv_len": 1.0 / n.span_length_m, "vel_alpha": vel.alpha,
        "vel_beta_dt": vel.beta_over_dt, "meas_alpha": meas.alpha, "meas_beta_dt": meas.beta_over_dt,
        "r_u0": rad.radius_u0_m, "r_r0": rad.radius_r0_m, "half_c": rad.half_c_m, "core": rad.core_m,
        "ratio_tau": rad.tau_s, "ratio_min_w": rad.min_speed_rad_s, "kk_r": d.kinematic.r_tension_n2,
        "kk_q_t": d.kinematic.q_tension_n2, "kk_q_d": d.kinematic.q_rate_n2_s2, "rw_q": rw1.q_n2, "rw_r": rw1.r_n2,
        "lp_beta": lp.beta, "ff_pole": d.ff_pole, "dob_pole": d.dob_pole, "omega_dob": d.omega_dob_rad_s,
        "omega_fb": d.omega_fb_rad_s, "corr_lim": d.correction_limit_rad_s, "corr_pole": d.correction_pole,
        "pos_wn": d.pos_omega_n_rad_s, "pos_zeta": d.pos_zeta, "pos_rho": d.pos_integral_ratio,
        "torque_lim": P.TORQUE_LIMIT_N_M, "filter": FILTERS[d.tension_filter],
        "kf_r_t": d.kalman.r_tension_n2, "kf_r_w": d.kalman.r_omega_rad2_s2, "kf_q_t": d.kalman.q_tension_n2,
        "kf_q_w": d.kalman.q_omega_rad2_s2, "kf_q_d": d.kalman.q_rate_n2_s2, "kf_rate": float(d.kalman_rate_state),
    }
    return np.array([float(values[name]) for name in CONFIG_NAMES])


def controller_state(d: CascadeDesign, radius_u0_m: float, radius_r0_m: float, tension0_n: float) -> np.ndarray:
    """The initial state vector (``CascadeController.__init__``)."""
    st = np.zeros(len(STATE_NAMES))
    st[S_R_U], st[S_R_R] = radius_u0_m, radius_r0_m
    st[S_T_EST] = st[S_KX0] = st[S_TFILT] = st[S_DOBT] = tension0_n
    st[S_KP00], st[S_KP11] = d.kinematic.p0_tension_n2, d.kinematic.p0_rate_n2_s2
    st[S_P1] = d.kalman.p0_tension_n2
    st[S_KF_X0] = tension0_n
    st[S_KF_P00] = d.kalman.p0_tension_n2
    st[S_KF_P11] = st[S_KF_P22] = d.kalman.p0_omega_rad2_s2
    st[S_KF_P33] = d.kalman.p0_rate_n2_s2 if d.kalman_rate_state else 0.0
    return st


@kernel
def control_step(st: np.ndarray, c: np.ndarray, counts_u: float, counts_r: float, loadcell_n: float,
                 tension_sp_n: float, speed_sp_m_s: float, accel_sp_m_s2: float, en: float,
                 vals: np.ndarray) -> float:
    """One controller tick; torques in ``st[S_TAU_U]``, ``st[S_TAU_R]`` [N·m]; returns ``d̂`` [N/s] or nan."""
    dt = c[K_DT]
    b_u, b_r = c[K_BU], c[K_BR]
    th_u = counts_u * RAD_PER_COUNT
    th_r = counts_r * RAD_PER_COUNT
    r_u, r_r = st[S_R_U], st[S_R_R]
    ru2, rr2 = r_u * r_u, r_r * r_r
    j_u = c[K_JCU] + c[K_MAT] * (ru2 * ru2 - c[K_CR4])
    j_r = c[K_JCR] + c[K_MAT] * (rr2 * rr2 - c[K_CR4])
    t_prev = st[S_T_EST]
    acc_u = (st[S_TAU_U] - b_u * st[S_W_U] + t_prev * r_u) / j_u
    acc_r = (st[S_TAU_R] - b_r * st[S_W_R] - t_prev * r_r) / j_r
    _track(st, S_TH_U, S_W_U, th_u, acc_u, dt, c[K_VA], c[K_VB])
    _track(st, S_TH_R, S_W_R, th_r, acc_r, dt, c[K_VA], c[K_VB])
    _track(st, S_THM_U, S_WM_U, th_u, 0.0, dt, c[K_MA], c[K_MB])
    _track(st, S_THM_R, S_WM_R, th_r, 0.0, dt, c[K_MA], c[K_MB])
    w_u, w_r = st[S_W_U], st[S_W_R]
    r_u = pymax(c[K_RU0] - c[K_HALFC] * th_u, c[K_CORE])
    r_r = pymax(c[K_RR0] + c[K_HALFC] * th_r, c[K_CORE])
    st[S_R_U], st[S_R_R] = r_u, r_r
    k_s, inv_len = c[K_KS], c[K_INVL]
    filt = int(c[K_FILTER])
    d_rate = math.nan
    if filt == 0:
        v_take = pymax(r_r * w_r, 0.0) + pymax(-r_u * w_u, 0.0)
        stretch = k_s * (r_r * (th_r - st[S_THP_R]) - r_u * (th_u - st[S_THP_U]))
        _kinematic(st, c, loadcell_n, stretch, v_take * inv_len, dt)
        t_hat = st[S_KX0]
        d_rate = st[S_KX1]
    elif filt == 1:
        v_take = pymax(r_r * w_r, 0.0) + pymax(-r_u * w_u, 0.0)
        sgn_u = clip(w_u * 2.0, -1.0, 1.0)
        sgn_r = clip(w_r * 2.0, -1.0, 1.0)
        rate_state = c[K_KF_RATE] > 0.5
        _kalman3(st, c, loadcell_n, w_u, w_r, dt, rate_state, v_take * inv_len, k_s * r_u, k_s * r_r, r_u / j_u,
                 r_r / j_r, b_u / j_u, b_r / j_r, (st[S_TAU_U] - c[K_CU] * sgn_u) / j_u,
                 (st[S_TAU_R] - c[K_CR] * sgn_r) / j_r)
        t_hat = st[S_KF_X0]
        if rate_state:
            d_rate = st[S_KF_X3]
    elif filt == 2:
        pm = st[S_P1] + c[K_RWQ]
        k = pm / (pm + c[K_RWR])
        t_hat = st[S_T_EST] + k * (loadcell_n - st[S_T_EST])
        st[S_P1] = (1.0 - k) * pm
    elif filt == 3:
        t_hat = st[S_T_EST] + c[K_LPB] * (loadcell_n - st[S_T_EST])
    else:
        t_hat = loadcell_n
    st[S_T_EST] = t_hat
    st[S_THP_U], st[S_THP_R] = th_u, th_r
    strain = t_hat * inv_len / k_s
    # speed-ratio cross-check of the radii (estimation.radius.RadiusModel.ratio_step)
    moving = 1.0 if (abs(w_u) > c[K_RMIN] and abs(w_r) > c[K_RMIN]) else 0.0
    rho = (r_u * w_u) / (r_r * w_r) - (1.0 - strain) if moving > 0.0 else 0.0
    k_rho = dt / (c[K_RTAU] + dt)
    st[S_RATIO] = st[S_RATIO] + moving * k_rho * (rho - st[S_RATIO])
    # --- outer tension loop -----------------------------------------------------------------------
    t_ref = tension_sp_n
    pf = c[K_FFP]
    t_f_dot = (1.0 - pf) / dt * (t_ref - st[S_TFILT])
    st[S_TFILT] = st[S_TFILT] + en * (1.0 - pf) * (t_ref - st[S_TFILT])
    t_f = st[S_TFILT]
    k_r = k_s * r_r
    a_n = abs(speed_sp_m_s) * inv_len
    u_ff = (t_f_dot + a_n * t_f) / k_r
    err = t_f - t_hat
    kp = c[K_WFB] / k_r
    u_fb = kp * err + st[S_INTFB]
    pd = c[K_DOBP]
    wd = c[K_WDOB]
    st[S_DOBT] = st[S_DOBT] + en * (1.0 - pd) * (t_hat - st[S_DOBT])
    st[S_DOBU] = st[S_DOBU] + en * (1.0 - pd) * (st[S_U] - st[S_DOBU])
    d_hat = (wd * t_hat + (a_n - wd) * st[S_DOBT]) / k_r - st[S_DOBU] if wd > 0.0 else 0.0
    u_raw = u_ff + u_fb - d_hat
    lim = c[K_CLIM]
    u = clip(u_raw, -lim, lim)
    free = (1.0 if abs(u_raw) < lim else 0.0) * en
    st[S_U] = en * u
    st[S_ULP] = st[S_ULP] + en * (1.0 - c[K_CPOLE]) * (u - st[S_ULP])
    u = st[S_ULP]
    # --- reference generator ------------------------------------------------------------------------
    w_ref_u = speed_sp_m_s / r_u
    w_ref_r = speed_sp_m_s / r_r + u
    st[S_WREF_U], st[S_WREF_R] = w_ref_u, w_ref_r
    st[S_THREF_U] = st[S_THREF_U] + dt * w_ref_u if en > 0.5 else th_u
    st[S_THREF_R] = st[S_THREF_R] + dt * w_ref_r if en > 0.5 else th_r
    # --- inner position loops (design.position_gains, inertia scheduled) ----------------------------
    wn, zeta, rho_i = c[K_WN], c[K_ZETA], c[K_RHO]
    kd_u = j_u * (2.0 * zeta + rho_i) * wn - b_u
    kp_u = j_u * (1.0 + 2.0 * zeta * rho_i) * wn * wn
    ki_u = j_u * rho_i * wn * wn * wn
    kd_r = j_r * (2.0 * zeta + rho_i) * wn - b_r
    kp_r = j_r * (1.0 + 2.0 * zeta * rho_i) * wn * wn
    ki_r = j_r * rho_i * wn * wn * wn
    e_u = st[S_THREF_U] - th_u
    e_r = st[S_THREF_R] - th_r
    lim_t = c[K_TLIM]
    ff_u = (j_u * accel_sp_m_s2 / r_u + b_u * w_ref_u + c[K_CU] * clip(w_ref_u * 2.0, -1.0, 1.0) - t_f * r_u)
    ff_r = (j_r * accel_sp_m_s2 / r_r + b_r * w_ref_r + c[K_CR] * clip(w_ref_r * 2.0, -1.0, 1.0) + t_f * r_r)
    raw_u = ff_u + kp_u * e_u + kd_u * (w_ref_u - w_u) + ki_u * st[S_INT_U]
    raw_r = ff_r + kp_r * e_r + kd_r * (w_ref_r - w_r) + ki_r * st[S_INT_R]
    tau_u = clip(raw_u, -lim_t, lim_t)
    tau_r = clip(raw_r, -lim_t, lim_t)
    sat_u = 1.0 if abs(raw_u) < lim_t else 0.0
    sat_r = 1.0 if abs(raw_r) < lim_t else 0.0
    st[S_INT_U] = st[S_INT_U] + en * sat_u * dt * e_u
    st[S_INT_R] = st[S_INT_R] + en * sat_r * dt * e_r
    st[S_INTFB] = st[S_INTFB] + free * sat_r * dt * kp * a_n * err
    st[S_TAU_U], st[S_TAU_R] = en * tau_u, en * tau_r
    # the monitor's dataset row of this tick (monitor.online.monitor_values)
    vals[MC.V_Y], vals[MC.V_WU], vals[MC.V_WR] = loadcell_n, st[S_WM_U], st[S_WM_R]
    vals[MC.V_TREF], vals[MC.V_VREF] = tension_sp_n, speed_sp_m_s
    vals[MC.V_WREF_U], vals[MC.V_WREF_R] = w_ref_u, w_ref_r
    vals[MC.V_TAU_U], vals[MC.V_TAU_R] = st[S_TAU_U], st[S_TAU_R]
    vals[MC.V_RU], vals[MC.V_RR], vals[MC.V_THAT] = r_u, r_r, t_hat
    return d_rate


@kernel
def _track(st: np.ndarray, i_th: int, i_w: int, theta_meas: float, accel: float, dt: float, alpha: float,
           beta_over_dt: float) -> None:
    """``AlphaBeta.step`` on ``st[i_th], st[i_w]``."""
    pred = st[i_th] + dt * st[i_w] + (0.5 * dt * dt) * accel
    w_pred = st[i_w] + dt * accel
    r = theta_meas - pred
    st[i_th] = pred + alpha * r
    st[i_w] = w_pred + beta_over_dt * r


@kernel
def _kalman3(st: np.ndarray, c: np.ndarray, y_n: float, w_u: float, w_r: float, dt_s: float, rate_state: bool,
             m_a: float, m_k_ru: float, m_k_rr: float, m_ru_ju: float, m_rr_jr: float, m_bu_ju: float, m_br_jr: float,
             m_accel_u: float, m_accel_r: float) -> None:
    """``estimation.kalman.unrolled_step`` (the paper's filter, with the optional rate state) on the
    ``kf_*`` slots; ``m_*`` are the ``TensionModel`` coefficients. Equations: see there."""
    f00 = 1.0 - dt_s * m_a
    f01 = -dt_s * m_k_ru
    f02 = dt_s * m_k_rr
    f03 = dt_s if rate_state else 0.0
    f10 = dt_s * m_ru_ju
    f11 = 1.0 - dt_s * m_bu_ju
    f20 = -dt_s * m_rr_jr
    f22 = 1.0 - dt_s * m_br_jr
    x0, x1, x2, x3 = st[S_KF_X0], st[S_KF_X1], st[S_KF_X2], st[S_KF_X3]
    # x⁻ = F x + u
    n0 = f00 * x0 + f01 * x1 + f02 * x2 + f03 * x3
    n1 = f10 * x0 + f11 * x1 + dt_s * m_accel_u
    n2 = f20 * x0 + f22 * x2 + dt_s * m_accel_r
    n3 = x3
    p00, p01, p02, p03 = st[S_KF_P00], st[S_KF_P01], st[S_KF_P02], st[S_KF_P03]
    p11, p12, p13 = st[S_KF_P11], st[S_KF_P12], st[S_KF_P13]
    p22, p23, p33 = st[S_KF_P22], st[S_KF_P23], st[S_KF_P33]
    # M = F P  (rows of F are sparse: F[1] = [f10 f11 0 0], F[2] = [f20 0 f22 0], F[3] = e₃)
    m00 = f00 * p00 + f01 * p01 + f02 * p02 + f03 * p03
    m01 = f00 * p01 + f01 * p11 + f02 * p12 + f03 * p13
    m02 = f00 * p02 + f01 * p12 + f02 * p22 + f03 * p23
    m03 = f00 * p03 + f01 * p13 + f02 * p23 + f03 * p33
    m10 = f10 * p00 + f11 * p01
    m11 = f10 * p01 + f11 * p11
    m12 = f10 * p02 + f11 * p12
    m13 = f10 * p03 + f11 * p13
    m20 = f20 * p00 + f22 * p02
    m22 = f20 * p02 + f22 * p22
    m23 = f20 * p03 + f22 * p23
    # P⁻ = M Fᵀ + Q
    a00 = m00 * f00 + m01 * f01 + m02 * f02 + m03 * f03 + c[K_KF_QT]
    a01 = m00 * f10 + m01 * f11
    a02 = m00 * f20 + m02 * f22
    a03 = m03
    a11 = m10 * f10 + m11 * f11 + c[K_KF_QW]
    a12 = m10 * f20 + m12 * f22
    a13 = m13
    a22 = m20 * f20 + m22 * f22 + c[K_KF_QW]
    a23 = m23
    a33 = p33 + (c[K_KF_QD] if rate_state else 0.0)
    # S = H P⁻ Hᵀ + R and its inverse by cofactors
    s00 = a00 + c[K_KF_RT]
    s11 = a11 + c[K_KF_RW]
    s22 = a22 + c[K_KF_RW]
    c00 = s11 * s22 - a12 * a12
    c01 = a02 * a12 - a01 * s22
    c02 = a01 * a12 - a02 * s11
    c11 = s00 * s22 - a02 * a02
    c12 = a01 * a02 - s00 * a12
    c22 = s00 * s11 - a01 * a01
    inv_det = 1.0 / (s00 * c00 + a01 * c01 + a02 * c02)
    i00, i01, i02 = c00 * inv_det, c01 * inv_det, c02 * inv_det
    i11, i12, i22 = c11 * inv_det, c12 * inv_det, c22 * inv_det
    # K = P⁻Hᵀ S⁻¹  (4×3): rows are [a_r0 a_r1 a_r2]·S⁻¹
    k00 = a00 * i00 + a01 * i01 + a02 * i02
    k01 = a00 * i01 + a01 * i11 + a02 * i12
    k02 = a00 * i02 + a01 * i12 + a02 * i22
    k10 = a01 * i00 + a11 * i01 + a12 * i02
    k11 = a01 * i01 + a11 * i11 + a12 * i12
    k12 = a01 * i02 + a11 * i12 + a12 * i22
    k20 = a02 * i00 + a12 * i01 + a22 * i02
    k21 = a02 * i01 + a12 * i11 + a22 * i12
    k22 = a02 * i02 + a12 * i12 + a22 * i22
    k30 = a03 * i00 + a13 * i01 + a23 * i02
    k31 = a03 * i01 + a13 * i11 + a23 * i12
    k32 = a03 * i02 + a13 * i12 + a23 * i22
    # x = x⁻ + K (z − H x⁻)
    e0, e1, e2 = y_n - n0, w_u - n1, w_r - n2
    st[S_KF_X0] = n0 + k00 * e0 + k01 * e1 + k02 * e2
    st[S_KF_X1] = n1 + k10 * e0 + k11 * e1 + k12 * e2
    st[S_KF_X2] = n2 + k20 * e0 + k21 * e1 + k22 * e2
    st[S_KF_X3] = n3 + k30 * e0 + k31 * e1 + k32 * e2
    # P = P⁻ − K H P⁻   (H P⁻ = first three rows of P⁻)
    st[S_KF_P00] = a00 - (k00 * a00 + k01 * a01 + k02 * a02)
    st[S_KF_P01] = a01 - (k00 * a01 + k01 * a11 + k02 * a12)
    st[S_KF_P02] = a02 - (k00 * a02 + k01 * a12 + k02 * a22)
    st[S_KF_P03] = a03 - (k00 * a03 + k01 * a13 + k02 * a23)
    st[S_KF_P11] = a11 - (k10 * a01 + k11 * a11 + k12 * a12)
    st[S_KF_P12] = a12 - (k10 * a02 + k11 * a12 + k12 * a22)
    st[S_KF_P13] = a13 - (k10 * a03 + k11 * a13 + k12 * a23)
    st[S_KF_P22] = a22 - (k20 * a02 + k21 * a12 + k22 * a22)
    st[S_KF_P23] = a23 - (k20 * a03 + k21 * a13 + k22 * a23)
    st[S_KF_P33] = a33 - (k30 * a03 + k31 * a13 + k32 * a23)


@kernel
def _kinematic(st: np.ndarray, c: np.ndarray, y_n: float, stretch_n: float, a: float, dt_s: float) -> None:
    """``estimation.kalman.kinematic_step`` on the ``kk_*`` slots."""
    f00 = 1.0 - a * dt_s
    n0 = f00 * st[S_KX0] + stretch_n + dt_s * st[S_KX1]
    n1 = st[S_KX1]
    p00, p01, p11 = st[S_KP00], st[S_KP01], st[S_KP11]
    m00 = f00 * p00 + dt_s * p01
    m01 = f00 * p01 + dt_s * p11
    a00 = m00 * f00 + m01 * dt_s + c[K_KKQT]
    a01 = m01
    a11 = p11 + c[K_KKQD]
    inv_s = 1.0 / (a00 + c[K_KKR])
    k0 = a00 * inv_s
    k1 = a01 * inv_s
    e = y_n - n0
    st[S_KX0] = n0 + k0 * e
    st[S_KX1] = n1 + k1 * e
    st[S_KP00] = a00 - k0 * a00
    st[S_KP01] = a01 - k0 * a01
    st[S_KP11] = a11 - k1 * a01


@kernel
def control_and_monitor(k_run: int, monitored: bool, cst: np.ndarray, ccfg: np.ndarray, counts_u: float,
                        counts_r: float, loadcell_n: float, tension_sp_n: float, speed_sp_m_s: float,
                        accel_sp_m_s2: float, en: float, vals: np.ndarray, prev: np.ndarray, src: np.ndarray,
                        lag: np.ndarray, x: np.ndarray, work: np.ndarray, centre: np.ndarray, G2: np.ndarray,
                        C: np.ndarray, s: np.ndarray, floor: np.ndarray, mean: np.ndarray, var: np.ndarray,
                        has_model: bool, dst: np.ndarray, dcfg: np.ndarray) -> tuple[float, float, float]:
    """The worker tick's estimate → control → monitor in one call; returns ``(τ_u, τ_r, tripped)``.

    ``monitored``: the line is running (the monitor sees only running ticks, as in ``LineTick.step``).
    """
    d_rate = control_step(cst, ccfg, counts_u, counts_r, loadcell_n, tension_sp_n, speed_sp_m_s, accel_sp_m_s2,
                          en, vals)
    tripped = 0.0
    filt = int(ccfg[K_FILTER])  # the filters with a model-error state d̂ feed the drift rule
    if monitored:
        tripped = MC.monitor_step(k_run, vals, prev, src, lag, x, work, centre, G2, C, s, floor, mean, var, has_model,
                                  dst, dcfg, counts_u, counts_r, abs(speed_sp_m_s) * ccfg[K_INVL], d_rate,
                                  filt == 0 or (filt == 1 and ccfg[K_KF_RATE] > 0.5))
    return cst[S_TAU_U], cst[S_TAU_R], tripped


class CompiledCascade:
    """The compiled controller's state behind the attribute names of ``CascadeController`` (read side).

    ``step`` mirrors ``CascadeController.step`` for tests and tools; the worker calls
    :func:`control_and_monitor` directly with :attr:`st`, :attr:`cfg` and :attr:`vals`.
    """

    def __init__(self, design: CascadeDesign, *, radius_u0_m: float, radius_r0_m: float, tension0_n: float) -> None:
        if not supports(design):
            raise ConfigError(f"tension_filter = {design.tension_filter!r}: not compiled (one of {sorted(FILTERS)}; "
                              "use CascadeController)")
        self.d = design
        self.cfg = controller_config(design, radius_u0_m, radius_r0_m)
        self.st = controller_state(design, radius_u0_m, radius_r0_m, tension0_n)
        self.vals = np.zeros(len(MC.VALUE_NAMES))

    def kernel_args(self, monitor: MC.CompiledMonitor) -> tuple[Any, ...]:
        """The arguments of :func:`control_and_monitor` after ``en``: this controller's ``vals`` and the
        monitor's buffers, constants and detector state (all shared, not copied)."""
        return (self.vals, monitor.prev, monitor.src, monitor.lag, monitor.x, monitor.work, *monitor.arrays,
                monitor.mean, monitor.var, monitor.has_model, monitor.detector.st, monitor.detector.cfg)

    def _get(self, i: int) -> float:
        return float(self.st[i])

    radius_u = property(lambda self: self._get(S_R_U))
    radius_r = property(lambda self: self._get(S_R_R))
    tension_est = property(lambda self: self._get(S_T_EST))
    omega_u = property(lambda self: self._get(S_W_U))
    omega_r = property(lambda self: self._get(S_W_R))
    omega_u_meas = property(lambda self: self._get(S_WM_U))
    omega_r_meas = property(lambda self: self._get(S_WM_R))
    omega_ref_u = property(lambda self: self._get(S_WREF_U))
    omega_ref_r = property(lambda self: self._get(S_WREF_R))
    tau_u = property(lambda self: self._get(S_TAU_U))
    tau_r = property(lambda self: self._get(S_TAU_R))
    ratio_residual = property(lambda self: self._get(S_RATIO))

    def rate_estimate(self) -> float | None:
        """The tension filter's model-error state ``d̂`` [N/s] (``None`` for filters without one)."""
        if self.d.tension_filter == "kinematic":
            return self._get(S_KX1)
        if self.d.tension_filter == "kalman3" and self.d.kalman_rate_state:
            return self._get(S_KF_X3)
        return None

    def step(self, counts_u: float, counts_r: float, loadcell_n: float, tension_sp_n: float, speed_sp_m_s: float,
             accel_sp_m_s2: float, enabled: float) -> tuple[float, float]:
        """One tick; returns ``(τ_u, τ_r)`` [N·m] before the safety gate (``CascadeController.step``)."""
        control_step(self.st, self.cfg, float(counts_u), float(counts_r), float(loadcell_n), float(tension_sp_n),
                     float(speed_sp_m_s), float(accel_sp_m_s2), float(enabled), self.vals)
        return self.tau_u, self.tau_r
