"""Tick-time GPR predictor: mean and variance of all three monitor models in one call.

Imports numpy only (no scikit-learn, no scipy; plus the project's error types).

One model (:class:`FoldedGP`, raw units, inputs ``x (d,)`` centred ``x' = x − c``)::

    q_m  = exp(G_m·x' + P·(x'∘x') + h_m)        m = 1..M      q_m = k(x, z_m), the kernel value
    μ(x) = b + q·w                                             predictive mean        [target unit]
    σ²(x) = max(s − |H·q|², σ²_floor)                          predictive variance    [target unit²]

For the RBF/ARD kernel ``k(x̃, z) = σ_f²·exp(−½ Σ_j (x̃_j − z_j)²/l_j²)`` on the standardised input
``x̃_j = x'_j/σ_j`` (``c = μ_x``) the expansion ``(x̃−z)² = x̃² − 2x̃z + z²`` gives, per input ``j``::

    G_mj = z_mj / (σ_j·l_j²),   P_j = −1 / (2·σ_j²·l_j²),   h_m = log σ_f² − ½ Σ_j z_mj²/l_j²

— the x-only factor ``exp(−½|x̃/l|²)`` is folded in as the quadratic term ``P``. ``w``, ``H``,
``s`` come from the sparse posterior (:mod:`control_core.monitor.dtc`); ``H`` is the factor of the
variance matrix ``A = HᵀH`` (``qᵀAq = |Hq|²``, see there why factored).

Stacked form (:class:`StackedPredictor`): the raw feature vector ``x (n,)`` holds the union of the
three models' inputs (:attr:`StackedPredictor.input_names`); it is extended once per call to
``x_a = [x − c, (x − c)², 1]  (2n+1,)`` and all three models become one batched product::

    Q = exp(G_s · x_a)            G_s (3, M', 2n+1)   Q (3, M')
    R = C_s · Q                   C_s (3, M'+1, M') = [w_sᵀ; H_s]   R (3, M'+1)
    mean = R[:, 0];   var = max(s − |R[:, 1:]|², floor)

with ``M' = max M_k + 1``: each model's rows are padded (``q = 0``) and one extra constant row
(``q = 1``, weight ``b``) carries the mean offset, so the mean needs no separate add.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from control_core.errors import ConfigError

_PAD_EXPONENT = -1.0e4  # exp(−1e4) == 0.0 exactly: padded rows contribute nothing


@dataclass(frozen=True, eq=False)
class FoldedGP:
    """One model's predictor constants in raw units (equations in the module docstring).

    Shapes: ``centre (d,)``, ``G (M, d)``, ``P (d,)``, ``h (M,)``, ``w (M,)``, ``H (M, M)``;
    ``b``, ``s``, ``var_floor`` scalars. ``inputs`` names the ``d`` raw features in order.
    """

    name: str
    inputs: tuple[str, ...]
    centre: np.ndarray
    G: np.ndarray
    P: np.ndarray
    h: np.ndarray
    w: np.ndarray
    H: np.ndarray
    b: float
    s: float
    var_floor: float

    def kernel_row(self, x: np.ndarray) -> np.ndarray:
        """``q (…, M)`` for raw inputs ``x (…, d)`` — the reference per-model evaluation."""
        xc = np.asarray(x, dtype=np.float64) - self.centre
        return np.asarray(np.exp(xc @ self.G.T + (xc * xc) @ self.P[:, None] + self.h))

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance for ``x (…, d)`` → ``(…,)`` each; allocates, not for the tick."""
        q = self.kernel_row(x)
        hq = q @ self.H.T
        var = self.s - np.sum(hq * hq, axis=-1)
        return self.b + q @ self.w, np.maximum(var, self.var_floor)

    def recentred(self, centre: np.ndarray) -> FoldedGP:
        """The same function expressed in ``x'' = x − centre``; with ``δ = centre − c``::

            G'' = G + 2δ∘P,   h'' = h + G·δ + P·δ²   (P unchanged)
        """
        delta = np.asarray(centre, dtype=np.float64) - self.centre
        return FoldedGP(self.name, self.inputs, np.array(centre, dtype=np.float64),
                        self.G + 2.0 * (delta * self.P)[None, :], self.P.copy(),
                        self.h + self.G @ delta + float(self.P @ (delta * delta)),
                        self.w, self.H, self.b, self.s, self.var_floor)


