"""Monitor model files of the registry: where they live, their hash, and whether the running code can use them.

Files live in ``<data_dir>/models/`` (``Settings.models_dir``) under names the service generates from
numbers and hex digests only (:data:`FILE_NAME_RE`) — never a name or path a user sent. The registry
stores the bare file name; :func:`path_of` refuses anything else, so a row can never point outside.

A file is **usable** when it exists, its bytes still hash to the registered ``sha256``, it loads
(``control_core.monitor.artifact.load`` — format version, shapes, dtypes, finiteness, G consistent with
Z) and its feature layout fits the running code (:func:`check_layout`): the three models in the order
``features.MODEL_NAMES`` with the targets ``features.TARGETS``, and every input a column the worker's
monitor fills (``control_core.monitor.online.VALUE_NAMES``, lagged or not) — and its size fits the
tick's records (``StackedPredictor.check_fits_tick``). The worker re-checks on ``LOAD_MODEL``;
checking here first means a bad file is refused before the line is asked.

Job processes write only ``job-<id>.npz`` / ``job-<id>-holdout.npz`` here (never registered under those
names); :func:`remove_job_files` removes what a failed or cancelled job left.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
from pathlib import Path
from typing import Final

from control_core.errors import ArtifactError, ConfigError
from control_core.monitor.artifact import MonitorArtifact, load
from control_core.monitor.features import LAG_SUFFIX, MODEL_NAMES, TARGETS, base_column

FILE_NAME_RE: Final = re.compile(r"^[a-z]+(-[0-9a-f]+)+\.npz$")
"""Generated names: ``gpr-<job id>-<sha256[:16]>.npz``, ``shipped-<sha256[:16]>.npz``, ``holdout-…``."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def path_of(models_dir: Path, file_name: str) -> Path:
    """The file ``file_name`` in ``models_dir``; ArtifactError for anything but a generated bare name."""
    if not FILE_NAME_RE.fullmatch(file_name):
        raise ArtifactError(f"model file name {file_name!r} is not one the registry generates")
    return models_dir / file_name


def check_layout(art: MonitorArtifact) -> None:
    """ArtifactError unless the monitor's feature layout fits the running code (module docstring)."""
    from control_core.monitor.online import VALUE_NAMES

    names = tuple(m.name for m in art.models)
    targets = tuple(s.target for s in art.features.specs)
    if names != MODEL_NAMES or targets != TARGETS:
        raise ArtifactError(f"feature layout: models {names} with targets {targets}; this build needs {MODEL_NAMES} "
                            f"with targets {TARGETS}")
    unknown = [n for n in art.features.input_names if base_column(n) not in VALUE_NAMES]
    if unknown:
        raise ArtifactError(f"feature layout: inputs {unknown} are not columns the worker's monitor fills "
                            f"({', '.join(VALUE_NAMES)}, or <column>{LAG_SUFFIX})")


def load_checked(path: Path) -> MonitorArtifact:
    """Load ``path`` and check its layout; ArtifactError naming what is wrong."""
    art = load(path)
    check_layout(art)
    try:  # the stacked predictor builds from it and fits the tick (what the worker checks on LOAD_MODEL)
        art.predictor().check_fits_tick()
    except ConfigError as exc:
        raise ArtifactError(f"feature layout: {exc}") from exc
    return art


def verify(models_dir: Path, file_name: str | None, sha256: str | None) -> tuple[Path, MonitorArtifact]:
    """The registered file, checked (module docstring): ``(path, artifact)``; ArtifactError if not usable."""
    if not file_name:
        raise ArtifactError("the model has no file")
    path = path_of(models_dir, file_name)
    if not path.is_file():
        raise ArtifactError(f"model file {file_name} is missing from {models_dir}")
    actual = sha256_file(path)
    if sha256 is not None and actual != sha256:
        raise ArtifactError(f"model file {file_name} has changed since it was registered: sha256 {actual[:16]}… "
                            f"instead of {sha256[:16]}…")
    return path, load_checked(path)


def adopt_file(src: Path, models_dir: Path, prefix: str) -> tuple[str, str]:
    """Move (or, for a file outside ``models_dir``, copy) ``src`` to ``<prefix>-<sha256[:16]>.npz`` in
    ``models_dir``; returns ``(file name, sha256)``. The copy is written to a temporary name first."""
    digest = sha256_file(src)
    name = f"{prefix}-{digest[:16]}.npz"
    dest = path_of(models_dir, name)
    models_dir.mkdir(parents=True, exist_ok=True)
    if src.resolve().parent == models_dir.resolve():
        os.replace(src, dest)
    elif not dest.exists():
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dest)
    return name, digest


def remove_job_files(models_dir: Path, job_id: int | None = None) -> list[str]:
    """Delete ``job-<id>*`` files from ``models_dir`` — with ``job_id`` None every job's, and uploads an
    interrupted request left (``.upload-*``); returns their names."""
    if not models_dir.is_dir():
        return []
    patterns = [f"job-{job_id}[.-]*"] if job_id is not None else ["job-*", ".upload-*"]
    removed = []
    for p in (p for pattern in patterns for p in models_dir.glob(pattern)):
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p.name)
    return removed
