"""Which monitor model the control worker has loaded, and loading another one (``LOAD_MODEL``).

The worker reports in its status block the ``id`` that ``LOAD_MODEL`` named — the registry id — or, for
the model it loads at its own start-up, the shipped model's dataset hash (no registry id). A load is
complete when the status block says so: the acknowledgement may come before the swap (the worker may
prepare a model off its 1 kHz loop and swap it between ticks), so :func:`ensure_loaded` waits for the
status, at the supervisor's poll rate, up to :data:`LOAD_MODEL_TIMEOUT_S`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from backend.services.supervisor import Supervisor
from control_core.errors import InterlockError
from control_core.runtime.shm import CommandKind, StatusSnapshot

LOAD_MODEL_TIMEOUT_S: Final = 10.0
ModelChoice = tuple[int, Path]
"""``(registry id, verified file)`` of a monitor model."""
Send = Callable[[str, CommandKind, dict[str, Any] | None, float], str]


def loaded_model_id(snap: StatusSnapshot | None) -> int | None:
    """The registry id of the model the worker reports loaded (module docstring); None if none."""
    text = snap.model_id if snap is not None else ""
    return int(text) if text.isdigit() else None


def ensure_loaded(supervisor: Supervisor, send: Send, what: str, model_id: int, path: Path) -> None:
    """``LOAD_MODEL`` unless ``model_id`` is loaded; returns once the status block says it is.
    InterlockError (``what`` refused) with the worker's reason if it refuses the file, or on a timeout."""
    if loaded_model_id(supervisor.status()) == model_id:
        return
    send(what, CommandKind.LOAD_MODEL, {"path": str(path), "id": str(model_id)}, LOAD_MODEL_TIMEOUT_S)
    deadline = time.monotonic() + LOAD_MODEL_TIMEOUT_S
    while time.monotonic() < deadline:
        snap = supervisor.status()
        if snap is None or loaded_model_id(snap) == model_id:
            return
        time.sleep(0.02)
    raise InterlockError(f"{what} refused: the control worker did not report model {model_id} loaded within "
                         f"{LOAD_MODEL_TIMEOUT_S:g} s")
