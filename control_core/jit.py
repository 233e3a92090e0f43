"""numba set-up shared by the compiled tick kernels (``plant.compiled``, ``control.compiled``,
``monitor.compiled``).

``kernel`` compiles in nopython mode with the on-disk cache (``__pycache__`` beside the source, or
``NUMBA_CACHE_DIR``), so only the first process after an install or a source change pays the compile
(≈ 6 s on the 2-core build machine); ``make install`` does it once. The default error model is
Python's: a float division by zero raises ``ZeroDivisionError`` as in the reference code, so a
kernel never turns a configuration error into silent ``inf``.

The small helpers reproduce Python's own semantics where numba's differ or where the reference
code relies on them (``max(a, b)`` returns ``a`` unless ``b > a``, which matters for NaN).
"""

from __future__ import annotations

from numba import njit

kernel = njit(cache=True, nogil=True)


@kernel
def pymax(a: float, b: float) -> float:
    """Python's ``max(a, b)``."""
    return b if b > a else a


@kernel
def clip(x: float, lo: float, hi: float) -> float:
    """``ops.FloatOps.clip``: ``lo`` below, ``hi`` above, else ``x``."""
    return lo if x < lo else (hi if x > hi else x)


def compile_all() -> None:
    """Compile (or load) every tick kernel by building and stepping a worker tick once."""
    from control_core.monitor.store import resolve_model
    from control_core.runtime.tick import LineTick
    from control_core.runtime.worker import sim_plant_factory

    artifact = resolve_model(None, "rich")
    tick = LineTick(sim_plant_factory, predictor=artifact.predictor() if artifact is not None else None,
                    publish=lambda record: None)
    tick.step()


if __name__ == "__main__":
    compile_all()
