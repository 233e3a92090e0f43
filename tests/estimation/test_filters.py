"""Estimators: the unrolled Kalman filters match filterpy; tracker and radius maths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.estimation.kalman import (
    FilterpyTension,
    KalmanState,
    KalmanTuning,
    KinematicState,
    KinematicTuning,
    RandomWalk1,
    TensionModel,
    kinematic_step,
    unrolled_step,
)
from control_core.estimation.radius import RadiusModel
from control_core.estimation.velocity import AlphaBeta
from control_core.ops import ArrayOps, FloatOps


def _model(k: int) -> TensionModel:
    return TensionModel(a=1.6 + 0.5 * math.sin(k / 900), k_ru=8.0 - 1e-4 * k / 10, k_rr=3.0, ru_ju=10.1,
                        rr_jr=6.9, bu_ju=1.27, br_jr=2.37, accel_u=0.3 * math.sin(k / 300), accel_r=-0.2)


@pytest.mark.parametrize("with_rate_state", [True, False])
def test_unrolled_kalman_matches_filterpy_over_a_long_run(with_rate_state: bool) -> None:
    tuning = KalmanTuning()
    ours = KalmanState(0.0, 1.0, tuning, with_rate_state)
    ref = FilterpyTension(1.0, tuning, 1e-3, with_rate_state)
    rng = np.random.default_rng(42)
    worst = 0.0
    for k in range(30_000):
        m = _model(k)
        y, wu, wr = 1 + 0.05 * rng.standard_normal(3) * [1, 1, 1] + [0, 9, 25]
        unrolled_step(ours, m, y, wu, wr, 1e-3, tuning, with_rate_state)
        x = ref.step(m, y, wu, wr)
        worst = max(worst, abs(ours.x0 - x[0]), abs(ours.x1 - x[1]), abs(ours.x2 - x[2]))
    assert worst < 1e-9
    assert ours.p00 == pytest.approx(ref.kf.P[0, 0], rel=1e-9)


def test_kinematic_filter_matches_filterpy() -> None:
    from filterpy.kalman import KalmanFilter

    t = KinematicTuning()
    ours = KinematicState(0.0, 0.5, t)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([[0.5], [0.0]])
    kf.P = np.diag([t.p0_tension_n2, t.p0_rate_n2_s2])
    kf.Q = np.diag([t.q_tension_n2, t.q_rate_n2_s2])
    kf.R = np.array([[t.r_tension_n2]])
    kf.H = np.array([[1.0, 0.0]])
    kf.B = np.eye(2)
    rng = np.random.default_rng(1)
    worst = 0.0
    for k in range(20_000):
        a = 1.6 * (k > 5000)
        stretch = 1e-3 * math.sin(k / 200)
        y = 0.5 + 0.06 * rng.standard_normal()
        kinematic_step(ours, y, stretch, a, 1e-3, t)
        kf.F = np.array([[1 - a * 1e-3, 1e-3], [0.0, 1.0]])
        kf.predict(u=np.array([[stretch], [0.0]]))
        kf.update(np.array([[y]]))
        worst = max(worst, abs(ours.x0 - kf.x[0, 0]), abs(ours.x1 - kf.x[1, 0]))
    assert worst < 1e-9


def test_kalman_covariance_stays_positive_definite_on_arrays() -> None:
    tuning = KalmanTuning()
    s = KalmanState(np.zeros(4), 1.0, tuning, True)
    for k in range(3000):
        unrolled_step(s, _model(k), np.ones(4), np.full(4, 10.0), np.full(4, 26.0), 1e-3, tuning, True)
    P = np.array([[s.p00, s.p01, s.p02, s.p03], [s.p01, s.p11, s.p12, s.p13],
                  [s.p02, s.p12, s.p22, s.p23], [s.p03, s.p13, s.p23, s.p33]])
    for i in range(4):
        assert np.all(np.linalg.eigvalsh(P[:, :, i]) > 0)


def test_random_walk_converges_to_its_steady_state_gain() -> None:
    """Steady state of the scalar Riccati recursion: p⁻² − q·p⁻ − q·r = 0."""
    f = RandomWalk1()
    x, p = 0.0, 1.0
    for _ in range(5000):
        x, p = f.step(x, p, 1.0)
    q, r = f.q_n2, f.r_n2
    assert x == pytest.approx(1.0, abs=1e-9)
    assert p + q == pytest.approx((q + math.sqrt(q * q + 4 * q * r)) / 2, rel=1e-9)


def test_tracker_follows_a_constant_acceleration_from_counts() -> None:
    ab = AlphaBeta.design(30.0, 1e-3)
    th, w = 0.0, 0.0
    acc = 20.0
    for k in range(1, 3000):
        t = k * 1e-3
        true_th = 0.5 * acc * t * t
        counts = math.floor(true_th / (2 * math.pi / 10_000))
        th, w = ab.step(th, w, counts * 2 * math.pi / 10_000, acc)
    assert w == pytest.approx(acc * 2.999, abs=0.1)


def test_radius_is_linear_in_angle_as_the_wound_length_integral() -> None:
    c = 5e-4**2 / (math.pi * 0.05)
    rm = RadiusModel(0.08, 0.03, 0.5 * c, 0.02)
    theta = 2 * math.pi * 200  # 200 turns of each roll
    ru, rr = rm.radii(theta, theta, FloatOps)
    # integrate R² = R0² − c·∫R dθ numerically
    r, dth = 0.08, theta / 200_000
    for _ in range(200_000):
        r2 = r * r - c * r * dth
        r = math.sqrt(r2)
    assert ru == pytest.approx(r, rel=1e-6)
    assert rr > 0.03
    au, _ = rm.radii(np.array([theta]), np.array([theta]), ArrayOps)
    assert au[0] == ru
