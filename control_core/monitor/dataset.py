"""Monitor datasets: built from telemetry, stored as one ``.npz`` with a content hash beside it.

**From telemetry.** The dataset's columns (``features.COLUMNS``) are telemetry fields of the same
name and unit (``runtime.telemetry.TELEMETRY_DTYPE``), so a training set is built from recorded runs
with :func:`dataset_from_telemetry` — one record array (or column mapping) per run, each run a
session — and the simulator's healthy dataset (``batch.healthy_dataset``) is the same columns of the
batch runs' records.

``dataset_hash(ds)`` is the sha256 over the columns in a fixed order — sorted by name — each
contributing ``name``, ``dtype`` (``numpy.dtype.str``, e.g. ``'<f8'``), ``shape`` and its
C-ordered little-endian bytes. It identifies the *content*: the same arrays give the same hash
however the file was written (compression, column order), so a model artifact can name the data it
was trained on. The hash is written to ``<file>.sha256`` (one line: the hex digest) and checked
on load. (It is not the sha256 of the file's bytes: ``sha256sum -c`` does not apply.)
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from control_core.errors import ArtifactError, ConfigError
from control_core.monitor.features import COLUMNS, SESSION, Dataset

RUNNING_STATE = 2
"""``LineState.RUNNING``: the ticks a monitor is trained on (the monitor runs only while the line runs)."""


def dataset_from_columns(columns: Mapping[str, np.ndarray], session: np.ndarray) -> dict[str, np.ndarray]:
    """A dataset from equal-length columns (at least ``features.COLUMNS``) and a session id per row."""
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise ConfigError(f"telemetry lacks the dataset columns {missing}")
    n = len(session)
    bad = [c for c in COLUMNS if np.shape(columns[c]) != (n,)]
    if bad:
        raise ConfigError(f"columns {bad} do not have one value per row ({n} rows)")
    ds = {c: np.ascontiguousarray(columns[c], dtype=np.float64) for c in COLUMNS}
    ds[SESSION] = np.asarray(session, dtype=np.int64)
    return ds


def dataset_from_telemetry(runs: Sequence[np.ndarray | Mapping[str, Any]], *, running_only: bool = True
                           ) -> dict[str, np.ndarray]:
    """A training dataset from recorded runs: run ``i`` becomes session ``i``.

    Each run is a telemetry record array (``TELEMETRY_DTYPE`` or any structured array with the
    ``features.COLUMNS`` fields and ``state``) or a mapping of those column arrays, in tick order.
    ``running_only`` keeps the ticks where ``state`` is RUNNING (where the monitor runs); a run with
    no such tick contributes nothing. Raises ``ConfigError`` naming a missing column.
    """
    cols: dict[str, list[np.ndarray]] = {c: [] for c in COLUMNS}
    sessions: list[np.ndarray] = []
    for i, run in enumerate(runs):
        names = run.dtype.names if isinstance(run, np.ndarray) else tuple(run)
        missing = [c for c in (*COLUMNS, *(("state",) if running_only else ())) if c not in (names or ())]
        if missing:
            raise ConfigError(f"run {i}: telemetry lacks {missing}")
        keep = np.asarray(run["state"]) == RUNNING_STATE if running_only else slice(None)
        n = len(np.asarray(run[COLUMNS[0]])[keep])
        for c in COLUMNS:
            cols[c].append(np.asarray(run[c], dtype=np.float64)[keep])
        sessions.append(np.full(n, i, dtype=np.int64))
    if not sessions:
        raise ConfigError("no runs given")
    return dataset_from_columns({c: np.concatenate(v) for c, v in cols.items()}, np.concatenate(sessions))


def dataset_hash(ds: Dataset) -> str:
    """sha256 hex digest of the column arrays in sorted-name order (module docstring)."""
    h = hashlib.sha256()
    for name in sorted(ds):
        a = np.asarray(ds[name])
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def hash_path(path: str | os.PathLike[str]) -> Path:
    """Where the hash of the dataset file ``path`` is stored: ``<path>.sha256``."""
    p = Path(path)
    return p.with_name(p.name + ".sha256")


def save_dataset(path: str | os.PathLike[str], ds: Dataset, *, compress: bool = False) -> str:
    """Write ``ds`` to ``path`` (exact name, no suffix added) and its hash beside it; returns the hash."""
    path = Path(path)
    digest = dataset_hash(ds)
    tmp = path.with_name(path.name + ".tmp")
    arrays = {k: np.asarray(v) for k, v in ds.items()}
    with open(tmp, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)
    hash_path(path).write_text(digest + "\n")
    return digest


def load_dataset(path: str | os.PathLike[str], *, verify: bool = True) -> dict[str, np.ndarray]:
    """Read a dataset file; with ``verify`` the content hash must match ``<path>.sha256`` if present."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            ds = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise ArtifactError(f"dataset file {path} is not readable: {exc}") from exc
    if SESSION not in ds:
        raise ArtifactError(f"dataset file {path} has no '{SESSION}' column")
    hp = hash_path(path)
    if verify and hp.exists():
        stored = hp.read_text().strip()
        actual = dataset_hash(ds)
        if stored != actual:
            raise ArtifactError(f"dataset file {path}: content hash {actual[:12]}… does not match "
                                f"{hp.name} ({stored[:12]}…); the file was changed or truncated")
    return ds


