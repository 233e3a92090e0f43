"""The trained-monitor file: one versioned ``.npz`` per monitor, loadable without scikit-learn.

Layout (``numpy.savez``, read with ``allow_pickle=False``):

* ``meta`` — UTF-8 JSON as a ``uint8`` array: ``format`` (``"r2r-gpr-monitor"``),
  ``format_version`` (:data:`FORMAT_VERSION`), ``preset``, ``specs`` (name, target, inputs),
  ``dataset_hash`` (sha256 of the training dataset, :func:`control_core.monitor.dataset.dataset_hash`),
  ``created_at`` (ISO-8601, given by the caller), ``training_time_s``, ``config`` (training
  settings) and per model: the target scaler ``y_mean``/``y_scale`` [target unit], the
  hyperparameters ``constant`` (σ_f²), ``noise`` (σ_n²) and ``extra_noise`` (standardised),
  the folded scalars ``b``, ``s``, ``var_floor`` (raw units), ``metrics`` (held-out RMSE, NLPD,
  band coverage; :mod:`calibration`) and ``info`` (subset size, rows, timings, bound hits);
* per model ``<name>.<array>`` (float64): ``x_mean``, ``x_scale`` (d,) input scaler [input units];
  ``length_scales`` (d,) standardised; ``Z`` (M, d) standardised inducing inputs; the tick constants
  ``G`` (M, d), ``P`` (d,), ``h`` (M,), ``w`` (M,), ``H`` (M, M) of :class:`predictor.FoldedGP`;
  optionally ``X_subset`` (n_s, d), ``y_subset`` (n_s,) — the standardised exact-fit subset, kept so
  that :func:`control_core.monitor.train.sklearn_reference` can rebuild the exact scikit-learn GP.

:func:`load` checks the format version first, then every shape, dtype and finiteness against the
feature specs, and refuses a file with an :class:`~control_core.errors.ArtifactError` naming the
model, the array and what was expected.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control_core.errors import ArtifactError, ConfigError
from control_core.monitor.dtc import RBFHyper
from control_core.monitor.features import MonitorModels
from control_core.monitor.predictor import FoldedGP, StackedPredictor

FORMAT = "r2r-gpr-monitor"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class GPModel:
    """One trained model: scalers, hyperparameters, inducing inputs and tick constants."""

    x_mean: np.ndarray
    x_scale: np.ndarray
    y_mean: float
    y_scale: float
    hyper: RBFHyper
    Z: np.ndarray
    folded: FoldedGP
    extra_noise: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    X_subset: np.ndarray | None = None
    y_subset: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.folded.name


@dataclass(frozen=True, eq=False)
class MonitorArtifact:
    """A trained monitor: the feature configuration and the three :class:`GPModel` (same order)."""

    features: MonitorModels
    models: tuple[GPModel, ...]
    dataset_hash: str
    created_at: str
    training_time_s: float
    config: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    def predictor(self) -> StackedPredictor:
        """The tick predictor, raw inputs laid out as ``features.input_names``."""
        return StackedPredictor([m.folded for m in self.models], self.features.input_names)

    def metrics(self) -> dict[str, dict[str, Any]]:
        """Held-out metrics per model name."""
        return {m.name: m.metrics for m in self.models}

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the file atomically (temporary file + rename); ``.npz`` is not appended."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {}
        models_meta = []
        for m in self.models:
            f = m.folded
            for key, arr in (("x_mean", m.x_mean), ("x_scale", m.x_scale),
                             ("length_scales", m.hyper.length_scales), ("Z", m.Z),
                             ("G", f.G), ("P", f.P), ("h", f.h), ("w", f.w), ("H", f.H)):
                arrays[f"{m.name}.{key}"] = np.asarray(arr, dtype=np.float64)
            if m.X_subset is not None and m.y_subset is not None:
                arrays[f"{m.name}.X_subset"] = np.asarray(m.X_subset, dtype=np.float64)
                arrays[f"{m.name}.y_subset"] = np.asarray(m.y_subset, dtype=np.float64)
            models_meta.append({"name": m.name, "y_mean": m.y_mean, "y_scale": m.y_scale,
                                "constant": m.hyper.constant, "noise": m.hyper.noise,
                                "extra_noise": m.extra_noise, "b": f.b, "s": f.s, "var_floor": f.var_floor,
                                "metrics": m.metrics, "info": m.info})
        meta = {"format": FORMAT, "format_version": self.format_version, **self.features.to_dict(),
                "dataset_hash": self.dataset_hash, "created_at": self.created_at,
                "training_time_s": self.training_time_s, "config": self.config, "models": models_meta}
        arrays["meta"] = np.frombuffer(json.dumps(meta, allow_nan=False).encode(), dtype=np.uint8)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MonitorArtifact:
        return load(path)


def load(path: str | os.PathLike[str]) -> MonitorArtifact:
    """Read and validate a monitor file (module docstring); raises :class:`ArtifactError`."""
    try:  # our own handle: np.load leaks the one it opens when the zip is broken
        with open(path, "rb") as fh:
            npz = np.load(fh, allow_pickle=False)
            if not isinstance(npz, np.lib.npyio.NpzFile):
                raise ArtifactError(f"model file {path} is a single array, not a monitor (.npz) file")
            with npz:
                arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # empty, truncated, not a zip
        raise ArtifactError(f"model file {path} is not a readable monitor file: {exc or type(exc).__name__}") from exc
    if "meta" not in arrays:
        raise ArtifactError(f"model file {path} has no 'meta' record; it is not a monitor file")
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"model file {path}: metadata is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ArtifactError(f"model file {path} is not a '{FORMAT}' file")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ArtifactError(f"model file {path} is format version {version}; "
                            f"this build reads version {FORMAT_VERSION}")
    try:
        features = MonitorModels.from_dict(meta)
        models = tuple(_load_model(spec.name, spec.inputs, mm, arrays)
                       for spec, mm in zip(features.specs, _model_meta(meta, features), strict=True))
        return MonitorArtifact(features=features, models=models, dataset_hash=str(meta["dataset_hash"]),
                               created_at=str(meta["created_at"]),
                               training_time_s=float(meta["training_time_s"]),
                               config=dict(meta.get("config", {})), format_version=int(version))
    except (ConfigError, KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ArtifactError):
            raise
        raise ArtifactError(f"model file {path}: {exc}") from exc


def _model_meta(meta: Mapping[str, Any], features: MonitorModels) -> list[Mapping[str, Any]]:
    mm = meta.get("models")
    names = [s.name for s in features.specs]
    if not isinstance(mm, list) or [m.get("name") for m in mm] != names:
        raise ArtifactError(f"metadata 'models' must list {names} in order")
    return mm


def _array(name: str, key: str, arrays: Mapping[str, np.ndarray], shape: tuple[int, ...],
           why: str) -> np.ndarray:
    full = f"{name}.{key}"
    if full not in arrays:
        raise ArtifactError(f"model '{name}': array '{key}' is missing")
    a = arrays[full]
    if a.dtype != np.float64:
        raise ArtifactError(f"model '{name}': {key} has dtype {a.dtype}; expected float64")
    if a.shape != shape:
        raise ArtifactError(f"model '{name}': {key} has shape {a.shape} but {why}")
    if not np.all(np.isfinite(a)):
        raise ArtifactError(f"model '{name}': {key} contains non-finite values")
    return a


def _load_model(name: str, inputs: tuple[str, ...], mm: Mapping[str, Any],
                arrays: Mapping[str, np.ndarray]) -> GPModel:
    d = len(inputs)
    spec = f"the feature spec has {d} inputs"
    if f"{name}.G" not in arrays:
        raise ArtifactError(f"model '{name}': array 'G' is missing")
    G0 = arrays[f"{name}.G"]
    if G0.ndim != 2 or G0.shape[1] != d:
        raise ArtifactError(f"model '{name}': G has shape {G0.shape} but {spec}")
    M = G0.shape[0]
    rows = f"G has {M} rows"
    get = {
        "x_mean": (d,), "x_scale": (d,), "length_scales": (d,), "P": (d,), "Z": (M, d), "G": (M, d),
        "h": (M,), "w": (M,), "H": (M, M),
    }
    reason = {"x_mean": spec, "x_scale": spec, "length_scales": spec, "P": spec, "G": spec,
              "Z": f"{rows} and {spec}", "h": rows, "w": rows, "H": rows}
    why = {k: reason[k] if k == "G" else f"{reason[k]} (expected {s})" for k, s in get.items()}
    a = {k: _array(name, k, arrays, s, why[k]) for k, s in get.items()}
    if np.any(a["x_scale"] <= 0) or np.any(a["length_scales"] <= 0):
        raise ArtifactError(f"model '{name}': x_scale and length_scales must be positive")
    scal = {k: float(mm[k]) for k in ("y_mean", "y_scale", "constant", "noise", "extra_noise", "b", "s",
                                      "var_floor")}
    if not all(np.isfinite(list(scal.values()))) or min(scal["y_scale"], scal["constant"], scal["noise"],
                                                         scal["s"], scal["var_floor"]) <= 0:
        raise ArtifactError(f"model '{name}': scalars must be finite and y_scale, constant, noise, s, "
                            f"var_floor positive, got {scal}")
    hyper = RBFHyper(scal["constant"], a["length_scales"], scal["noise"])
    expected_G = a["Z"] / (a["x_scale"] * a["length_scales"] ** 2)[None, :]
    if not np.allclose(a["G"], expected_G, rtol=1e-9, atol=0.0):
        raise ArtifactError(f"model '{name}': G does not match Z, x_scale and length_scales")
    sub_X, sub_y = arrays.get(f"{name}.X_subset"), arrays.get(f"{name}.y_subset")
    if sub_X is not None:
        n_s = sub_X.shape[0] if sub_X.ndim == 2 else 0
        sub_X = _array(name, "X_subset", arrays, (n_s, d), f"{spec} (expected (rows, {d}))")
        sub_y = _array(name, "y_subset", arrays, (n_s,), f"X_subset has {n_s} rows")
    folded = FoldedGP(name=name, inputs=inputs, centre=a["x_mean"], G=a["G"], P=a["P"], h=a["h"], w=a["w"],
                      H=a["H"], b=scal["b"], s=scal["s"], var_floor=scal["var_floor"])
    return GPModel(x_mean=a["x_mean"], x_scale=a["x_scale"], y_mean=scal["y_mean"], y_scale=scal["y_scale"],
                   hyper=hyper, Z=a["Z"], folded=folded, extra_noise=scal["extra_noise"],
                   metrics=dict(mm.get("metrics", {})), info=dict(mm.get("info", {})),
                   X_subset=sub_X, y_subset=sub_y)
