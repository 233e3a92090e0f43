"""Kalman filters on yarn tension (PAPER-NOTES 2.4.2), a 1-state random walk, and a low-pass.

Tension model — the paper's 3-state model, linearised at the current radii, plus one optional
state of our own for the model error of the tension rate::

    x = [T, ω_u, ω_r, d]ᵀ                       [N, rad/s, rad/s, N/s]
    Ṫ   = −a·T − k_s·R_u·ω_u + k_s·R_r·ω_r + d       a = v_take/L_s  (transport)
    ω̇_u = ( R_u·T − B_u·ω_u + τ_u − τc_u·sgn ω_u) / J_u
    ω̇_r = (−R_r·T − B_r·ω_r + τ_r − τc_r·sgn ω_r) / J_r
    ḋ   = w_d                                         (random walk; q_d = 0 ⇒ the paper's filter)

discretised at ``T_s`` by ``F = I + A·T_s`` (Euler; ‖A‖·T_s < 0.1 here) with the input vector
``u_k = T_s·[0, (τ_u − τc_u·sgn)/J_u, (τ_r − τc_r·sgn)/J_r, 0]``. Measurements ``z = [y_T, ω̂_u, ω̂_r]``
(load cell and encoder speeds), ``H = [I₃ 0]``. Why ``d``: a ±15 % stiffness error makes the
kinematic prediction of Ṫ wrong by ~0.3 N/s at speed; with a measurement gain of ~0.02 per tick the
3-state estimate would then carry ~0.02 N of bias — the whole error budget. ``d`` absorbs it.

``unrolled_step`` is the same filter written out in scalars (the tick's form: ~5 µs in CPython and it
runs on arrays for batched sessions); ``FilterpyTension`` wraps filterpy's ``KalmanFilter`` as the
reference, and a test holds the two within 1e-9 over a long run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from control_core.ops import Ops


@dataclass(frozen=True)
class KalmanTuning:
    """Noise levels of the tension filter (tuned by hand, as in the paper; chosen once).

    r_*: measurement variances — load cell (σ 0.05 N white + vibration + hum ≈ 0.06 N) and
    encoder-speed estimates (≈ 0.05 rad/s); q_*: process variances per tick.
    """

    r_tension_n2: float = 0.06**2
    r_omega_rad2_s2: float = 0.05**2
    q_tension_n2: float = 1e-6**2
    q_omega_rad2_s2: float = 0.05**2
    q_rate_n2_s2: float = 0.003**2
    p0_tension_n2: float = 0.1**2
    p0_omega_rad2_s2: float = 1.0
    p0_rate_n2_s2: float = 0.2**2


class KalmanState:
    """Estimate and covariance (upper triangle of the symmetric 4×4 ``P``)."""

    __slots__ = ("p00", "p01", "p02", "p03", "p11", "p12", "p13", "p22", "p23", "p33", "x0", "x1", "x2", "x3")

    def __init__(self, zero: Any, tension0_n: Any, tuning: KalmanTuning, with_rate_state: bool) -> None:
        self.x0, self.x1, self.x2, self.x3 = zero + tension0_n, zero + 0.0, zero + 0.0, zero + 0.0
        self.p00 = zero + tuning.p0_tension_n2
        self.p11 = zero + tuning.p0_omega_rad2_s2
        self.p22 = zero + tuning.p0_omega_rad2_s2
        self.p33 = zero + (tuning.p0_rate_n2_s2 if with_rate_state else 0.0)
        self.p01 = self.p02 = self.p03 = self.p12 = self.p13 = self.p23 = zero + 0.0


@dataclass(frozen=True)
class TensionModel:
    """Coefficients of ``A`` and the input at one operating point (floats or arrays)."""

    a: Any          # transport rate v_take/L_s [1/s]
    k_ru: Any       # k_s·R_u [N/rad]
    k_rr: Any       # k_s·R_r [N/rad]
    ru_ju: Any      # R_u/J_u [1/(kg·m)]
    rr_jr: Any      # R_r/J_r
    bu_ju: Any      # B_u/J_u [1/s]
    br_jr: Any      # B_r/J_r
    accel_u: Any    # (τ_u − τc_u·sgn)/J_u [rad/s²]
    accel_r: Any    # (τ_r − τc_r·sgn)/J_r


def model_matrices(m: TensionModel, dt_s: float, with_rate_state: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(F, u)`` of the discretised model for one session (floats in ``m``): shapes (n,n), (n,)."""
    F = np.eye(4) + dt_s * np.array([
        [-m.a, -m.k_ru, m.k_rr, 1.0],
        [m.ru_ju, -m.bu_ju, 0.0, 0.0],
        [-m.rr_jr, 0.0, -m.br_jr, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ])
    u = dt_s * np.array([0.0, m.accel_u, m.accel_r, 0.0])
    n = 4 if with_rate_state else 3
    return F[:n, :n], u[:n]


def unrolled_step(s: KalmanState, m: TensionModel, y_n: Any, w_u: Any, w_r: Any, dt_s: float,
                  t: KalmanTuning, with_rate_state: bool) -> None:
    """One predict + update, written out (H = [I₃ 0], R diagonal).

    Predict ``x⁻ = F·x + u``, ``P⁻ = F·P·Fᵀ + Q``; update ``S = P⁻_zz + R``, ``K = P⁻Hᵀ·S⁻¹``,
    ``x = x⁻ + K·(z − H·x⁻)``, ``P = (I − K·H)·P⁻`` (= the Joseph form for the optimal gain; symmetric
    by construction as ``P⁻ − P⁻Hᵀ·S⁻¹·H·P⁻``). ``S⁻¹`` by cofactors.
    """
    f00 = 1.0 - dt_s * m.a
    f01 = -dt_s * m.k_ru
    f02 = dt_s * m.k_rr
    f03 = dt_s if with_rate_state else 0.0
    f10 = dt_s * m.ru_ju
    f11 = 1.0 - dt_s * m.bu_ju
    f20 = -dt_s * m.rr_jr
    f22 = 1.0 - dt_s * m.br_jr
    x0, x1, x2, x3 = s.x0, s.x1, s.x2, s.x3
    # x⁻ = F x + u
    n0 = f00 * x0 + f01 * x1 + f02 * x2 + f03 * x3
    n1 = f10 * x0 + f11 * x1 + dt_s * m.accel_u
    n2 = f20 * x0 + f22 * x2 + dt_s * m.accel_r
    n3 = x3
    p00, p01, p02, p03 = s.p00, s.p01, s.p02, s.p03
    p11, p12, p13, p22, p23, p33 = s.p11, s.p12, s.p13, s.p22, s.p23, s.p33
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
    a00 = m00 * f00 + m01 * f01 + m02 * f02 + m03 * f03 + t.q_tension_n2
    a01 = m00 * f10 + m01 * f11
    a02 = m00 * f20 + m02 * f22
    a03 = m03
    a11 = m10 * f10 + m11 * f11 + t.q_omega_rad2_s2
    a12 = m10 * f20 + m12 * f22
    a13 = m13
    a22 = m20 * f20 + m22 * f22 + t.q_omega_rad2_s2
    a23 = m23
    a33 = p33 + (t.q_rate_n2_s2 if with_rate_state else 0.0)
    # S = H P⁻ Hᵀ + R and its inverse by cofactors
    s00 = a00 + t.r_tension_n2
    s11 = a11 + t.r_omega_rad2_s2
    s22 = a22 + t.r_omega_rad2_s2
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
    s.x0 = n0 + k00 * e0 + k01 * e1 + k02 * e2
    s.x1 = n1 + k10 * e0 + k11 * e1 + k12 * e2
    s.x2 = n2 + k20 * e0 + k21 * e1 + k22 * e2
    s.x3 = n3 + k30 * e0 + k31 * e1 + k32 * e2
    # P = P⁻ − K H P⁻   (H P⁻ = first three rows of P⁻)
    s.p00 = a00 - (k00 * a00 + k01 * a01 + k02 * a02)
    s.p01 = a01 - (k00 * a01 + k01 * a11 + k02 * a12)
    s.p02 = a02 - (k00 * a02 + k01 * a12 + k02 * a22)
    s.p03 = a03 - (k00 * a03 + k01 * a13 + k02 * a23)
    s.p11 = a11 - (k10 * a01 + k11 * a11 + k12 * a12)
    s.p12 = a12 - (k10 * a02 + k11 * a12 + k12 * a22)
    s.p13 = a13 - (k10 * a03 + k11 * a13 + k12 * a23)
    s.p22 = a22 - (k20 * a02 + k21 * a12 + k22 * a22)
    s.p23 = a23 - (k20 * a03 + k21 * a13 + k22 * a23)
    s.p33 = a33 - (k30 * a03 + k31 * a13 + k32 * a23)


class FilterpyTension:
    """The same filter on filterpy's ``KalmanFilter`` — the reference (≈ 15 µs a step here)."""

    def __init__(self, tension0_n: float, tuning: KalmanTuning, dt_s: float, with_rate_state: bool = True) -> None:
        from filterpy.kalman import KalmanFilter

        n = 4 if with_rate_state else 3
        self.n, self.dt_s, self.with_rate_state = n, dt_s, with_rate_state
        kf = KalmanFilter(dim_x=n, dim_z=3)
        kf.x = np.zeros((n, 1))
        kf.x[0, 0] = tension0_n
        p0 = [tuning.p0_tension_n2, tuning.p0_omega_rad2_s2, tuning.p0_omega_rad2_s2, tuning.p0_rate_n2_s2]
        kf.P = np.diag(p0[:n])
        q = [tuning.q_tension_n2, tuning.q_omega_rad2_s2, tuning.q_omega_rad2_s2, tuning.q_rate_n2_s2]
        kf.Q = np.diag(q[:n])
        kf.R = np.diag([tuning.r_tension_n2, tuning.r_omega_rad2_s2, tuning.r_omega_rad2_s2])
        kf.H = np.eye(3, n)
        self.kf = kf

    def step(self, m: TensionModel, y_n: float, w_u: float, w_r: float) -> np.ndarray:
        F, u = model_matrices(m, self.dt_s, self.with_rate_state)
        self.kf.F = F
        self.kf.B = np.eye(self.n)
        self.kf.predict(u=u.reshape(-1, 1))
        self.kf.update(np.array([[y_n], [w_u], [w_r]]))
        return np.asarray(self.kf.x[:, 0])


@dataclass(frozen=True)
class RandomWalk1:
    """1-state random-walk Kalman filter: ``T_k = T_{k−1} + w``, ``y = T + v``.

    ``p⁻ = p + q``; ``K = p⁻/(p⁻ + r)``; ``T̂ += K·(y − T̂)``; ``p = (1 − K)·p⁻``.
    """

    q_n2: float = 2e-3**2
    r_n2: float = 0.06**2

    def step(self, x: Any, p: Any, y: Any) -> tuple[Any, Any]:
        pm = p + self.q_n2
        k = pm / (pm + self.r_n2)
        return x + k * (y - x), (1.0 - k) * pm


@dataclass(frozen=True)
class LowPass:
    """First-order low-pass ``T̂ += β·(y − T̂)``, ``β = 1 − exp(−2π·f_c·T_s)``."""

    beta: float

    @classmethod
    def design(cls, cutoff_hz: float, dt_s: float) -> LowPass:
        return cls(1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s))

    def step(self, x: Any, y: Any, ops: Ops | None = None) -> Any:
        return x + self.beta * (y - x)


