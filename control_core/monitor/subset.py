"""Space-filling subsample of the operating envelope for the exact hyperparameter fit.

The exact GP fit is O(n³) and practical for n ≈ 2,000 rows here, out of ~900,000. The first n rows
would cover one session's start; a uniform random sample covers where the line *spends its time*
(steady state) and leaves transients, reversals and the ends of the roll almost empty. The fit
needs both: the dense steady state pins the noise level ``σ_n²``, the rare corners pin the length
scales where the map bends.

Method (greedy k-center, Gonzalez 1985, on a random pre-sample, blended with random rows):

1. standardise the inputs column-wise (zero mean, unit variance) so that no unit dominates;
2. draw a random pre-sample of ``presample`` rows (bounds the cost at O(presample·n·d));
3. greedy farthest point: start from the row nearest the centroid, then repeatedly add the row
   whose distance to the chosen set is largest — after ``m`` picks every pre-sample row lies within
   the *covering radius* ``r_m = max_i min_j |x_i − s_j|`` of a pick, and ``r_m`` is within a factor
   2 of the best possible for ``m`` centres;
4. fill the remaining ``random_fraction`` of the budget with uniformly random rows not yet chosen,
   so that density (hence the noise level) is still represented.

Everything is driven by an injected ``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

from control_core.errors import ConfigError


def standardise_columns(X: np.ndarray) -> np.ndarray:
    """``(X − mean) / std`` per column; constant columns get std 1. ``X (n, d)`` → ``(n, d)``."""
    mu = X.mean(axis=0)
    sd = X.std(axis=0)
    sd = np.where(sd > 0.0, sd, 1.0)
    return (X - mu) / sd


def farthest_point_indices(X: np.ndarray, m: int) -> np.ndarray:
    """Greedy k-center on the rows of ``X (n, d)``: ``m`` row indices, start nearest the centroid."""
    n = X.shape[0]
    m = min(m, n)
    picks = np.empty(m, dtype=np.int64)
    if m == 0:
        return picks
    first = int(np.argmin(np.einsum("ij,ij->i", X - X.mean(axis=0), X - X.mean(axis=0))))
    picks[0] = first
    diff = X - X[first]
    dmin = np.einsum("ij,ij->i", diff, diff)  # squared distance to the chosen set
    for j in range(1, m):
        nxt = int(np.argmax(dmin))
        picks[j] = nxt
        diff = X - X[nxt]
        np.minimum(dmin, np.einsum("ij,ij->i", diff, diff), out=dmin)
    return picks


def space_filling_subset(X: np.ndarray, n: int, rng: np.random.Generator, *, presample: int = 30_000,
                         random_fraction: float = 0.25) -> np.ndarray:
    """Indices of ``n`` rows of ``X (N, d)`` covering the input envelope (see module docstring).

    Returns sorted unique indices into ``X`` (all rows if ``n ≥ N``).
    """
    if X.ndim != 2:
        raise ConfigError(f"subset input must be 2-D (rows, features), got shape {X.shape}")
    if not 0.0 <= random_fraction <= 1.0:
        raise ConfigError(f"random_fraction must be in [0, 1], got {random_fraction}")
    N = X.shape[0]
    if n >= N:
        return np.arange(N)
    if n <= 0:
        raise ConfigError(f"subset size must be ≥ 1, got {n}")
    pre = np.sort(rng.choice(N, size=min(max(presample, n), N), replace=False))
    n_fp = n - round(random_fraction * n)
    chosen = pre[farthest_point_indices(standardise_columns(X[pre]), n_fp)]
    n_rand = n - chosen.size
    if n_rand > 0:
        mask = np.ones(N, dtype=bool)
        mask[chosen] = False
        chosen = np.concatenate([chosen, rng.choice(np.flatnonzero(mask), size=n_rand, replace=False)])
    return np.sort(chosen)


def covering_radius(X: np.ndarray, S: np.ndarray, *, chunk: int = 4096) -> float:
    """``max_i min_j |X_i − S_j|`` — how far the worst-covered row of ``X (n, d)`` is from ``S (m, d)``."""
    worst = 0.0
    s2 = np.einsum("ij,ij->i", S, S)
    for lo in range(0, X.shape[0], chunk):
        xc = X[lo: lo + chunk]
        d2 = np.einsum("ij,ij->i", xc, xc)[:, None] + s2[None, :] - 2.0 * xc @ S.T
        worst = max(worst, float(np.sqrt(max(d2.min(axis=1).max(), 0.0))))
    return worst
