"""The detector's scalar fast path and its array path make the same decisions on the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from control_core import params as P
from control_core.monitor.detector import Detector, DetectorSettings
from control_core.ops import ArrayOps, FloatOps


def _streams(rng: np.random.Generator, n: int, ticks: int) -> dict[str, np.ndarray]:
    """Input streams with every rule's trigger somewhere: frozen readings, stopped counts, drops, …"""
    t = np.arange(ticks)[:, None]
    y = 1.0 + 0.05 * rng.standard_normal((ticks, n))
    w_u = 10.0 + 0.005 * rng.standard_normal((ticks, n))
    w_r = 26.0 + 0.005 * rng.standard_normal((ticks, n))
    cu = np.cumsum(np.full((ticks, n), 16.0), axis=0)
    cr = np.cumsum(np.full((ticks, n), 40.0), axis=0)
    for i in range(n):
        k0 = int(rng.integers(400, ticks - 100))
        kind = i % 6
        if kind == 0:
            y[k0:, i] = y[k0, i]  # frozen
        elif kind == 1:
            cu[k0:, i] = cu[k0, i]  # encoder stopped
        elif kind == 2:
            y[k0:, i] = 0.01 * rng.standard_normal(ticks - k0)  # break
        elif kind == 3:
            w_r[k0:, i] = -3.0  # wrong way
        elif kind == 4:
            y[k0:, i] += 0.6  # GPR tension residual
    mean = np.stack([np.ones((ticks, n)), np.full((ticks, n), 10.0), np.full((ticks, n), 26.0)])
    var = np.stack([np.full((ticks, n), 0.003), np.full((ticks, n), 1e-4), np.full((ticks, n), 1e-4)])
    tau_u = 0.05 + 0.01 * rng.standard_normal((ticks, n))
    tau_r = 0.3 + 0.01 * rng.standard_normal((ticks, n))
    d_hat = 0.02 * rng.standard_normal((ticks, n)) + np.where(t > ticks // 2, 0.002 * (t - ticks // 2), 0.0)
    return {"y": y, "w_u": w_u, "w_r": w_r, "cu": cu, "cr": cr, "mean": mean, "var": var, "tau_u": tau_u,
            "tau_r": tau_r, "d_hat": d_hat}


@pytest.mark.parametrize("seed", [0, 1])
def test_scalar_and_array_paths_agree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, ticks = 12, 3000
    st = _streams(rng, n, ticks)
    settings = DetectorSettings(z=3.89, consecutive=2, nominal=P.PlantParams())
    arr = Detector(settings, ArrayOps, zero=np.zeros(n))
    singles = [Detector(settings, FloatOps) for _ in range(n)]
    for k in range(ticks):
        common = {"omega_ref_u": 10.0, "omega_ref_r": 26.0, "tension_ref_n": 1.0, "speed_ref_m_s": 0.8,
                  "transport_a": 1.6}
        arr.step(k, y_n=st["y"][k], counts_u=st["cu"][k], counts_r=st["cr"][k], omega_u=st["w_u"][k],
                 omega_r=st["w_r"][k], rate_est_n_s=st["d_hat"][k], mean=tuple(st["mean"][:, k]),
                 var=tuple(st["var"][:, k]), meas=(st["y"][k], st["w_u"][k], st["w_r"][k]),
                 torque=(st["tau_u"][k], st["tau_r"][k], np.full(n, 0.07), np.full(n, 0.03), st["y"][k]), **common)
        for i, d in enumerate(singles):
            d.step(k, y_n=float(st["y"][k, i]), counts_u=float(st["cu"][k, i]), counts_r=float(st["cr"][k, i]),
                   omega_u=float(st["w_u"][k, i]), omega_r=float(st["w_r"][k, i]),
                   rate_est_n_s=float(st["d_hat"][k, i]), mean=[float(m) for m in st["mean"][:, k, i]],
                   var=[float(v) for v in st["var"][:, k, i]],
                   meas=(float(st["y"][k, i]), float(st["w_u"][k, i]), float(st["w_r"][k, i])),
                   torque=(float(st["tau_u"][k, i]), float(st["tau_r"][k, i]), 0.07, 0.03, float(st["y"][k, i])),
                   **common)
    causes = {int(c) for c in arr.cause}
    assert len(causes) >= 4  # the streams exercised several different first-out causes
    for i, d in enumerate(singles):
        assert d.tripped == arr.tripped[i]
        assert d.cause == arr.cause[i] and d.trip_tick == arr.trip_tick[i], (i, d.cause, arr.cause[i])
        assert d.isolation() == arr.isolation(i)
        assert d.n_drift == arr.n_drift[i] and d.learn_s == pytest.approx(arr.learn_s[i])