@dataclass(frozen=True)
class KinematicTuning:
    """Noise levels of the kinematic tension filter (per tick; chosen once)."""

    r_tension_n2: float = 0.06**2
    q_tension_n2: float = 2e-4**2
    q_rate_n2_s2: float = 3e-4**2
    p0_tension_n2: float = 0.1**2
    p0_rate_n2_s2: float = 0.2**2


class KinematicState:
    """``x = [T, d]`` and the symmetric ``P`` (p00, p01, p11)."""

    __slots__ = ("p00", "p01", "p11", "x0", "x1")

    def __init__(self, zero: Any, tension0_n: Any, t: KinematicTuning) -> None:
        self.x0, self.x1 = zero + tension0_n, zero + 0.0
        self.p00, self.p01, self.p11 = zero + t.p0_tension_n2, zero + 0.0, zero + t.p0_rate_n2_s2


def kinematic_step(s: KinematicState, y_n: Any, stretch_n: Any, a: Any, dt_s: float, t: KinematicTuning) -> None:
    """2-state Kalman filter on ``[T, d]`` driven by the encoders' exact relative motion.

    The span law ``Ṫ = k_s·(R_r·ω_r − R_u·ω_u) − a·T + d`` integrated over one tick with the *count
    increments* instead of estimated speeds::

        T⁻ = (1 − a·T_s)·T + Δs + T_s·d,   Δs = k_s·(R_r·Δθ_r − R_u·Δθ_u)   [N]
        d⁻ = d                                              (model-error random walk) [N/s]
        y  = T + v

    Count increments telescope, so the kinematic part of the prediction carries one count of error
    (≈ 5 mN) instead of an integrated velocity-estimate error; the load cell only has to correct
    the slow model error ``d`` (stiffness mismatch, transport), which lets the filter keep its
    measurement bandwidth well under the 1–5 Hz of roll-frequency pick-up. ``F = [[1 − a·T_s, T_s],
    [0, 1]]``, ``H = [1, 0]``; update as in ``unrolled_step``.
    """
    f00 = 1.0 - a * dt_s
    n0 = f00 * s.x0 + stretch_n + dt_s * s.x1
    n1 = s.x1
    p00, p01, p11 = s.p00, s.p01, s.p11
    # P⁻ = F P Fᵀ + Q
    m00 = f00 * p00 + dt_s * p01
    m01 = f00 * p01 + dt_s * p11
    a00 = m00 * f00 + m01 * dt_s + t.q_tension_n2
    a01 = m01
    a11 = p11 + t.q_rate_n2_s2
    inv_s = 1.0 / (a00 + t.r_tension_n2)
    k0 = a00 * inv_s
    k1 = a01 * inv_s
    e = y_n - n0
    s.x0 = n0 + k0 * e
    s.x1 = n1 + k1 * e
    s.p00 = a00 - k0 * a00
    s.p01 = a01 - k0 * a01
    s.p11 = a11 - k1 * a01
