"""The monitor's tick compiled with numba: feature assembly → stacked GPR prediction → detector.

The same equations as :class:`control_core.monitor.predictor.StackedPredictor` (mean and variance of
the three models) and :meth:`control_core.monitor.detector.Detector._step_scalar` (GPR residual
tests, rules, first-out latch), written over flat ``float64`` state and settings vectors so that one
compiled call does a whole tick with no Python objects in between. The Python classes stay the
reference and the batch path; ``tests/monitor/test_monitor_compiled.py`` runs both on the same input
streams and requires identical decisions, means within 1e-9 of their scale and variances within 1e-9
of the prior variance ``s`` (BLAS sums in another order than numpy's ``matmul``).

Layouts (indices are module constants; ``DET_*`` names the detector state, ``CFG_*`` its settings)::

    vals  (12,)  this tick's dataset columns, VALUE_NAMES order       [N, rad/s, m/s, N·m, m]
    prev  (12,)  last tick's (the ``*_lag1`` inputs)
    x     (n,)   the predictor's raw feature vector: x_j = (prev if lag_j else vals)[src_j]
    xa    (2n+1,) = [x − c, (x − c)², 1]                                  (in a scratch vector)
    q     = exp(G₂·xa)          G₂ (3·M', 2n+1)
    r_k   = C_k·q_k             C (3, M'+1, M'):  μ_k = r_k[0],  σ²_k = max(s_k − |r_k[1:]|², floor_k)

Compilation is lazy and cached on disk (``cache=True``); :func:`warm_up` compiles before a real-time
loop starts so the first tick does not stall.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control_core.jit import kernel, pymax
from control_core.monitor import detector as D
from control_core.monitor.detector import DetectorSettings, isolate
from control_core.monitor.features import COLUMNS, LAG_SUFFIX, base_column
from control_core.monitor.predictor import StackedPredictor

VALUE_NAMES: tuple[str, ...] = (*COLUMNS[1:], "tension_est_n")
"""The ``vals`` vector: the dataset columns of a tick without ``t_s`` (``features.COLUMNS``), then the
tension estimate — the keys of ``online.monitor_values``."""
(V_Y, V_WU, V_WR, V_TREF, V_VREF, V_WREF_U, V_WREF_R, V_TAU_U, V_TAU_R, V_RU, V_RR, V_THAT) = (
    VALUE_NAMES.index(name) for name in (
        "tension_meas_n", "omega_u_rad_s", "omega_r_rad_s", "tension_ref_n", "line_speed_ref_m_s",
        "omega_u_ref_rad_s", "omega_r_ref_rad_s", "tau_u_n_m", "tau_r_n_m", "radius_u_m", "radius_r_m",
        "tension_est_n"))

# --- detector state ----------------------------------------------------------------------------
DET_N_GPR = 0            # 3 slots
DET_N_WEB = 3
DET_N_ENC_U = 4
DET_N_ENC_R = 5
DET_N_FROZEN = 6
DET_N_DRIFT = 7
DET_N_WRONG_U = 8
DET_N_WRONG_R = 9
DET_STEADY_S = 10
DET_S_DX = 11
DET_S_XX = 12
DET_LEARN_S = 13
DET_PREV_CU = 14
DET_PREV_CR = 15
DET_PREV_Y = 16
DET_PREV_RT = 17
DET_PREV_RV = 18
DET_TRIPPED = 19
DET_CAUSE = 20
DET_TRIP_TICK = 21
DET_RES = 22             # 3 slots
DET_TH = 25              # 3 slots
DET_AT_RES = 28          # 3 slots
DET_AT_Y = 31
DET_TQ_R = 32            # 2 slots each from here
DET_TQ_P = 34
DET_TQ_N = 36
DET_TQ_B = 38
DET_HAVE_W = 40
DET_PREV_W = 41
DET_PREV_TAU = 43
DET_HAVE_PREV = 45       # the monitor's lag buffer holds a tick
DET_SIZE = 46

# --- detector settings -------------------------------------------------------------------------
CFG_Z, CFG_CONSEC, CFG_FLOOR, CFG_WEB_N, CFG_WEB_TICKS, CFG_GPR, CFG_RULES, CFG_NOMINAL, CFG_DT, CFG_LAM, \
    CFG_KB, CFG_AXES, CFG_MATERIAL, CFG_CORE4 = 0, 1, 2, 5, 6, 7, 8, 9, 10, 11, 12, 13, 19, 20
CFG_SIZE = 21  # CFG_AXES: (J_core, B, τc) per axis, unwinder then rewinder

def detector_config(s: DetectorSettings, dt_s: float) -> np.ndarray:
    """The settings vector of :func:`detect` (layout ``CFG_*``)."""
    cfg = np.zeros(CFG_SIZE)
    cfg[CFG_Z], cfg[CFG_CONSEC] = s.z, s.consecutive
    cfg[CFG_FLOOR: CFG_FLOOR + 3] = s.floors
    cfg[CFG_WEB_N], cfg[CFG_WEB_TICKS] = s.web_break_tension_n, s.web_break_ticks
    cfg[CFG_GPR], cfg[CFG_RULES] = float(s.gpr_enabled), float(s.rules)
    cfg[CFG_DT], cfg[CFG_LAM], cfg[CFG_KB] = dt_s, float(np.exp(-dt_s / D.TORQUE_WINDOW_S)), dt_s / D.TORQUE_BASELINE_S
    n = s.nominal
    if n is not None:
        cfg[CFG_NOMINAL] = 1.0
        cfg[CFG_AXES: CFG_AXES + 6] = (n.j_core_u_kg_m2, n.b_u_n_m_s, n.coulomb_u_n_m,
                                       n.j_core_r_kg_m2, n.b_r_n_m_s, n.coulomb_r_n_m)
        cfg[CFG_MATERIAL] = 0.5 * np.pi * n.package_density_kg_m3 * n.winding_width_m
        cfg[CFG_CORE4] = n.core_radius_m**4
    return cfg


def detector_state() -> np.ndarray:
    """A fresh detector state vector (as ``Detector.__init__``)."""
    st = np.zeros(DET_SIZE)
    st[DET_PREV_Y] = st[DET_PREV_RT] = st[DET_PREV_RV] = np.nan
    st[DET_TRIP_TICK] = -1.0
    st[DET_TH: DET_TH + 3] = np.inf
    return st


@kernel
def _fire(first: int, code: int, fired: bool) -> int:
    """First-out bookkeeping: the lowest cause code that fired this tick (0: none)."""
    if fired and (first == 0 or code < first):
        return code
    return first


@kernel
def detect(k: int, st: np.ndarray, cfg: np.ndarray, vals: np.ndarray, counts_u: float, counts_r: float,
           transport_a: float, rate_est_n_s: float, has_rate: bool, have_gpr: bool, mean: np.ndarray,
           var: np.ndarray) -> float:
    """One detector tick (``Detector._step_scalar``); returns the latched-trip flag."""
    first = 0
    y_n, omega_u, omega_r = vals[V_Y], vals[V_WU], vals[V_WR]
    t_ref, v_ref = vals[V_TREF], vals[V_VREF]
    if have_gpr and cfg[CFG_GPR] > 0.5:
        for i in range(3):
            meas = y_n if i == 0 else (omega_u if i == 1 else omega_r)
            e = meas - mean[i]
            th = cfg[CFG_Z] * math.sqrt(var[i])
            if th < cfg[CFG_FLOOR + i]:
                th = cfg[CFG_FLOOR + i]
            st[DET_RES + i] = e
            st[DET_TH + i] = th
            st[DET_N_GPR + i] = st[DET_N_GPR + i] + 1.0 if abs(e) > th else 0.0
            first = _fire(first, 5 + i, st[DET_N_GPR + i] >= cfg[CFG_CONSEC])  # Cause.GPR_TENSION + i
    if cfg[CFG_RULES] > 0.5:
        level = pymax(cfg[CFG_WEB_N], D.WEB_BREAK_FRACTION * t_ref)
        st[DET_N_WEB] = st[DET_N_WEB] + 1.0 if (y_n < level and t_ref >= D.WEB_BREAK_MIN_REF_N) else 0.0
        first = _fire(first, 4, st[DET_N_WEB] >= cfg[CFG_WEB_TICKS])  # WEB_BREAK
        if counts_u == st[DET_PREV_CU] and (st[DET_N_ENC_U] > 0 or abs(omega_u) > D.ENCODER_MIN_SPEED_RAD_S):
            st[DET_N_ENC_U] += 1.0
        else:
            st[DET_N_ENC_U] = 0.0
        if counts_r == st[DET_PREV_CR] and (st[DET_N_ENC_R] > 0 or abs(omega_r) > D.ENCODER_MIN_SPEED_RAD_S):
            st[DET_N_ENC_R] += 1.0
        else:
            st[DET_N_ENC_R] = 0.0
        st[DET_PREV_CU], st[DET_PREV_CR] = counts_u, counts_r
        first = _fire(first, 1, st[DET_N_ENC_U] >= D.ENCODER_STOP_TICKS)  # ENCODER_STOPPED_U
        first = _fire(first, 2, st[DET_N_ENC_R] >= D.ENCODER_STOP_TICKS)
        st[DET_N_FROZEN] = st[DET_N_FROZEN] + 1.0 if y_n == st[DET_PREV_Y] else 0.0
        st[DET_PREV_Y] = y_n
        first = _fire(first, 3, st[DET_N_FROZEN] >= D.FROZEN_TICKS - 1)  # LOADCELL_FROZEN
        same = t_ref == st[DET_PREV_RT] and v_ref == st[DET_PREV_RV]
        st[DET_STEADY_S] = st[DET_STEADY_S] + cfg[CFG_DT] if same else 0.0
        st[DET_PREV_RT], st[DET_PREV_RV] = t_ref, v_ref
        if has_rate:
            first = _fire(first, 10, _drift(st, cfg, rate_est_n_s, transport_a * t_ref))  # LOADCELL_DRIFT
        w_ref_u, w_ref_r = vals[V_WREF_U], vals[V_WREF_R]
        w_min = D.WRONG_WAY_MIN_RAD_S
        wrong_u = omega_u * w_ref_u < 0 and abs(omega_u) > w_min and abs(w_ref_u) > w_min
        wrong_r = omega_r * w_ref_r < 0 and abs(omega_r) > w_min and abs(w_ref_r) > w_min
        st[DET_N_WRONG_U] = st[DET_N_WRONG_U] + 1.0 if wrong_u else 0.0
        st[DET_N_WRONG_R] = st[DET_N_WRONG_R] + 1.0 if wrong_r else 0.0
        first = _fire(first, 8, st[DET_N_WRONG_U] >= D.WRONG_WAY_TICKS)  # WRONG_WAY_U
        first = _fire(first, 9, st[DET_N_WRONG_R] >= D.WRONG_WAY_TICKS)
        if cfg[CFG_NOMINAL] > 0.5:
            first = _torque_rule(st, cfg, vals, first)
    if st[DET_TRIPPED] != 0.0 or first == 0 or k * cfg[CFG_DT] < D.ARM_AFTER_S:
        return st[DET_TRIPPED]
    st[DET_CAUSE], st[DET_TRIP_TICK], st[DET_TRIPPED] = float(first), float(k), 1.0
    for i in range(3):
        st[DET_AT_RES + i] = st[DET_RES + i]
    st[DET_AT_Y] = y_n
    return 1.0


@kernel
def _drift(st: np.ndarray, cfg: np.ndarray, d_hat: float, x: float) -> bool:
    """``Detector._drift_scalar``: returns whether the drift rule fires."""
    learned = st[DET_LEARN_S] >= D.DRIFT_LEARN_S
    rho = st[DET_S_DX] / pymax(st[DET_S_XX], 1e-9) if learned else 0.0
    limit = D.DRIFT_BASE_N_S + (D.DRIFT_LEARNED_FRACTION if learned else D.DRIFT_STIFFNESS_FRACTION) * x
    if st[DET_STEADY_S] >= D.DRIFT_STEADY_S:
        st[DET_N_DRIFT] = st[DET_N_DRIFT] + 1.0 if abs(d_hat - rho * x) > limit else 0.0
        if x > D.DRIFT_LEARN_MIN_N_S and st[DET_N_DRIFT] == 0:
            k_l = cfg[CFG_DT] / D.DRIFT_LEARN_TAU_S
            st[DET_S_DX] += k_l * (d_hat * x - st[DET_S_DX])
            st[DET_S_XX] += k_l * (x * x - st[DET_S_XX])
            st[DET_LEARN_S] += cfg[CFG_DT]
    return st[DET_N_DRIFT] >= D.DRIFT_TICKS


@kernel
def _torque_rule(st: np.ndarray, cfg: np.ndarray, vals: np.ndarray, first: int) -> int:
    """``Detector._torque_rule`` for both axes; returns the updated first-out code."""
    dt, lam, mat, core4 = cfg[CFG_DT], cfg[CFG_LAM], cfg[CFG_MATERIAL], cfg[CFG_CORE4]
    t_hat = vals[V_THAT]
    for i in range(2):
        w = vals[V_WU] if i == 0 else vals[V_WR]
        tau_now = vals[V_TAU_U] if i == 0 else vals[V_TAU_R]
        radius = vals[V_RU] if i == 0 else vals[V_RR]
        sign = 1.0 if i == 0 else -1.0
        j_core, b, coul = cfg[CFG_AXES + 3 * i], cfg[CFG_AXES + 3 * i + 1], cfg[CFG_AXES + 3 * i + 2]
        if st[DET_HAVE_W] > 0.5:
            w_prev = st[DET_PREV_W + i]
            r2 = radius * radius
            j = j_core + mat * (r2 * r2 - core4)
            x2 = w_prev * 2.0
            sgn = -1.0 if x2 < -1.0 else (1.0 if x2 > 1.0 else x2)
            a_pred = (st[DET_PREV_TAU + i] - b * w_prev - coul * sgn + sign * t_hat * radius) / j
            e = (w - w_prev) - dt * a_pred
            st[DET_TQ_B + i] = st[DET_TQ_B + i] + cfg[CFG_KB] * (e - st[DET_TQ_B + i])
            st[DET_TQ_R + i] = lam * st[DET_TQ_R + i] + (e - st[DET_TQ_B + i])
            st[DET_TQ_P + i] = lam * st[DET_TQ_P + i] + dt * abs(a_pred)
            over = abs(st[DET_TQ_R + i]) > D.TORQUE_RESIDUAL_RAD_S + D.TORQUE_RELATIVE * st[DET_TQ_P + i]
            st[DET_TQ_N + i] = st[DET_TQ_N + i] + 1.0 if over else 0.0
            first = _fire(first, 11 + i, st[DET_TQ_N + i] >= D.TORQUE_TICKS)  # TORQUE_U / TORQUE_R
        st[DET_PREV_W + i] = w
        st[DET_PREV_TAU + i] = tau_now
    st[DET_HAVE_W] = 1.0
    return first


def workspace_size(n_inputs: int, G2: np.ndarray, C: np.ndarray) -> int:
    """Length of :func:`predict_into`'s scratch vector: ``xa (2n+1) | q (K·M') | r (M'+1)``."""
    return 2 * n_inputs + 1 + G2.shape[0] + C.shape[1]


@kernel
def predict_into(x: np.ndarray, centre: np.ndarray, G2: np.ndarray, C: np.ndarray, s: np.ndarray,
                 floor: np.ndarray, work: np.ndarray, mean: np.ndarray, var: np.ndarray) -> None:
    """Mean and variance of the stacked models into ``mean (K,)``, ``var (K,)`` (module docstring).

    ``work`` (:func:`workspace_size`) holds ``xa``, ``q`` and ``r`` (reused for each model), so a tick
    allocates nothing; BLAS ``gemv`` writes into it.
    """
    n = x.shape[0]
    K, Mp = C.shape[0], C.shape[2]
    xa = work[: 2 * n + 1]
    q = work[2 * n + 1: 2 * n + 1 + K * Mp]
    r = work[2 * n + 1 + K * Mp: 2 * n + 1 + K * Mp + Mp + 1]
    for j in range(n):
        d = x[j] - centre[j]
        xa[j] = d
        xa[n + j] = d * d
    xa[2 * n] = 1.0
    np.dot(G2, xa, q)
    for i in range(K * Mp):
        q[i] = math.exp(q[i])
    for k in range(K):
        np.dot(C[k], q[k * Mp: (k + 1) * Mp], r)
        mean[k] = r[0]
        acc = 0.0
        for i in range(1, Mp + 1):
            acc += r[i] * r[i]
        v = s[k] - acc
        var[k] = v if (v > floor[k] or v != v) else floor[k]


@kernel
def monitor_step(k: int, vals: np.ndarray, prev: np.ndarray, src: np.ndarray, lag: np.ndarray, x: np.ndarray,
                 work: np.ndarray, centre: np.ndarray, G2: np.ndarray, C: np.ndarray, s: np.ndarray,
                 floor: np.ndarray, mean: np.ndarray, var: np.ndarray, has_model: bool, st: np.ndarray,
                 cfg: np.ndarray, counts_u: float, counts_r: float, transport_a: float, rate_est_n_s: float,
                 has_rate: bool) -> float:
    """``OnlineMonitor.step`` for one session: lagged features → prediction → detector."""
    if has_model:
        if st[DET_HAVE_PREV] == 0.0:
            prev[:] = vals
            st[DET_HAVE_PREV] = 1.0
        for j in range(x.shape[0]):
            x[j] = prev[src[j]] if lag[j] else vals[src[j]]
        predict_into(x, centre, G2, C, s, floor, work, mean, var)
        prev[:] = vals
    return detect(k, st, cfg, vals, counts_u, counts_r, transport_a, rate_est_n_s, has_rate, has_model, mean, var)


class CompiledDetector:
    """The detector's state vector behind the attribute names of :class:`Detector` (read side)."""

    def __init__(self, settings: DetectorSettings, dt_s: float) -> None:
        self.s = settings
        self.dt_s = dt_s
        self.cfg = detector_config(settings, dt_s)
        self.st = detector_state()

    cause = property(lambda self: float(self.st[DET_CAUSE]))
    at_trip_y = property(lambda self: float(self.st[DET_AT_Y]))

    @property
    def residual(self) -> list[float]:
        return [float(v) for v in self.st[DET_RES: DET_RES + 3]]

    @property
    def threshold(self) -> list[float]:
        return [float(v) for v in self.st[DET_TH: DET_TH + 3]]

    @property
    def at_trip_residual(self) -> list[float]:
        return [float(v) for v in self.st[DET_AT_RES: DET_AT_RES + 3]]

    def reset(self) -> None:
        """``Detector.reset``: clear the latch; counters and the drive observer restart."""
        st = self.st
        st[DET_TRIPPED] = st[DET_CAUSE] = 0.0
        st[DET_TRIP_TICK] = -1.0
        st[DET_N_GPR: DET_N_GPR + 3] = 0.0
        st[[DET_N_WEB, DET_N_ENC_U, DET_N_ENC_R, DET_N_FROZEN, DET_N_DRIFT, DET_N_WRONG_U, DET_N_WRONG_R]] = 0.0
        st[DET_TQ_R: DET_TQ_B + 2] = 0.0
        st[DET_HAVE_W] = 0.0

    def isolation(self) -> str:
        r = self.at_trip_residual
        return isolate(int(self.cause), r[0], r[1], r[2], self.at_trip_y, self.s.web_break_tension_n)


class CompiledMonitor:
    """Buffers and constants of :func:`monitor_step` for one session (the worker's monitor).

    ``predictor=None`` runs the rules alone (as ``OnlineMonitor``). The worker passes these buffers
    straight to ``control.compiled.control_and_monitor`` (``CompiledCascade.kernel_args``), whose
    controller half fills the ``vals`` row the monitor reads.
    """

    def __init__(self, predictor: StackedPredictor | None, settings: DetectorSettings, dt_s: float) -> None:
        self.detector = CompiledDetector(settings, dt_s)
        self.predictor = predictor
        self.prev = np.zeros(len(VALUE_NAMES))
        self.mean = np.zeros(3)
        self.var = np.zeros(3)
        if predictor is not None:
            index = {nm: i for i, nm in enumerate(VALUE_NAMES)}
            names = predictor.input_names
            self.src = np.array([index[base_column(nm)] for nm in names], dtype=np.int64)
            self.lag = np.array([nm.endswith(LAG_SUFFIX) for nm in names], dtype=np.bool_)
            self.x = np.zeros(len(names))
            self.arrays: tuple[Any, ...] = predictor.compiled_arrays()
            self.work = np.zeros(workspace_size(len(names), self.arrays[1], self.arrays[2]))
        else:
            self.src = np.zeros(1, dtype=np.int64)
            self.lag = np.zeros(1, dtype=np.bool_)
            self.x = np.zeros(1)
            self.work = np.zeros(3)
            self.arrays = (np.zeros(1), np.zeros((3, 3)), np.zeros((3, 2, 1)), np.zeros(3), np.zeros(3))
        self.has_model = predictor is not None
