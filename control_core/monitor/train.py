"""Train the three monitor models: exact hyperparameters on a subset, sparse posterior on all rows.

Per model (``MODEL_NAMES``), on the training sessions (a held-out fraction of whole sessions is
kept aside for the metrics):

1. standardise inputs and target with the training rows' mean / std (stored in the artifact);
2. pick a space-filling subset (:mod:`subset`) of ``subset_size`` rows and fit scikit-learn's
   exact ``GaussianProcessRegressor`` with ``ConstantKernel·RBF(ARD) + WhiteKernel``
   (``normalize_y=False`` — the target is already standardised), maximising the log marginal
   likelihood with bounded hyperparameters. Coarse-to-fine to fit the time budget: L-BFGS-B with
   ``n_restarts`` random restarts on a ``coarse_size`` random part of the subset (cheap, finds the
   basin), then one capped run (``max_iter``) on the whole subset from the best coarse optimum;
3. inducing inputs ``Z``: k-means (``MiniBatchKMeans``) with ``n_inducing`` centres on a random
   sample of the training rows, clustered in the kernel's own metric ``x̃/l`` (an input the fit
   found irrelevant, ``l`` large, does not spread the centres);
4. the DTC posterior over **all** training rows in chunks (:mod:`dtc`) with the fitted
   hyperparameters — the exact posterior of the Nyström-approximated GP given every row — whose
   predictive variance includes ``σ_n²``;
5. optionally (``calibrate_noise``) moment-match the band on training rows: if the mean squared
   standardised residual on a sample of training rows exceeds the mean predictive variance, the
   difference (Nyström error the DTC does not model) is added to the noise term as ``extra_noise``;
6. fold into tick constants (:func:`dtc.fold`), and measure RMSE, NLPD and band coverage on the
   held-out sessions (:mod:`calibration`) — calibration is measured, not assumed.

Progress is reported through ``progress(fraction, message)`` with ``fraction`` rising from 0 to 1.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.optimize
from sklearn.cluster import MiniBatchKMeans
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, WhiteKernel
from threadpoolctl import threadpool_limits

from control_core.errors import ConfigError, ExperimentError
from control_core.monitor.artifact import GPModel, MonitorArtifact
from control_core.monitor.calibration import band_metrics
from control_core.monitor.dataset import dataset_hash
from control_core.monitor.dtc import RBFHyper, dtc_posterior, dtc_predict, fold
from control_core.monitor.features import SESSION, Dataset, MonitorModels
from control_core.monitor.predictor import StackedPredictor
from control_core.monitor.subset import space_filling_subset

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (sizes in rows; bounds on standardised hyperparameters)."""

    subset_size: int = 1500
    coarse_size: int = 300
    n_restarts: int = 2
    coarse_max_iter: int = 30
    max_iter: int = 12
    n_inducing: int = 80
    holdout_fraction: float = 0.1
    kmeans_sample: int = 40_000
    presample: int = 30_000
    chunk_rows: int = 32_768
    calibrate_noise: bool = True
    calibrate_sample: int = 50_000
    keep_subset: bool = True
    blas_threads: int | None = 1
    constant_bounds: tuple[float, float] = (1e-2, 1e2)
    length_scale_bounds: tuple[float, float] = (5e-2, 1e3)
    noise_bounds: tuple[float, float] = (1e-8, 1.0)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("subset_size", "coarse_size", "n_inducing", "kmeans_sample", "presample", "chunk_rows",
                     "max_iter", "coarse_max_iter", "calibrate_sample"):
            if getattr(self, name) < 1:
                raise ConfigError(f"TrainConfig.{name} must be ≥ 1, got {getattr(self, name)}")
        if self.n_restarts < 0:
            raise ConfigError(f"TrainConfig.n_restarts must be ≥ 0, got {self.n_restarts}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise ConfigError(f"TrainConfig.holdout_fraction must be in [0, 1), got {self.holdout_fraction}")
        for name in ("constant_bounds", "length_scale_bounds", "noise_bounds"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo < hi:
                raise ConfigError(f"TrainConfig.{name} must satisfy 0 < low < high, got {(lo, hi)}")


@dataclass(frozen=True, eq=False)
class TrainResult:
    """The artifact plus, for benchmarks, the exact scikit-learn GPs fitted on each subset."""

    artifact: MonitorArtifact
    sklearn_models: tuple[GaussianProcessRegressor, ...]
    holdout_sessions: np.ndarray


def split_sessions(session: np.ndarray, holdout_fraction: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks ``(train, holdout)`` over rows, holding out whole sessions (≥ 1 if fraction > 0)."""
    ids = np.unique(session)
    n_hold = 0 if holdout_fraction == 0.0 else min(len(ids) - 1, max(1, round(holdout_fraction * len(ids))))
    held = rng.choice(ids, size=n_hold, replace=False) if n_hold > 0 else ids[:0]
    hold = np.isin(session, held)
    return ~hold, hold


def make_kernel(d: int, cfg: TrainConfig, theta: np.ndarray | None = None) -> Kernel:
    """``ConstantKernel·RBF(l ∈ ℝ^d) + WhiteKernel`` with the configured bounds (``theta``: log-params)."""
    k = (ConstantKernel(1.0, cfg.constant_bounds) * RBF(np.ones(d), cfg.length_scale_bounds)
         + WhiteKernel(0.05, cfg.noise_bounds))
    return k.clone_with_theta(theta) if theta is not None else k


def hyper_from_kernel(kernel: Kernel) -> RBFHyper:
    p = kernel.get_params()
    return RBFHyper(float(p["k1__k1__constant_value"]), np.atleast_1d(np.asarray(p["k1__k2__length_scale"],
                                                                                  dtype=np.float64)),
                    float(p["k2__noise_level"]))


def _lbfgs(max_iter: int, tick: Callable[[], None]) -> Callable[..., tuple[np.ndarray, float]]:
    """An optimizer for ``GaussianProcessRegressor``: L-BFGS-B capped at ``max_iter`` iterations."""
    def optimizer(obj_func: Callable[..., Any], initial_theta: np.ndarray,
                  bounds: np.ndarray) -> tuple[np.ndarray, float]:
        def f(theta: np.ndarray) -> tuple[float, np.ndarray]:
            tick()
            value, grad = obj_func(theta, eval_gradient=True)
            return float(value), np.asarray(grad)
        res = scipy.optimize.minimize(f, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds,
                                      options={"maxiter": max_iter})
        return res.x, float(res.fun)
    return optimizer


def fit_hyperparameters(X: np.ndarray, y: np.ndarray, cfg: TrainConfig, rng: np.random.Generator,
                        progress: Callable[[float], None] | None = None
                        ) -> tuple[GaussianProcessRegressor, dict[str, int]]:
    """Exact scikit-learn GP on the standardised subset ``X (n, d)``, ``y (n,)`` (coarse to fine).

    Returns the fitted regressor and the objective-evaluation counts ``{"coarse_evals", "final_evals"}``.
    """
    n, d = X.shape
    budget = (cfg.n_restarts + 1) * cfg.coarse_max_iter * 1.2 + cfg.max_iter * 1.2
    calls = {"coarse_evals": 0, "final_evals": 0}
    stage = ["coarse_evals"]

    def tick() -> None:
        calls[stage[0]] += 1
        if progress is not None:
            progress(min((calls["coarse_evals"] + 10 * calls["final_evals"]) / budget, 1.0))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        theta0 = None
        if cfg.coarse_size < n:
            part = rng.choice(n, size=cfg.coarse_size, replace=False)
            coarse = GaussianProcessRegressor(make_kernel(d, cfg), normalize_y=False,
                                              optimizer=_lbfgs(cfg.coarse_max_iter, tick),
                                              n_restarts_optimizer=cfg.n_restarts,
                                              random_state=int(rng.integers(2**31 - 1)))
            coarse.fit(X[part], y[part])
            theta0 = coarse.kernel_.theta
        stage[0] = "final_evals"
        gp = GaussianProcessRegressor(make_kernel(d, cfg, theta0), normalize_y=False,
                                      optimizer=_lbfgs(cfg.max_iter if theta0 is not None else cfg.coarse_max_iter,
                                                       tick),
                                      n_restarts_optimizer=0 if theta0 is not None else cfg.n_restarts,
                                      random_state=int(rng.integers(2**31 - 1)))
        gp.fit(X, y)
    return gp, calls


def inducing_points(X: np.ndarray, hyper: RBFHyper, m: int, sample: int, rng: np.random.Generator) -> np.ndarray:
    """``Z (m, d)``: k-means centres of a random sample of ``X`` clustered in the metric ``x/l``."""
    if m >= X.shape[0]:
        return X.copy()
    rows = rng.choice(X.shape[0], size=min(sample, X.shape[0]), replace=False)
    km = MiniBatchKMeans(n_clusters=m, n_init=3, batch_size=4096, random_state=int(rng.integers(2**31 - 1)))
    km.fit(X[rows] / hyper.length_scales)
    return np.asarray(km.cluster_centers_ * hyper.length_scales, dtype=np.float64)


def _at_bounds(kernel: Kernel) -> list[str]:
    out = []
    for hp, th in zip(kernel.hyperparameters, np.split(kernel.theta, np.cumsum(
            [h.n_elements for h in kernel.hyperparameters])[:-1]), strict=True):
        lo, hi = np.log(np.asarray(hp.bounds, dtype=np.float64)).T
        for j, t in enumerate(np.atleast_1d(th)):
            if t <= np.atleast_1d(lo)[j] + 1e-3 or t >= np.atleast_1d(hi)[j] - 1e-3:
                out.append(f"{hp.name}[{j}]" if hp.n_elements > 1 else hp.name)
    return out


def train(ds: Dataset, models: MonitorModels | str = "rich", config: TrainConfig | None = None, *,
          created_at: str, progress: Progress | None = None,
          clock: Callable[[], float] = time.perf_counter) -> TrainResult:
    """Train the three models on ``ds`` (module docstring) and return the artifact.

    ``created_at``: ISO-8601 timestamp stored in the artifact. ``clock``: a monotonic clock [s]
    used only to measure training time. Raises :class:`ConfigError` for a bad dataset or config and
    :class:`ExperimentError` if the data cannot support a model. BLAS runs on ``blas_threads``
    threads (default 1): on a shared machine an oversubscribed multi-threaded BLAS is many times
    slower, and training runs in the backend beside the 1 kHz worker, which must keep its core.
    """
    cfg = config or TrainConfig()
    feats = MonitorModels.from_preset(models) if isinstance(models, str) else models
    with threadpool_limits(limits=cfg.blas_threads):
        return _train(ds, feats, cfg, created_at, progress or (lambda f, m: None), clock)


def _train(ds: Dataset, feats: MonitorModels, cfg: TrainConfig, created_at: str, report: Progress,
           clock: Callable[[], float]) -> TrainResult:
    t_start = clock()
    rng = np.random.default_rng(cfg.seed)
    report(0.0, "hashing and preparing the dataset")
    digest = dataset_hash(ds)
    prep = feats.prepare(ds)
    train_rows, hold_rows = split_sessions(prep[SESSION], cfg.holdout_fraction, rng)
    if int(train_rows.sum()) < 2:
        raise ExperimentError("fewer than 2 training rows after the session split")
    K = len(feats.specs)
    gps: list[GPModel] = []
    sk_models: list[GaussianProcessRegressor] = []
    for i, spec in enumerate(feats.specs):
        lo, span = 0.02 + 0.98 * i / K, 0.98 / K

        def stage(a: float, b: float, msg: str, lo: float = lo, span: float = span,
                  name: str = spec.name) -> Callable[[float], None]:
            report(lo + span * a, f"{name}: {msg}")
            return lambda f: report(lo + span * (a + (b - a) * f), f"{name}: {msg}")

        X, y = feats.design(prep, i)
        Xt, yt = X[train_rows], y[train_rows]
        x_mean, x_scale = Xt.mean(axis=0), Xt.std(axis=0)
        x_scale = np.where(x_scale > 0.0, x_scale, 1.0)
        y_mean, y_scale = float(yt.mean()), float(yt.std())
        if not y_scale > 0.0:
            raise ExperimentError(f"model '{spec.name}': target '{spec.target}' is constant on the training rows")
        Xs, ys = (Xt - x_mean) / x_scale, (yt - y_mean) / y_scale

        t0 = clock()
        sub = space_filling_subset(Xs, cfg.subset_size, rng, presample=cfg.presample)
        gp, evals = fit_hyperparameters(Xs[sub], ys[sub], cfg, rng, stage(0.0, 0.6, "fitting hyperparameters"))
        hyper = hyper_from_kernel(gp.kernel_)
        t1 = clock()
        Z = inducing_points(Xs, hyper, cfg.n_inducing, cfg.kmeans_sample, rng)
        stage(0.62, 0.62, f"inducing points ({Z.shape[0]})")
        post = dtc_posterior(Xs, ys, Z, hyper, chunk_rows=cfg.chunk_rows,
                             progress=stage(0.62, 0.9, f"sparse posterior over {Xs.shape[0]} rows"))
        extra, cal_ratio = 0.0, None
        if cfg.calibrate_noise:
            rows = rng.choice(Xs.shape[0], size=min(cfg.calibrate_sample, Xs.shape[0]), replace=False)
            mu_c, var_c = (np.concatenate(a) for a in zip(*(
                dtc_predict(post, hyper, Xs[rows[j: j + cfg.chunk_rows]])
                for j in range(0, rows.size, cfg.chunk_rows)), strict=True))
            msr, mvar = float(np.mean((ys[rows] - mu_c) ** 2)), float(np.mean(var_c))
            cal_ratio = msr / mvar  # > 1: residuals exceed the band on training rows
            extra = max(0.0, msr - mvar)
        folded = fold(spec.name, spec.inputs, post, hyper, x_mean, x_scale, y_mean, y_scale, extra_noise=extra)
        t2 = clock()
        stage(0.92, 0.92, "held-out metrics")
        metrics: dict[str, Any] = {}
        if hold_rows.any():
            mean_h, var_h = StackedPredictor([folded]).predict_rows(X[hold_rows])
            metrics = band_metrics(y[hold_rows], mean_h[:, 0], var_h[:, 0])
        info = {"n_train_rows": int(Xs.shape[0]), "n_holdout_rows": int(hold_rows.sum()),
                "n_subset": int(sub.size), "n_inducing": int(Z.shape[0]),
                "log_marginal_likelihood": float(gp.log_marginal_likelihood_value_),
                "at_bounds": _at_bounds(gp.kernel_), "train_residual_to_variance": cal_ratio,
                **evals, "fit_s": t1 - t0, "posterior_s": t2 - t1, "total_s": clock() - t0}
        gps.append(GPModel(x_mean=x_mean, x_scale=x_scale, y_mean=y_mean, y_scale=y_scale, hyper=hyper, Z=Z,
                           folded=folded, extra_noise=extra, metrics=metrics, info=info,
                           X_subset=Xs[sub] if cfg.keep_subset else None,
                           y_subset=ys[sub] if cfg.keep_subset else None))
        sk_models.append(gp)
    held = np.unique(prep[SESSION][hold_rows])
    cfg_d = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
    cfg_d["holdout_sessions"] = [int(s) for s in held]
    art = MonitorArtifact(features=feats, models=tuple(gps), dataset_hash=digest, created_at=created_at,
                          training_time_s=clock() - t_start, config=cfg_d)
    report(1.0, "done")
    return TrainResult(artifact=art, sklearn_models=tuple(sk_models), holdout_sessions=held)


class SklearnReference:
    """The exact scikit-learn GPs of an artifact (on its stored subsets), for benchmarks.

    ``predict(x)`` mirrors :meth:`StackedPredictor.predict`: raw ``x (n_inputs,)`` in
    ``features.input_names`` order → ``(mean (3,), var (3,))`` via three
    ``GaussianProcessRegressor.predict(return_std=True)`` calls. Conditioned on the subset only,
    so its numbers differ from the DTC predictor's; it is the cost reference, not the model.
    """

    def __init__(self, artifact: MonitorArtifact) -> None:
        self.models: list[GaussianProcessRegressor] = []
        self._cols: list[np.ndarray] = []
        index = {n: j for j, n in enumerate(artifact.features.input_names)}
        for m in artifact.models:
            if m.X_subset is None or m.y_subset is None:
                raise ConfigError(f"model '{m.name}' was trained with keep_subset=False; no exact reference")
            k = (ConstantKernel(m.hyper.constant, "fixed") * RBF(m.hyper.length_scales, "fixed")
                 + WhiteKernel(m.hyper.noise, "fixed"))
            self.models.append(GaussianProcessRegressor(k, optimizer=None, normalize_y=False).fit(m.X_subset,
                                                                                                m.y_subset))
            self._cols.append(np.array([index[i] for i in m.folded.inputs]))
        self._scalers = [(m.x_mean, m.x_scale, m.y_mean, m.y_scale) for m in artifact.models]

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, var = np.empty(len(self.models)), np.empty(len(self.models))
        for k, (gp, cols, (xm, xs, ym, ysc)) in enumerate(zip(self.models, self._cols, self._scalers, strict=True)):
            mu, sd = gp.predict(((x[cols] - xm) / xs)[None, :], return_std=True)
            mean[k], var[k] = ym + ysc * mu[0], (ysc * sd[0]) ** 2
        return mean, var


def sklearn_reference(artifact: MonitorArtifact) -> SklearnReference:
    """Rebuild the exact scikit-learn GPs of ``artifact`` (fixed hyperparameters, no optimisation)."""
    return SklearnReference(artifact)
