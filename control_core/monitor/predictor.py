"""Tick-time GPR predictor: mean and variance of all three monitor models in one call.

Imports numpy and numba only (no scikit-learn, no scipy; plus the project's error types).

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

The kernel :func:`predict_into` evaluates it (two BLAS ``gemv`` calls a model into a scratch vector,
nothing allocated); the stacked constants live in one flat ``float64`` buffer
(:meth:`StackedPredictor.buffer`, offsets in a ``MODEL_LAYOUT`` record), so the tick kernel takes the
whole model as one array. :meth:`StackedPredictor.predict` (one input) and
:meth:`StackedPredictor.predict_rows` (many, ``prange``) call the same kernel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import prange

from control_core.errors import ConfigError
from control_core.jit import Record, batch_kernel, kernel, records

MAX_INPUTS = 32
"""Raw feature vector length the tick's records hold (the 11 columns and their lags fit)."""
MAX_STACKED_ROWS = 402
"""``M'`` the tick's scratch holds: models of up to 401 inducing points."""
WORK_SIZE = 2 * MAX_INPUTS + 1 + 3 * MAX_STACKED_ROWS + MAX_STACKED_ROWS + 1
"""Scratch of :func:`predict_into`: ``x_a (2n+1) | q (K·M') | r (M'+1)``."""

MODEL_LAYOUT = np.dtype([(n, np.int64) for n in ("n_in", "n_models", "rows", "o_centre", "o_G2", "o_C", "o_s",
                                                 "o_floor")], align=True)
"""Where the stacked constants sit in the flat model buffer (``rows`` = ``M'``; offsets in elements)."""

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

    Inputs: ``x (n_inputs,)`` laid out as :attr:`input_names`; outputs ``(mean (K,), var (K,))`` in each
    model's target unit (N, rad/s; variance in unit²). Model order: :attr:`model_names` (tension,
    omega_u, omega_r). Built once per model load; the arrays are read-only afterwards.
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
        self.n_inputs, self.n_models, self.rows = n, K, Mp
        parts = {"centre": centre, "G2": G.reshape(K * Mp, 2 * n + 1), "C": C, "s": s, "floor": floor}
        self.layout = records(MODEL_LAYOUT)
        lay = self.layout[0]
        lay["n_in"], lay["n_models"], lay["rows"] = n, K, Mp
        offset = 0
        for key, arr in parts.items():
            lay[f"o_{key}"] = offset
            offset += arr.size
        self._buffer = np.concatenate([a.ravel() for a in parts.values()])
        self._buffer.flags.writeable = False
        self._work = np.zeros(2 * n + 1 + K * Mp + Mp + 1)
        self._mean, self._var = np.zeros(K), np.zeros(K)

    def buffer(self) -> np.ndarray:
        """The flat, read-only model buffer (layout: :attr:`layout`)."""
        return self._buffer

    def check_fits_tick(self) -> None:
        """Refuse (``ConfigError``) a model the tick's fixed-size records cannot hold."""
        if self.n_inputs > MAX_INPUTS:
            raise ConfigError(f"the model has {self.n_inputs} raw inputs; the tick holds at most {MAX_INPUTS}")
        if self.rows > MAX_STACKED_ROWS:
            raise ConfigError(f"the model has {self.rows - 1} inducing points; the tick holds at most "
                              f"{MAX_STACKED_ROWS - 1}")
        if self.n_models != 3:
            raise ConfigError(f"the tick needs 3 models (tension, omega_u, omega_r), this one has {self.n_models}")

    def pack(self, values: dict[str, float]) -> np.ndarray:
        """A raw feature vector ``(n_inputs,)`` from a name → value mapping (setup / tests, not the tick)."""
        missing = [n for n in self.input_names if n not in values]
        if missing:
            raise ConfigError(f"missing predictor inputs {missing}")
        return np.array([values[n] for n in self.input_names], dtype=np.float64)

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x (n_inputs,)`` → ``(mean (K,), var (K,))`` through :func:`predict_into` (views of buffers that
        the next call overwrites)."""
        predict_into(self._buffer, self.layout[0], np.ascontiguousarray(x, dtype=np.float64), self._work,
                     self._mean, self._var)
        return self._mean, self._var

    def predict_rows(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``X (n_rows, n_inputs)`` → ``(mean, var)``, each ``(n_rows, K)`` (the same kernel, rows in parallel)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_inputs:
            raise ConfigError(f"X must have shape (n_rows, {self.n_inputs}), got {X.shape}")
        mean, var = np.empty((X.shape[0], self.n_models)), np.empty((X.shape[0], self.n_models))
        _predict_rows(self._buffer, self.layout, X, mean, var, self._work.size)
        return mean, var


@kernel
def predict_into(buf: np.ndarray, lay: Record, x: np.ndarray, work: np.ndarray, mean: np.ndarray,
                 var: np.ndarray) -> None:
    """Mean and variance of the stacked models (module docstring) into ``mean (K,)``, ``var (K,)``.

    ``buf`` holds ``centre (n) | G₂ (K·M', 2n+1) | C (K, M'+1, M') | s (K) | floor (K)`` at the offsets
    of ``lay``; ``work`` (≥ ``2n+1 + K·M' + M'+1``) holds ``x_a``, ``q`` and ``r`` (reused per model), so
    nothing is allocated; BLAS ``gemv`` writes into it.
    """
    n, K, Mp = lay.n_in, lay.n_models, lay.rows
    centre = buf[lay.o_centre: lay.o_centre + n]
    G2 = buf[lay.o_G2: lay.o_G2 + K * Mp * (2 * n + 1)].reshape((K * Mp, 2 * n + 1))
    s = buf[lay.o_s: lay.o_s + K]
    floor = buf[lay.o_floor: lay.o_floor + K]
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
    size_c = (Mp + 1) * Mp
    for k in range(K):
        Ck = buf[lay.o_C + k * size_c: lay.o_C + (k + 1) * size_c].reshape((Mp + 1, Mp))
        np.dot(Ck, q[k * Mp: (k + 1) * Mp], r)
        mean[k] = r[0]
        acc = 0.0
        for i in range(1, Mp + 1):
            acc += r[i] * r[i]
        v = s[k] - acc
        var[k] = v if (v > floor[k] or v != v) else floor[k]


@batch_kernel
def _predict_rows(buf: np.ndarray, lay: np.ndarray, X: np.ndarray, mean: np.ndarray, var: np.ndarray,
                  work_size: int) -> None:
    for i in prange(X.shape[0]):
        work = np.empty(work_size)
        predict_into(buf, lay[0], X[i], work, mean[i], var[i])
