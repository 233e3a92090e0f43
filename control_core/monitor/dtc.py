"""Sparse (DTC / SGPR) GP posterior over all training rows, and its fold into tick constants.

Model (standardised units: inputs ``x̃ = (x − μ_x)/σ_x``, target ``ỹ = (y − μ_y)/σ_y``)::

    k(x, x') = σ_f²·exp(−½ Σ_j (x_j − x'_j)²/l_j²),     ỹ = f(x) + ε,   ε ~ N(0, σ_n²)

Exact GP regression on N ≈ 900,000 rows is O(N³) — impossible. With M ≪ N inducing inputs
``Z (M, d)`` the DTC (deterministic training conditional; Quiñonero-Candela & Rasmussen 2005; its
predictive equals Titsias' 2009 SGPR) replaces the prior covariance of the training values by
the Nyström approximation ``Q_ff = K_fu·K_uu⁻¹·K_uf``. Its posterior, conditioned on **all N
rows**, is exact for that approximate GP and costs O(N·M²)::

    Σ    = (K_uu + σ_n⁻²·K_uf·K_fu)⁻¹
    μ(x) = σ_n⁻²·k_xu·Σ·K_uf·ỹ
    σ²(x) = k_xx − k_xu·K_uu⁻¹·k_ux + k_xu·Σ·k_ux + σ_n²     (predictive, *including* the noise)

Forming ``K_uf·K_fu`` directly is numerically fragile (its condition number grows with N); the
stable route (as GPflow's SGPR) whitens with ``L_u = chol(K_uu + εI)``::

    V = L_u⁻¹·K_uf  (M, N)            accumulated in row chunks: VVᵀ += V_c·V_cᵀ,  Vy += V_c·ỹ_c
    B = I + σ_n⁻²·V·Vᵀ = U·diag(λ)·Uᵀ          (symmetric eigendecomposition, λ ≥ 1)
    w = σ_n⁻²·L_u⁻ᵀ·B⁻¹·(V·ỹ)                  μ(x) = k_xu·w
    A = L_u⁻ᵀ·(I − B⁻¹)·L_u⁻¹ = HᵀH             σ²(x) = (σ_f² + σ_n²) − k_xu·A·k_ux
    H = diag(√(1 − 1/λ))·Uᵀ·L_u⁻¹                       = (σ_f² + σ_n²) − |H·k_ux|²

so no N×N or N×M matrix is ever held. ``V`` uses the explicit triangular inverse ``L_u⁻¹`` (one
GEMM per chunk; it agrees with a triangular solve to ~1e-14 here and is 2–3× faster). ``A`` is kept
factored as ``H``: ``k·A·k`` as a quadratic form sums terms far larger than its value when ``K_uu``
is ill-conditioned; ``|H·k|²`` is a sum of squares and loses only the square root of those digits.

The hyperparameters ``(σ_f², l, σ_n²)`` come from the exact fit on a subset
(:mod:`control_core.monitor.train`); the DTC does not re-estimate them. What DTC does *not*
represent is the Nyström error ``k_xx − Q_xx`` of the training rows: where ``M`` is too small for
the function's detail the mean is smoother than the exact GP's and the band can be too narrow —
which is why the calibration of the band is measured on held-out sessions, not assumed.
With ``Z = X`` (M = N) DTC *is* the exact GP (tested).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from control_core.errors import ExperimentError
from control_core.monitor.predictor import FoldedGP


@dataclass(frozen=True, eq=False)
class RBFHyper:
    """Kernel hyperparameters in standardised units: ``σ_f²``, ``l (d,)``, ``σ_n²`` (dimensionless)."""

    constant: float
    length_scales: np.ndarray
    noise: float


@dataclass(frozen=True, eq=False)
class DTCPosterior:
    """Standardised-unit posterior: ``μ̃ = k_xu·w``, ``σ̃² = s − |H·k_ux|²``; ``Z (M, d)``, ``H (M, M)``."""

    Z: np.ndarray
    w: np.ndarray
    H: np.ndarray
    s: float
    n_rows: int


def rbf_kernel(X1: np.ndarray, X2: np.ndarray, hyper: RBFHyper) -> np.ndarray:
    """``K (n1, n2)``: ``σ_f²·exp(−½|(x−x')/l|²)`` via ``|a|² + |b|² − 2a·b`` on ``x/l``."""
    a = X1 / hyper.length_scales
    b = X2 / hyper.length_scales
    d2 = np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :] - 2.0 * (a @ b.T)
    np.maximum(d2, 0.0, out=d2)
    return np.asarray(hyper.constant * np.exp(-0.5 * d2))


def dtc_posterior(X: np.ndarray, y: np.ndarray, Z: np.ndarray, hyper: RBFHyper, *,
                  chunk_rows: int = 32_768, jitter: float = 1e-8,
                  progress: Callable[[float], None] | None = None) -> DTCPosterior:
    """DTC posterior of ``ỹ (N,)`` on ``X (N, d)`` with inducing inputs ``Z (M, d)`` (module docstring).

    ``jitter`` is relative to ``σ_f²`` (``K_uu + jitter·σ_f²·I``). ``progress(fraction)`` after each chunk.
    """
    N, M = X.shape[0], Z.shape[0]
    Kuu = rbf_kernel(Z, Z, hyper)
    Kuu[np.diag_indices(M)] += jitter * hyper.constant
    try:
        Lu = cholesky(Kuu, lower=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise ExperimentError(f"K_uu of {M} inducing points is not positive definite; "
                              "use fewer inducing points or a larger jitter") from exc
    Lu_inv = solve_triangular(Lu, np.eye(M), lower=True, check_finite=False)
    # K_uf chunk as one product: log k(z, x) = [z/l², 1, h_z]·[x, −½|x/l|², 1], h_z = log σ_f² − ½|z/l|²
    il2 = 1.0 / hyper.length_scales ** 2
    Za = np.column_stack([Z * il2, np.ones(M), math.log(hyper.constant) - 0.5 * np.einsum("mj,mj->m", Z, Z * il2)])
    VVt = np.zeros((M, M))
    Vy = np.zeros(M)
    for lo in range(0, N, chunk_rows):
        Xc = X[lo: lo + chunk_rows]
        Xa = np.column_stack([Xc, -0.5 * np.einsum("ij,ij->i", Xc, Xc * il2), np.ones(Xc.shape[0])])
        Kc = Za @ Xa.T
        np.minimum(Kc, math.log(hyper.constant), out=Kc)   # exact value ≤ log σ_f²; clip rounding
        np.exp(Kc, out=Kc)                                  # K_uc (M, n_c)
        V = Lu_inv @ Kc                                     # V_c = L_u⁻¹·K_uc
        VVt += V @ V.T                                      # Σ_c V_c·V_cᵀ
        Vy += V @ y[lo: lo + chunk_rows]
        if progress is not None:
            progress(min(1.0, (lo + chunk_rows) / N))
    B = np.eye(M) + VVt / hyper.noise               # B = I + σ⁻²·V·Vᵀ  (eigenvalues λ ≥ 1)
    lam, U = np.linalg.eigh(0.5 * (B + B.T))        # B = U·diag(λ)·Uᵀ
    if lam[0] <= 0.0:
        raise ExperimentError(f"B = I + V·Vᵀ/σ² is not positive definite (λ_min = {lam[0]:.3g})")
    w = Lu_inv.T @ (U @ ((U.T @ Vy) / lam)) / hyper.noise               # σ⁻²·L_u⁻ᵀ·B⁻¹·V·ỹ
    # A = L_u⁻ᵀ·(I − B⁻¹)·L_u⁻¹ = HᵀH with H = diag(√(1 − 1/λ))·Uᵀ·L_u⁻¹: the tick evaluates
    # qᵀAq as |H·q|², a sum of squares, instead of a quadratic form that cancels internally.
    H = np.sqrt(np.clip(1.0 - 1.0 / lam, 0.0, None))[:, None] * (U.T @ Lu_inv)
    return DTCPosterior(Z=Z.copy(), w=w, H=H, s=hyper.constant + hyper.noise, n_rows=N)


def dtc_predict(post: DTCPosterior, hyper: RBFHyper, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Standardised ``(μ̃ (n,), σ̃² (n,))`` at ``X (n, d)`` — direct kernel evaluation (reference)."""
    Kx = rbf_kernel(X, post.Z, hyper)
    HK = Kx @ post.H.T
    return Kx @ post.w, post.s - np.sum(HK * HK, axis=1)


def fold(name: str, inputs: tuple[str, ...], post: DTCPosterior, hyper: RBFHyper, x_mean: np.ndarray,
         x_scale: np.ndarray, y_mean: float, y_scale: float, *, extra_noise: float = 0.0) -> FoldedGP:
    """Tick constants in raw units (``centre = μ_x``; equations in :mod:`predictor`).

    ``G_mj = z_mj/(σ_j·l_j²)``, ``P_j = −1/(2σ_j²l_j²)``, ``h_m = log σ_f² − ½Σ_j z_mj²/l_j²``,
    ``w = σ_y·w̃``, ``H = σ_y·H̃``, ``s = σ_y²·(s̃ + extra_noise)``, ``b = μ_y``,
    floor ``σ_y²·(σ_n² + extra_noise)``. ``extra_noise`` (standardised variance) widens the band.
    """
    l2 = hyper.length_scales ** 2
    G = post.Z / (x_scale * l2)[None, :]
    P = -0.5 / (x_scale ** 2 * l2)
    h = math.log(hyper.constant) - 0.5 * np.einsum("mj,mj->m", post.Z, post.Z / l2)
    y2 = y_scale ** 2
    return FoldedGP(name=name, inputs=inputs, centre=np.array(x_mean, dtype=np.float64), G=G, P=P, h=h,
                    w=y_scale * post.w, H=y_scale * post.H, b=float(y_mean), s=float(y2 * (post.s + extra_noise)),
                    var_floor=float(y2 * (hyper.noise + extra_noise)))
