"""The compiled monitor (``monitor.compiled``) against the Python reference: the same decisions.

* the detector kernel and ``Detector`` on the rule-triggering streams of the path test;
* the predictor kernel and ``StackedPredictor`` on the shipped models;
* a whole worker tick loop (``LineTick``) compiled and in Python through a run with a fault.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_monitor_detector_paths import _streams

from control_core import params as P
from control_core.monitor import compiled as MC
from control_core.monitor.detector import Detector, DetectorSettings
from control_core.monitor.store import resolve_model
from control_core.ops import FloatOps
from control_core.plant.faults import FaultKind
from control_core.recipe import builtin_recipe
from control_core.runtime.tick import LineTick, TickSettings
from control_core.runtime.worker import sim_plant_factory


@pytest.mark.parametrize("seed", [0, 1])
def test_detector_kernel_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, ticks = 12, 3000
    st = _streams(rng, n, ticks)
    settings = DetectorSettings(z=3.89, consecutive=2, nominal=P.PlantParams())
    cfg = MC.detector_config(settings, 1e-3)
    for i in range(n):
        ref = Detector(settings, FloatOps)
        state = MC.detector_state()
        vals = np.zeros(len(MC.VALUE_NAMES))
        for k in range(ticks):
            y, w_u, w_r = float(st["y"][k, i]), float(st["w_u"][k, i]), float(st["w_r"][k, i])
            mean, var = st["mean"][:, k, i].copy(), st["var"][:, k, i].copy()
            tau_u, tau_r, d_hat = float(st["tau_u"][k, i]), float(st["tau_r"][k, i]), float(st["d_hat"][k, i])
            vals[:] = (y, w_u, w_r, 1.0, 0.8, 10.0, 26.0, tau_u, tau_r, 0.07, 0.03, y)
            ref.step(k, y_n=y, counts_u=float(st["cu"][k, i]), counts_r=float(st["cr"][k, i]), omega_u=w_u,
                     omega_r=w_r, omega_ref_u=10.0, omega_ref_r=26.0, tension_ref_n=1.0, speed_ref_m_s=0.8,
                     transport_a=1.6, rate_est_n_s=d_hat, mean=mean.tolist(), var=var.tolist(), meas=(y, w_u, w_r),
                     torque=(tau_u, tau_r, 0.07, 0.03, y))
            MC.detect(k, state, cfg, vals, float(st["cu"][k, i]), float(st["cr"][k, i]), 1.6, d_hat, True, True,
                      mean, var)
            assert state[MC.DET_TRIPPED] == ref.tripped, (i, k)
        assert state[MC.DET_CAUSE] == ref.cause and state[MC.DET_TRIP_TICK] == ref.trip_tick
        assert state[MC.DET_N_DRIFT] == ref.n_drift and state[MC.DET_LEARN_S] == ref.learn_s
        assert list(state[MC.DET_RES: MC.DET_RES + 3]) == ref.residual
        assert list(state[MC.DET_TQ_R: MC.DET_TQ_R + 2]) == ref.tq_r


@pytest.mark.parametrize("preset", ["rich", "paper"])
def test_predictor_kernel_matches_reference(preset: str) -> None:
    artifact = resolve_model(None, preset)
    assert artifact is not None
    pred = artifact.predictor()
    centre, G2, C, s, floor = pred.compiled_arrays()
    rng = np.random.default_rng(3)
    work = np.zeros(MC.workspace_size(pred.n_inputs, G2, C))
    mean, var = np.zeros(3), np.zeros(3)
    spread = np.abs(centre) * 0.3 + 0.05
    for _ in range(200):
        x = centre + spread * rng.standard_normal(pred.n_inputs)
        m_ref, v_ref = (a.copy() for a in pred.predict(x))
        MC.predict_into(x, centre, G2, C, s, floor, work, mean, var)
        # two summation orders of the same float64 products: the mean agrees to 1e-9 of its scale and
        # the variance, a difference s − |Hq|² of nearly equal numbers, to 1e-9 of s
        assert np.abs(mean - m_ref).max() <= 1e-9 * max(1.0, float(np.abs(m_ref).max()))
        assert np.all(np.abs(var - v_ref) <= 1e-9 * s)


@pytest.mark.parametrize("kind", [k.value for k in FaultKind])
def test_compiled_tick_matches_python_tick(kind: str) -> None:
    """The worker tick, compiled and on the Python classes, through a run with each fault kind."""
    artifact = resolve_model(None, "rich")
    assert artifact is not None
    records = []
    ticks = []
    for compiled in (True, False):
        out: list[np.ndarray] = []
        tick = LineTick(sim_plant_factory, predictor=artifact.predictor(), publish=lambda r, o=out: o.append(r.copy()),
                        settings=TickSettings(compiled=compiled))
        assert tick.compiled is compiled
        tick.start({"recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": 1, "seed": 4,
                    "mismatch": 0.1})
        for k in range(9000):
            if k == 5000:
                tick.inject_fault({"kind": kind})
            tick.step()
        records.append(np.array(out))
        ticks.append(tick)
    fast, ref = ticks
    assert ref.state.name == "TRIPPED" and fast.state.name == "TRIPPED", (kind, ref.trip_text)
    assert fast.trip_code == ref.trip_code and fast.trip_tick == ref.trip_tick and fast.trip_text == ref.trip_text
    assert fast.trip_kind == ref.trip_kind == kind
    a, b = records
    for name in ("tension_meas_n", "tension_est_n", "tau_u_n_m", "tau_r_n_m", "omega_u_rad_s", "radius_r_m",
                 "state", "fault_bits", "run_id"):
        assert np.array_equal(a[name], b[name]), name
    for name in ("residual_tension_n", "threshold_tension_n", "residual_omega_u_rad_s"):
        assert np.allclose(a[name], b[name], rtol=0, atol=1e-8), name


def test_vals_vector_is_the_monitor_row() -> None:
    from types import SimpleNamespace

    from control_core.monitor.online import monitor_values

    ctl = SimpleNamespace(omega_u_meas=0.0, omega_r_meas=0.0, omega_ref_u=0.0, omega_ref_r=0.0, radius_u=0.0,
                          radius_r=0.0, tension_est=0.0)
    assert tuple(monitor_values(ctl, 0.0, 0.0, 0.0, 0.0, 0.0)) == MC.VALUE_NAMES
