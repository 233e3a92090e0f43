"""The detectors a plant would otherwise use, run offline over recorded telemetry for comparison.

* ``ThresholdDetector`` — fixed switches: tension-drop/rise ``|T − T_ref| > 0.5 N`` and speed-error
  ``|ω_u − ω_u,ref| > 7 rad/s``, ``|ω_r − ω_r,ref| > 10 rad/s`` (the thresholds the paper's experiments
  quote), for ``N`` consecutive samples.
* ``PcaDetector`` — classic multivariate statistical process monitoring: standardise the measurements
  and references ``x`` (``PCA_COLUMNS``), project on the ``k`` principal components that explain
  ``PCA_VARIANCE`` of the healthy variance (scikit-learn's PCA at fit time, plain numpy at run time)::

      T² = Σ_j t_j²/λ_j,   SPE = ‖x − P·Pᵀ·x‖²

  with limits at the healthy ``PCA_QUANTILE`` quantile; a fault when either exceeds its limit for
  ``N`` samples; isolation by the largest contribution to SPE.

They are not part of the product's tick: ``r2r evaluate --detector threshold|pca`` runs the sessions
with nothing tripping and feeds each chunk of telemetry columns (arrays ``(sessions, ticks)``) to
:meth:`feed`, which finds each session's first trip. Only the first trip of a session counts, and
before it the line runs exactly as it would have with the detector gating the torque, so this is the
same measurement as running the detector in the loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

ARM_AFTER_TICKS = 300
PCA_COLUMNS = ("tension_meas_n", "omega_u_rad_s", "omega_r_rad_s", "tension_ref_n", "omega_u_ref_rad_s",
               "omega_r_ref_rad_s", "tau_u_n_m", "tau_r_n_m", "radius_u_m", "radius_r_m")
PCA_VARIANCE = 0.95
PCA_QUANTILE = 0.9999

Columns = Mapping[str, np.ndarray]
"""Telemetry columns of a chunk, each ``(sessions, ticks)``."""


def _run_lengths(over: np.ndarray, carry: np.ndarray) -> np.ndarray:
    """Consecutive-``True`` counts along the last axis, continuing ``carry`` (the counts at the end of
    the previous chunk): ``c[k] = (c[k−1] + 1)·over[k]``."""
    idx = np.arange(over.shape[-1])
    last_false = np.maximum.accumulate(np.where(over, -1, idx), axis=-1)
    return np.where(last_false >= 0, idx - last_false, carry[..., None] + idx + 1)


class _Latch:
    """First trip per session: tick, channel (1 tension, 2 ω_u, 3 ω_r) and the sign of its residual."""

    def __init__(self, n: int, consecutive: int) -> None:
        self.trip_tick = np.full(n, -1)
        self.channel = np.zeros(n, dtype=int)
        self.sign = np.zeros(n)
        self.consecutive = consecutive

    def _latch(self, k0: int, fired: np.ndarray, channel: np.ndarray, sign: np.ndarray) -> None:
        """``fired``, ``channel``, ``sign``: ``(sessions, ticks)`` of this chunk."""
        fired = fired & (k0 + np.arange(fired.shape[1]) >= ARM_AFTER_TICKS)
        for i in np.flatnonzero((self.trip_tick < 0) & fired.any(axis=1)):
            k = int(np.argmax(fired[i]))
            self.trip_tick[i], self.channel[i], self.sign[i] = k0 + k, channel[i, k], sign[i, k]

    def isolation(self, i: int) -> str:
        c = int(self.channel[i])
        if c == 1:
            return "yarn_break" if self.sign[i] < 0 else "unwinder_power_loss"
        if c == 2:
            return "unwinder_power_loss"
        if c == 3:
            return "rewinder_power_loss"
        return "none"

    def cause(self, i: int) -> str:
        return f"channel_{int(self.channel[i])}"


class ThresholdDetector(_Latch):
    LIMITS = (0.5, 7.0, 10.0)

    def __init__(self, n: int, consecutive: int) -> None:
        super().__init__(n, consecutive)
        self.count = np.zeros((3, n))

    def feed(self, k0: int, c: Columns) -> None:
        e = np.stack([c["tension_meas_n"] - c["tension_ref_n"], c["omega_u_rad_s"] - c["omega_u_ref_rad_s"],
                      c["omega_r_rad_s"] - c["omega_r_ref_rad_s"]])          # (3, n, m)
        run = _run_lengths(np.abs(e) > np.array(self.LIMITS)[:, None, None], self.count)
        self.count = run[..., -1].astype(float)
        fired_ch = run >= self.consecutive
        channel = np.argmax(fired_ch, axis=0) + 1
        sign = np.sign(np.take_along_axis(e, (channel - 1)[None], axis=0)[0])
        self._latch(k0, np.asarray(fired_ch.any(axis=0)), channel, sign)


@dataclass(frozen=True)
class PcaModel:
    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray  # (k, d)
    eigenvalues: np.ndarray  # (k,)
    t2_limit: float
    spe_limit: float


def fit_pca(ds: Mapping[str, np.ndarray]) -> PcaModel:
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


class PcaDetector(_Latch):
    def __init__(self, model: PcaModel, n: int, consecutive: int) -> None:
        super().__init__(n, consecutive)
        self.m = model
        self.count = np.zeros(n)

    def feed(self, k0: int, c: Columns) -> None:
        m = self.m
        Z = (np.stack([c[name] for name in PCA_COLUMNS], axis=-1) - m.mean) / m.scale    # (n, ticks, d)
        T = Z @ m.components.T
        t2 = np.sum(T**2 / m.eigenvalues, axis=-1)
        R = Z - T @ m.components
        spe = np.sum(R**2, axis=-1)
        run = _run_lengths((t2 > m.t2_limit) | (spe > m.spe_limit), self.count)
        self.count = run[:, -1].astype(float)
        channel = np.argmax(np.abs(R[..., :3]), axis=-1) + 1
        sign = np.sign(np.take_along_axis(R, (channel - 1)[..., None], axis=-1)[..., 0])
        self._latch(k0, run >= self.consecutive, channel, sign)
