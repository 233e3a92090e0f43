"""The monitor as it runs in the tick: this tick's dataset row → lagged features → stacked GPR
prediction → detector, one kernel over a ``MONITOR`` record.

Row convention (``control_core.monitor.features``): at tick ``k`` the monitor sees the measurements
of ``k`` (raw load cell, the measured encoder speeds), the references and radii the controller
computed in ``k``, and the torque commands of ``k`` and ``k−1`` (``*_lag1``). It runs after the
controller and before the safety gate, so a trip declared at ``k`` zeroes the torque of ``k``.

Layouts (the ``MONITOR`` record)::

    vals  (12,)  this tick's row, VALUE_NAMES order                 [N, rad/s, m/s, N·m, m]
    prev  (12,)  last tick's (the ``*_lag1`` inputs)
    x     (n,)   the predictor's raw feature vector: x_j = (prev if lag_j else vals)[src_j]

and the model itself is the flat buffer of :meth:`StackedPredictor.buffer` (``layout`` inside the
record says where its parts are), passed to the kernel beside the record.
"""

from __future__ import annotations

import numpy as np

from control_core.errors import ConfigError
from control_core.jit import Record, kernel
from control_core.monitor.detector import detect
from control_core.monitor.features import COLUMNS, LAG_SUFFIX, base_column
from control_core.monitor.predictor import MAX_INPUTS, MODEL_LAYOUT, WORK_SIZE, StackedPredictor, predict_into

VALUE_NAMES: tuple[str, ...] = (*COLUMNS[1:], "tension_est_n")
"""The ``vals`` vector: the dataset columns of a tick without ``t_s`` (``features.COLUMNS``), then the
tension estimate (the torque rule's ``T̂``)."""
N_VALUES = len(VALUE_NAMES)

MONITOR = np.dtype(
    [("layout", MODEL_LAYOUT), ("has_model", np.int64), ("have_prev", np.int64), ("n_in", np.int64)]
    + [(n, np.float64, (N_VALUES,)) for n in ("vals", "prev")]
    + [("x", np.float64, (MAX_INPUTS,)), ("src", np.int64, (MAX_INPUTS,)), ("lag", np.int64, (MAX_INPUTS,)),
       ("pred_mean", np.float64, (3,)), ("pred_var", np.float64, (3,)), ("work", np.float64, (WORK_SIZE,))], align=True)


def init_monitor(mon: Record, predictor: StackedPredictor | None) -> np.ndarray:
    """Fill a ``MONITOR`` record for ``predictor`` (``None``: the rules alone) and return the model
    buffer the kernel reads (a one-element dummy without a model)."""
    for name in ("has_model", "have_prev", "n_in", "vals", "prev", "x", "src", "lag", "pred_mean", "pred_var"):
        mon[name] = 0
    if predictor is None:
        return np.zeros(1)
    predictor.check_fits_tick()
    index = {nm: i for i, nm in enumerate(VALUE_NAMES)}
    unknown = [nm for nm in predictor.input_names if base_column(nm) not in index]
    if unknown:
        raise ConfigError(f"the model reads inputs the tick does not have: {unknown}")
    n = predictor.n_inputs
    mon["layout"] = predictor.layout[0]
    mon["has_model"], mon["n_in"] = 1, n
    mon["src"][:n] = [index[base_column(nm)] for nm in predictor.input_names]
    mon["lag"][:n] = [int(nm.endswith(LAG_SUFFIX)) for nm in predictor.input_names]
    return predictor.buffer()


@kernel
def monitor_step(k: int, mon: Record, det: Record, dcfg: Record, buf: np.ndarray, y_n: float, counts_u: float,
                 counts_r: float, omega_u: float, omega_r: float, t_ref: float, v_ref: float, omega_ref_u: float,
                 omega_ref_r: float, tau_u: float, tau_r: float, r_u: float, r_r: float, t_hat: float,
                 transport_a: float, rate_est_n_s: float, has_rate: bool) -> float:
    """One monitor tick on this tick's row (module docstring); returns the latched-trip flag."""
    v = mon.vals
    v[0], v[1], v[2], v[3], v[4], v[5] = y_n, omega_u, omega_r, t_ref, v_ref, omega_ref_u
    v[6], v[7], v[8], v[9], v[10], v[11] = omega_ref_r, tau_u, tau_r, r_u, r_r, t_hat
    has_model = mon.has_model > 0
    if has_model:
        if mon.have_prev == 0:
            mon.prev[:] = v
            mon.have_prev = 1
        n = mon.n_in
        for j in range(n):
            mon.x[j] = mon.prev[mon.src[j]] if mon.lag[j] else v[mon.src[j]]
        predict_into(buf, mon.layout, mon.x[:n], mon.work, mon.pred_mean, mon.pred_var)
        mon.prev[:] = v
    return detect(k, det, dcfg, y_n, counts_u, counts_r, omega_u, omega_r, omega_ref_u, omega_ref_r, t_ref, v_ref,
                  transport_a, rate_est_n_s, has_rate, tau_u, tau_r, r_u, r_r, t_hat, has_model, mon.pred_mean,
                  mon.pred_var)
