"""numba set-up shared by every kernel of the package, and the named state records they work on.

Every numerical part (plant, estimators, controller, monitor, set points, the tick) is written once,
as numba kernels over *named state records*: numpy structured arrays whose fields are the state
variables (``s.omega_u``, ``ctl.kf.p00``), nested where a part owns a sub-state. The same source
runs three ways:

* compiled (the default): nopython mode, on-disk cache (``__pycache__`` beside the source, or
  ``NUMBA_CACHE_DIR``), so only the first process after an install or a source change pays the
  compile; ``make install`` does it once (``python -m control_core.runtime.compile``);
* as plain Python, the debugging reference: ``NUMBA_DISABLE_JIT=1`` (the whole package) or a
  kernel's ``py_func`` (one call). Records are then ``numpy.record`` objects; :func:`records` hands
  out ``recarray`` views in that mode so the attribute syntax works unchanged;
* many sessions at once: the batch kernels loop over an array of session records (``prange``).

The error model is Python's: a float division by zero raises ``ZeroDivisionError`` as in plain
Python, so a kernel never turns a configuration error into a silent ``inf``; no fast-math (results
are IEEE-754 as written). ``pymax``/``clip`` reproduce Python's semantics where numba's differ
(``max(a, b)`` returns ``a`` unless ``b > a``, which matters for NaN).

Records passed from Python are plain ``ndarray`` s of length 1 (the kernel takes ``[0]``): numba
unboxes a structured ndarray in ≈ 0.3 µs, a ``recarray`` in ≈ 3 µs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import config, njit

Record = Any
"""Type of a record argument: a structured scalar whose fields are attributes (numba's ``Record``; a
``numpy.record`` view in Python)."""

kernel = njit(cache=True, nogil=True)
"""Decorator of every single-session kernel."""

batch_kernel = njit(cache=True, nogil=True, parallel=True)
"""Decorator of the kernels that loop over many sessions with ``prange``."""


def records(dtype: np.dtype[Any], shape: int | tuple[int, ...] = 1) -> np.ndarray:
    """Zeroed records of ``dtype``: a plain ``ndarray`` (fast to pass to a kernel), or a ``recarray``
    view when the JIT is disabled so the kernels' attribute access works in Python."""
    arr = np.zeros(shape, dtype=dtype)
    return arr.view(np.recarray) if getattr(config, "DISABLE_JIT", False) else arr


def field_names(dtype: np.dtype[Any]) -> tuple[str, ...]:
    """The field names of a structured dtype."""
    return dtype.names or ()


def view(arr: np.ndarray) -> Any:
    """Attribute access to the first record of ``arr`` from Python (``view(a).omega_u``): a live
    ``numpy.record`` view, reads and writes go to the array."""
    return arr.view(np.recarray)[0]


@kernel
def pymax(a: float, b: float) -> float:
    """Python's ``max(a, b)``."""
    return b if b > a else a


@kernel
def clip(x: float, lo: float, hi: float) -> float:
    """``lo`` below, ``hi`` above, else ``x``."""
    return lo if x < lo else (hi if x > hi else x)
