"""The monitor as it runs in the tick: feature assembly → stacked GPR prediction → detector.

Row convention (``control_core.monitor.features``): at tick ``k`` the monitor sees the measurements
of ``k`` (raw load cell, encoder speeds), the references and radii the controller computed in ``k``,
and the torque commands of ``k`` and ``k−1`` (``*_lag1``). It runs after the controller and before
the safety gate, so a trip declared at ``k`` zeroes the torque of ``k``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.monitor.detector import Detector, DetectorSettings
from control_core.monitor.features import LAG_SUFFIX, base_column
from control_core.monitor.predictor import StackedPredictor
from control_core.ops import ArrayOps, Ops


def monitor_values(ctl: Any, y: Any, t_sp: Any, v_sp: Any, tau_u: Any, tau_r: Any) -> dict[str, Any]:
    """The dataset row of this tick from the controller's state (``features.COLUMNS`` + ``tension_est_n``)."""
    return {"tension_meas_n": y, "omega_u_rad_s": ctl.omega_u_meas, "omega_r_rad_s": ctl.omega_r_meas,
            "tension_ref_n": t_sp, "line_speed_ref_m_s": v_sp, "omega_u_ref_rad_s": ctl.omega_ref_u,
            "omega_r_ref_rad_s": ctl.omega_ref_r, "tau_u_n_m": tau_u, "tau_r_n_m": tau_r,
            "radius_u_m": ctl.radius_u, "radius_r_m": ctl.radius_r, "tension_est_n": ctl.tension_est}


class OnlineMonitor:
    """GPR predictions (optional) + detector for one session (``ops=FloatOps``) or a batch."""

    def __init__(self, predictor: StackedPredictor | None, settings: DetectorSettings, ops: Ops,
                 zero: Any = 0.0, dt_s: float = 1e-3) -> None:
        self.predictor = predictor
        self.ops = ops
        self.batched = ops is ArrayOps
        self.detector = Detector(settings, ops, zero, dt_s)
        self.names = predictor.input_names if predictor is not None else ()
        self.bases = tuple(dict.fromkeys(base_column(n) for n in self.names))
        self.prev: dict[str, Any] = {}
        #: (column in x, source key, from the previous tick?) — resolved once, not per tick
        self.plan = tuple((j, base_column(n), n.endswith(LAG_SUFFIX)) for j, n in enumerate(self.names))
        n = len(self.names)
        self.x = np.zeros((len(np.atleast_1d(zero)), n)) if self.batched else np.zeros(n)
        self.mean: Any = None
        self.var: Any = None

    def observe(self, k: int, ctl: Any, y: Any, counts_u: Any, counts_r: Any, t_sp: Any, v_sp: Any,
                tau_u: Any, tau_r: Any, inv_span_m: float) -> Any:
        """``step`` on the controller's state of this tick; returns the latched-trip flag."""
        return self.step(k, monitor_values(ctl, y, t_sp, v_sp, tau_u, tau_r), counts_u=counts_u, counts_r=counts_r,
                         transport_a=abs(v_sp) * inv_span_m, rate_est_n_s=ctl.rate_estimate())

    def step(self, k: int, values: dict[str, Any], *, counts_u: Any, counts_r: Any, transport_a: Any,
             rate_est_n_s: Any) -> Any:
        """Run one tick; ``values`` holds the current dataset columns (see module docstring)."""
        mean: Any = None
        var: Any = None
        meas: Any = None
        if self.predictor is not None:
            if not self.prev:
                self.prev = {b: values[b] for b in self.bases}
            x, prev = self.x, self.prev
            if self.batched:
                for j, key, lagged in self.plan:
                    x[:, j] = prev[key] if lagged else values[key]
                m, s2 = self.predictor.predict_batch(x)
                mean, var = (m[:, 0], m[:, 1], m[:, 2]), (s2[:, 0], s2[:, 1], s2[:, 2])
            else:
                x[:] = [prev[key] if lagged else values[key] for _, key, lagged in self.plan]
                m, s2 = self.predictor.predict(x)
                mean, var = m.tolist(), s2.tolist()
            meas = (values["tension_meas_n"], values["omega_u_rad_s"], values["omega_r_rad_s"])
            self.prev = values  # a fresh dict every tick: last tick's is this tick's lag
        self.mean, self.var = mean, var
        return self.detector.step(
            k, y_n=values["tension_meas_n"], counts_u=counts_u, counts_r=counts_r,
            omega_u=values["omega_u_rad_s"], omega_r=values["omega_r_rad_s"],
            omega_ref_u=values["omega_u_ref_rad_s"], omega_ref_r=values["omega_r_ref_rad_s"],
            tension_ref_n=values["tension_ref_n"], speed_ref_m_s=values["line_speed_ref_m_s"],
            transport_a=transport_a, rate_est_n_s=rate_est_n_s, mean=mean, var=var, meas=meas,
            torque=(values["tau_u_n_m"], values["tau_r_n_m"], values["radius_u_m"], values["radius_r_m"],
                    values["tension_est_n"]) if "tension_est_n" in values else None)
