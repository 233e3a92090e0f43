"""The compiled controller is bit-identical to ``CascadeController`` on floats, in closed loop."""

from __future__ import annotations

from dataclasses import replace

import pytest

from control_core.control.cascade import CascadeController
from control_core.control.compiled import CompiledCascade, supports
from control_core.control.design import design_cascade
from control_core.errors import ConfigError
from control_core.ops import FloatOps
from control_core.plant.model import SimulatedPlant
from control_core.recipe import builtin_recipe
from control_core.setpoints import SetpointGenerator

COMPARED = ("tension_est", "omega_u", "omega_r", "omega_u_meas", "omega_r_meas", "radius_u", "radius_r",
            "omega_ref_u", "omega_ref_r", "tau_u", "tau_r", "ratio_residual")


@pytest.mark.parametrize(("tension_filter", "rate_state"), [("kinematic", True), ("kalman3", True), ("kalman3", False),
                                                          ("kalman1", True), ("lowpass", True), ("raw", True)])
def test_compiled_controller_matches_reference(tension_filter: str, rate_state: bool) -> None:
    r = builtin_recipe("paper-fig9")
    nominal = replace(r.plant_params(), core_radius_m=r.rolls.core_radius_m)
    design = replace(design_cascade(nominal, r.control, 1e-3, tension_filter=tension_filter),
                     kalman_rate_state=rate_state)
    start = {"radius_u0_m": r.rolls.unwinder_radius_m, "radius_r0_m": r.rolls.rewinder_radius_m,
             "tension0_n": r.profile[0].tension_n}
    ref = CascadeController(design, ops=FloatOps, **start)
    fast = CompiledCascade(design, **start)
    plant = SimulatedPlant(seed=1, mismatch=0.1, radius_u_m=start["radius_u0_m"], radius_r_m=start["radius_r0_m"],
                           tension0_n=start["tension0_n"])
    sp = SetpointGenerator(r)
    for k in range(12_000):  # through start, ramps and a disable (trip-like) phase
        s = plant.sense()
        t, v, a = sp.at(k * 1e-3, ref.radius_r)
        enabled = 1.0 if k < 10_000 else 0.0
        tau = ref.step(s.counts_u, s.counts_r, s.loadcell_n, t, v, a, enabled)
        assert fast.step(s.counts_u, s.counts_r, s.loadcell_n, t, v, a, enabled) == tau, k
        for name in COMPARED:
            assert getattr(fast, name) == getattr(ref, name), (k, name)
        assert fast.rate_estimate() == ref.rate_estimate()
        plant.actuate(*tau)
        if k == 9_999:
            assert abs(ref.tension_est - t) < 0.05  # the loop was really tracking the set point
    assert ref.omega_u_meas != 0.0


def test_a_filter_without_a_kernel_is_refused() -> None:
    r = builtin_recipe("paper-fig9")
    design = replace(design_cascade(r.plant_params(), r.control, 1e-3), tension_filter="future_filter")
    assert not supports(design)
    with pytest.raises(ConfigError, match="future_filter"):
        CompiledCascade(design, radius_u0_m=0.07, radius_r0_m=0.03, tension0_n=0.5)
