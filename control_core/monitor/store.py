"""Where trained monitors live: an explicit file, ``$R2R_MODEL``, or the model shipped with the package.

The shipped models (``control_core/models/monitor-<preset>.npz``) are produced by ``make models``
(``r2r train --preset P --out control_core/models/monitor-P.npz`` on the default 30 × 30 s healthy
dataset) and committed, so a fresh clone can monitor without training first.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from control_core.errors import ConfigError
from control_core.monitor.artifact import MonitorArtifact, load

PRESET_FILES = {"rich": "monitor-rich.npz", "paper": "monitor-paper.npz"}


def shipped_model_path(preset: str = "rich") -> Path | None:
    if preset not in PRESET_FILES:
        raise ConfigError(f"preset {preset!r}: expected one of {', '.join(PRESET_FILES)}")
    path = Path(str(resources.files("control_core").joinpath("models", PRESET_FILES[preset])))
    return path if path.exists() else None


def resolve_model(path: str | None = None, preset: str = "rich") -> MonitorArtifact | None:
    """The monitor to use: ``path``, else ``$R2R_MODEL``, else the shipped model of ``preset``."""
    chosen = path or os.environ.get("R2R_MODEL") or shipped_model_path(preset)
    if chosen is None:
        return None
    if not Path(chosen).exists():
        raise ConfigError(f"model file {chosen} does not exist")
    return load(chosen)
