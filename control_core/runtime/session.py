"""Building a run: the controller design, the detector settings and the ``SESSION`` record of the
fused tick — the slow part of a start, done before (and off) the 1 kHz loop.

``init_session`` fills one record of a ``SESSION`` array (a worker run, an ``r2r simulate`` run, or one
session of a batch) and returns the model buffer its monitor reads. ``nominal_model`` is the
controller's model of a run: the recipe's nominal plant, or an identification result
(``r2r sysid --save FILE``, the START payload's optional ``"nominal"``) applied to it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control.cascade import init_controller
from control_core.control.design import CascadeDesign
from control_core.jit import records
from control_core.monitor.detector import DetectorSettings, init_detector
from control_core.monitor.online import init_monitor
from control_core.monitor.predictor import StackedPredictor
from control_core.recipe import Limits, Monitor, Recipe
from control_core.runtime.kernel import IDLE, RUNNING, SESSION
from control_core.sysid.result import IdentificationResult

POST_TRIP_S = 5.0
"""Telemetry after a trip still belongs to the tripped run for this long (the coast-down is evidence)."""


def nominal_model(recipe: Recipe, identified: Mapping[str, Any] | IdentificationResult | None = None) -> P.PlantParams:
    """The controller's nominal plant for ``recipe``: its yarn on the nominal machine, or the
    identification result ``identified`` (its JSON object or the loaded result) applied to that;
    the core radius is the recipe's."""
    nom = recipe.plant_params()
    if identified is not None:
        result = identified if isinstance(identified, IdentificationResult) else IdentificationResult.from_json(
            dict(identified))
        nom = result.apply_to(nom)
    return replace(nom, core_radius_m=recipe.rolls.core_radius_m)


def detector_settings(monitor: Monitor, limits: Limits, predictor: StackedPredictor | None, nominal: P.PlantParams,
                      *, rules: bool = True, dt_s: float = P.CONTROL_DT_S) -> DetectorSettings:
    """Detector settings from a recipe's ``monitor`` and ``limits`` (z from the confidence)."""
    return DetectorSettings(z=monitor.z, consecutive=monitor.consecutive_samples,
                            web_break_tension_n=limits.web_break_tension_n,
                            web_break_ticks=max(1, round(limits.web_break_delay_s / dt_s)),
                            gpr_enabled=predictor is not None, nominal=nominal, rules=rules)


def init_session(S: np.ndarray, i: int, *, design: CascadeDesign, radius_u0_m: float, radius_r0_m: float,
                 tension0_n: float, detector: DetectorSettings, predictor: StackedPredictor | None,
                 setpoints: Callable[[np.void], None], duration_s: float, simulated: bool, running: bool,
                 run_id: int = 0, tick: int = 0) -> np.ndarray:
    """Fill record ``i`` of a ``SESSION`` array for one run; returns the model buffer.

    ``setpoints(sp)`` fills the set-point record (``setpoints.init_profile`` or ``init_setpoints``);
    ``running``: the run starts in RUNNING at ``tick`` (else the line is IDLE with this controller,
    its estimators running).
    """
    s = S[i]
    line = s["line"]
    for name in line.dtype.names:
        line[name] = 0
    line["state"] = RUNNING if running else IDLE
    line["tick"], line["run_t0_tick"], line["run_id"] = tick, tick, run_id
    line["trip_tick"] = -1
    line["simulated"], line["has_profile"] = int(simulated), 1
    line["dt"], line["duration_s"], line["post_trip_ticks"] = design.dt_s, duration_s, POST_TRIP_S / design.dt_s
    line["last_t"] = tension0_n
    setpoints(s["sp"])
    init_controller(s["ccfg"], s["ctl"], design, radius_u0_m=radius_u0_m, radius_r0_m=radius_r0_m,
                    tension0_n=tension0_n)
    init_detector(s["dcfg"], s["det"], detector, design.dt_s)
    return init_monitor(s["mon"], predictor)


def new_sessions(n: int) -> np.ndarray:
    """``n`` zeroed ``SESSION`` records."""
    return records(SESSION, n)
