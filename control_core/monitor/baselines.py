"""The detectors a plant would otherwise use, on the same interface as ``OnlineMonitor``.

* ``ThresholdMonitor`` — fixed switches: tension-drop/rise ``|T − T_ref| > 0.5 N`` and speed-error
  ``|ω_u − ω_u,ref| > 7 rad/s``, ``|ω_r − ω_r,ref| > 10 rad/s`` (the thresholds the paper's experiments
  quote), for ``N`` consecutive samples.
* ``PcaMonitor`` — classic multivariate statistical process monitoring: standardise the measurements
  and references ``x`` (``PCA_COLUMNS``), project on the ``k`` principal components that explain
  ``PCA_VARIANCE`` of the healthy variance (scikit-learn's PCA at fit time, plain numpy at run time)::

      T² = Σ_j t_j²/λ_j,   SPE = ‖x − P·Pᵀ·x‖²

  with limits at the healthy ``PCA_QUANTILE`` quantile; a fault when either exceeds its limit for
  ``N`` samples; isolation by the largest contribution to SPE (or T²).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

ARM_AFTER_TICKS = 300
PCA_COLUMNS = ("tension_meas_n", "omega_u_rad_s", "omega_r_rad_s", "tension_ref_n", "omega_u_ref_rad_s",
               "omega_r_ref_rad_s", "tau_u_n_m", "tau_r_n_m", "radius_u_m", "radius_r_m")
PCA_VARIANCE = 0.95
PCA_QUANTILE = 0.9999


class _Latch:
    def __init__(self, n: int) -> None:
        self.tripped = np.zeros(n)
        self.channel = np.zeros(n, dtype=int)  # 1 tension, 2 ω_u, 3 ω_r
        self.sign = np.zeros(n)

    def latch(self, k: int, fired: np.ndarray, channel: np.ndarray, sign: np.ndarray) -> np.ndarray:
        fresh = (self.tripped == 0) & fired & (k >= ARM_AFTER_TICKS)
        self.channel[fresh] = channel[fresh]
        self.sign[fresh] = sign[fresh]
        self.tripped[fresh] = 1.0
        return self.tripped

    def isolation(self, i: int) -> str:
        c = int(self.channel[i])
        if c == 1:
            return "yarn_break" if self.sign[i] < 0 else "unwinder_power_loss"
        if c == 2:
            return "unwinder_power_loss"
        if c == 3:
            return "rewinder_power_loss"
        return "none"


class ThresholdMonitor(_Latch):
    LIMITS = (0.5, 7.0, 10.0)

    def __init__(self, n: int, consecutive: int) -> None:
        super().__init__(n)
        self.count = np.zeros((3, n))
        self.consecutive = consecutive
        self.detector = self

    def step(self, k: int, values: dict[str, Any], **_: Any) -> np.ndarray:
        e = np.array([values["tension_meas_n"] - values["tension_ref_n"],
                      values["omega_u_rad_s"] - values["omega_u_ref_rad_s"],
                      values["omega_r_rad_s"] - values["omega_r_ref_rad_s"]])
        over = np.abs(e) > np.array(self.LIMITS)[:, None]
        self.count = (self.count + 1) * over
        fired_ch = self.count >= self.consecutive
        fired = np.asarray(fired_ch.any(axis=0))
        channel = np.argmax(fired_ch, axis=0) + 1
        sign = np.sign(e[channel - 1, np.arange(e.shape[1])])
        return self.latch(k, fired, channel, sign)


@dataclass(frozen=True)
class PcaModel:
    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray  # (k, d)
    eigenvalues: np.ndarray  # (k,)
    t2_limit: float
    spe_limit: float


def fit_pca(ds: dict[str, np.ndarray]) -> PcaModel:
    """PCA on the healthy dataset with empirical ``PCA_QUANTILE`` limits for T² and SPE."""
    from sklearn.decomposition import PCA

    X = np.column_stack([ds[c] for c in PCA_COLUMNS])
    mean, scale = X.mean(axis=0), X.std(axis=0) + 1e-12
    Z = (X - mean) / scale
    pca = PCA(n_components=PCA_VARIANCE, svd_solver="full").fit(Z)
    P_ = pca.components_
    lam = pca.explained_variance_
    T = Z @ P_.T
    t2 = np.sum(T**2 / lam, axis=1)
    spe = np.sum((Z - T @ P_) ** 2, axis=1)
    return PcaModel(mean, scale, P_, lam, float(np.quantile(t2, PCA_QUANTILE)), float(np.quantile(spe, PCA_QUANTILE)))


class PcaMonitor(_Latch):
    def __init__(self, model: PcaModel, n: int, consecutive: int) -> None:
        super().__init__(n)
        self.m = model
        self.count = np.zeros(n)
        self.consecutive = consecutive
        self.detector = self

    def step(self, k: int, values: dict[str, Any], **_: Any) -> np.ndarray:
        m = self.m
        X = np.column_stack([np.broadcast_to(values[c], self.count.shape) for c in PCA_COLUMNS])
        Z = (X - m.mean) / m.scale
        T = Z @ m.components.T
        t2 = np.sum(T**2 / m.eigenvalues, axis=1)
        R = Z - T @ m.components
        spe = np.sum(R**2, axis=1)
        over = (t2 > m.t2_limit) | (spe > m.spe_limit)
        self.count = (self.count + 1) * over
        contrib = np.abs(R[:, :3])
        channel = np.argmax(contrib, axis=1) + 1
        sign = np.sign(R[np.arange(len(channel)), channel - 1])
        return self.latch(k, self.count >= self.consecutive, channel, sign)
