"""Elementwise operations that work the same on Python floats and on numpy arrays.

The numerical cores (plant physics, estimators, controller) are written once against this small
namespace so that one session runs on plain floats — fast in CPython, ~50 ns an operation — and many
sessions run on arrays with a leading session axis. Both paths execute the same IEEE-754 operations
in the same order; only ``sin``/``exp`` may differ by an ulp between libm and numpy.
"""

from __future__ import annotations

import math
from typing import Any, TypeAlias

import numpy as np


class FloatOps:
    """Scalar path: Python floats."""

    sqrt = staticmethod(math.sqrt)
    sin = staticmethod(math.sin)
    exp = staticmethod(math.exp)
    copysign = staticmethod(math.copysign)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b

    maximum = staticmethod(max)
    minimum = staticmethod(min)

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        return lo if x < lo else (hi if x > hi else x)

    @staticmethod
    def floor(x: Any) -> Any:
        return float(math.floor(x))

    fabs = staticmethod(abs)

    @staticmethod
    def copy(x: Any) -> Any:
        return x


class ArrayOps:
    """Batched path: numpy arrays with a leading session axis."""

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    exp = staticmethod(np.exp)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    clip = staticmethod(np.clip)
    floor = staticmethod(np.floor)
    fabs = staticmethod(np.abs)
    copysign = staticmethod(np.copysign)

    @staticmethod
    def copy(x: Any) -> Any:
        return np.array(x, dtype=float, copy=True)


Ops: TypeAlias = Any
"""``FloatOps`` or ``ArrayOps`` (duck-typed: the numerical cores call the same names on both)."""