class StackedPredictor:
    """All three models' mean and variance from one raw feature vector (stacked form above).

    ``predict(x)`` takes ``x (n_inputs,)`` laid out as :attr:`input_names` and returns
    ``(mean (3,), var (3,))`` in each model's target unit (N, rad/s; variance in unit²) — views of
    buffers owned by the predictor, overwritten by the next call (copy them to keep them). No array
    is allocated per call. ``predict_batch(X)`` takes ``X (n_sessions, n_inputs)`` and returns new
    arrays ``(n_sessions, 3)``. Model order: :attr:`model_names` (tension, omega_u, omega_r).
    Not thread-safe (shared buffers): one instance per worker.
    """

    def __init__(self, models: Sequence[FoldedGP], input_names: Sequence[str] | None = None) -> None:
        names = tuple(input_names) if input_names is not None else tuple(
            dict.fromkeys(i for m in models for i in m.inputs))
        index = {n: j for j, n in enumerate(names)}
        missing = sorted({i for m in models for i in m.inputs} - set(index))
        if missing:
            raise ConfigError(f"input_names lacks model inputs {missing}")
        self.input_names: tuple[str, ...] = names
        self.model_names: tuple[str, ...] = tuple(m.name for m in models)
        self.index: dict[str, int] = index
        n, K = len(names), len(models)
        # common centre per raw input: that of the first model using it (others re-centred exactly)
        centre = np.zeros(n)
        seen = np.zeros(n, dtype=bool)
        for m in models:
            for k, name in enumerate(m.inputs):
                if not seen[index[name]]:
                    centre[index[name]], seen[index[name]] = m.centre[k], True
        Mp = max(m.G.shape[0] for m in models) + 1
        G = np.zeros((K, Mp, 2 * n + 1))
        G[:, :, -1] = _PAD_EXPONENT
        C = np.zeros((K, Mp + 1, Mp))
        s = np.empty(K)
        floor = np.empty(K)
        for k, m in enumerate(models):
            cols = np.array([index[i] for i in m.inputs], dtype=np.int64)
            r = m.recentred(centre[cols])
            M = r.G.shape[0]
            G[k, :M, cols] = r.G.T
            G[k, :M, n + cols] = r.P[:, None]
            G[k, :M, -1] = r.h
            G[k, Mp - 1, -1] = 0.0  # constant slot: q = 1
            C[k, 0, :M] = r.w
            C[k, 0, Mp - 1] = r.b
            C[k, 1: M + 1, :M] = r.H
            s[k], floor[k] = r.s, r.var_floor
        self.n_inputs, self.n_models, self._Mp = n, K, Mp
        self._centre, self._G, self._C, self._s, self._floor = centre, G, C, s, floor
        self._G2 = np.ascontiguousarray(G.reshape(K * Mp, 2 * n + 1))
        self._Ct = np.ascontiguousarray(C.transpose(0, 2, 1))  # (K, Mp, Mp+1) for the batched path
        # tick buffers
        self._xa = np.zeros(2 * n + 1)
        self._xa[-1] = 1.0
        self._xl, self._xq = self._xa[:n], self._xa[n: 2 * n]
        self._Q = np.empty((K, Mp))
        self._Qcol = self._Q[:, :, None]
        self._R = np.empty((K, Mp + 1, 1))
        self._RH = self._R[:, 1:, :]
        self._RHt = self._RH.transpose(0, 2, 1)
        self._qaq = np.empty((K, 1, 1))
        self._qaq_flat = self._qaq.reshape(K)
        self._mean = self._R[:, 0, 0]
        self._var = np.empty(K)

    def compiled_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(centre (n,), G₂ (K·M', 2n+1), C (K, M'+1, M'), s (K,), floor (K,))`` for the compiled tick
        (``control_core.monitor.compiled.predict_into``), C-contiguous."""
        return (np.ascontiguousarray(self._centre), self._G2, np.ascontiguousarray(self._C),
                np.ascontiguousarray(self._s), np.ascontiguousarray(self._floor))

    def pack(self, values: dict[str, float]) -> np.ndarray:
        """A raw feature vector ``(n_inputs,)`` from a name → value mapping (setup / tests, not the tick)."""
        missing = [n for n in self.input_names if n not in values]
        if missing:
            raise ConfigError(f"missing predictor inputs {missing}")
        return np.array([values[n] for n in self.input_names], dtype=np.float64)

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x (n_inputs,)`` → ``(mean (3,), var (3,))`` views of internal buffers (see class doc)."""
        np.subtract(x, self._centre, out=self._xl)           # x' = x − c
        np.square(self._xl, out=self._xq)                    # x'∘x'
        np.matmul(self._G, self._xa, out=self._Q)            # G_s · x_a
        np.exp(self._Q, out=self._Q)                         # Q = k(x, z)
        np.matmul(self._C, self._Qcol, out=self._R)          # [w·q; H·q]
        np.matmul(self._RHt, self._RH, out=self._qaq)        # |H·q|² = qᵀ·A·q
        np.subtract(self._s, self._qaq_flat, out=self._var)  # s − |Hq|²
        np.maximum(self._var, self._floor, out=self._var)
        return self._mean, self._var

    def predict_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``X (n_sessions, n_inputs)`` → ``(mean, var)``, each ``(n_sessions, 3)``, new arrays."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_inputs:
            raise ConfigError(f"X must have shape (n_sessions, {self.n_inputs}), got {X.shape}")
        S, n, K, Mp = X.shape[0], self.n_inputs, self.n_models, self._Mp
        xa = np.empty((S, 2 * n + 1))
        np.subtract(X, self._centre, out=xa[:, :n])
        np.square(xa[:, :n], out=xa[:, n: 2 * n])
        xa[:, -1] = 1.0
        Q = np.exp(xa @ self._G2.T).reshape(S, K, Mp).transpose(1, 0, 2)  # (K, S, Mp)
        R = np.matmul(Q, self._Ct)                                          # (K, S, Mp+1)
        RH = R[:, :, 1:]
        qaq = np.einsum("ksm,ksm->ks", RH, RH)
        var = np.maximum(self._s[:, None] - qaq, self._floor[:, None])
        return np.ascontiguousarray(R[:, :, 0].T), np.ascontiguousarray(var.T)
