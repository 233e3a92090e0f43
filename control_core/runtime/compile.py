"""``python -m control_core.runtime.compile``: compile every kernel into numba's on-disk cache.

``make install`` runs it once (≈ 1 min on the 2-core build machine); afterwards a process loads the
kernels from the cache in well under a second. It drives each entry point once, on small inputs: the
worker's tick through every command, an unpaced run, a batch of sessions, the predictor alone and in
parallel, and the simulated plant behind its ``Plant`` interface.
"""

from __future__ import annotations

import numpy as np

from control_core.monitor.store import resolve_model
from control_core.recipe import builtin_recipe
from control_core.runtime.batch import BatchRun, SessionPlan
from control_core.runtime.plants import sim_plant_factory
from control_core.runtime.tick import LineTick


def compile_all() -> None:
    """Call every kernel entry point once (see the module docstring)."""
    artifact = resolve_model(None, "rich")
    predictor = artifact.predictor() if artifact is not None else None
    tick = LineTick(sim_plant_factory, predictor=predictor, publish=lambda record: None)
    tick.start({"recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": 1})
    tick.step()
    tick.stop()
    tick.run(10)
    tick.estop()
    tick.reset()
    plant = tick.plant
    plant.actuate(0.0, 0.0)
    plant.sense()
    plant.truth()
    plan = SessionPlan(1, 0.07, 0.03, np.array([0.0, 0.5]), np.array([1.0, 1.0]), np.array([0.0, 0.4]))
    run = BatchRun([plan], duration_s=0.01, predictor=predictor)
    run.run(lambda k0, recs, truths: None)
    if predictor is not None:
        x = np.zeros((2, predictor.n_inputs))
        predictor.predict(x[0])
        predictor.predict_rows(x)


if __name__ == "__main__":
    compile_all()