def synthetic_dataset(n_sessions: int, n_rows: int, rng: np.random.Generator, *,
                      dt_s: float = 1e-3, segment_s: float = 3.0) -> dict[str, np.ndarray]:
    """A smooth, noisy stand-in with the monitor's columns, for tests and benchmarks — not physics.

    Per session: piecewise-constant tension (0.25–1.5 N) and line-speed (±0.2–0.6 m/s) references
    over ``segment_s`` segments, first-order responses (50 ms, 100 ms), radii drifting from random
    starts, speeds ``ω = ±v/r`` with a tension coupling and noise (0.01 N, 0.05 rad/s), torques from
    a load-plus-acceleration law. Rows are session-major, ``n_sessions·n_rows`` long.
    """
    from scipy.signal import lfilter

    S, T = n_sessions, n_rows
    t = np.arange(T) * dt_s
    seg = np.minimum((t / segment_s).astype(np.int64), int(t[-1] / segment_s) if T else 0)
    n_seg = int(seg.max()) + 1 if T else 1
    t_ref = rng.choice(np.arange(1, 7) * 0.25, size=(S, n_seg))[:, seg]
    v_ref = (rng.uniform(0.2, 0.6, size=(S, n_seg)) * rng.choice([-1.0, 1.0], p=[0.2, 0.8], size=(S, n_seg)))[:, seg]

    def lag(x: np.ndarray, tau_s: float) -> np.ndarray:
        a = float(np.exp(-dt_s / tau_s))
        zi = (a * x[:, :1])  # start in steady state
        return np.asarray(lfilter([1 - a], [1, -a], x, axis=1, zi=zi)[0])

    tension = lag(t_ref, 0.05)
    v = lag(v_ref, 0.10)
    r_u = rng.uniform(0.035, 0.06, size=(S, 1)) - 2e-4 * t[None, :]
    r_r = rng.uniform(0.02, 0.035, size=(S, 1)) + 2e-4 * t[None, :]
    om_u_ref, om_r_ref = v_ref / r_u, -v_ref / r_r
    om_u = v / r_u + 0.8 * (tension - t_ref) + rng.normal(0.0, 0.05, size=(S, T))
    om_r = -v / r_r - 0.5 * (tension - t_ref) + rng.normal(0.0, 0.05, size=(S, T))
    acc_u = np.gradient(v / r_u, dt_s, axis=1)
    acc_r = np.gradient(-v / r_r, dt_s, axis=1)
    tau_u = -r_u * tension + 2e-4 * acc_u + 1e-3 * np.tanh(om_u)
    tau_r = r_r * tension + 2e-4 * acc_r + 1e-3 * np.tanh(om_r)
    cols = {
        "t_s": np.broadcast_to(t, (S, T)), "tension_meas_n": tension + rng.normal(0.0, 0.01, size=(S, T)),
        "omega_u_rad_s": om_u, "omega_r_rad_s": om_r, "tension_ref_n": t_ref, "line_speed_ref_m_s": v_ref,
        "omega_u_ref_rad_s": om_u_ref, "omega_r_ref_rad_s": om_r_ref, "tau_u_n_m": tau_u, "tau_r_n_m": tau_r,
        "radius_u_m": np.broadcast_to(r_u, (S, T)), "radius_r_m": np.broadcast_to(r_r, (S, T)),
    }
    out = {k: np.ascontiguousarray(v_, dtype=np.float64).reshape(-1) for k, v_ in cols.items()}
    out[SESSION] = np.repeat(np.arange(S, dtype=np.int64), T)
    return out
