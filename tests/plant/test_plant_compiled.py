"""The compiled single-session plant tick is bit-identical to the numpy/float reference code."""

from __future__ import annotations

import numpy as np
import pytest

from control_core import params as P
from control_core.plant.faults import FaultKind, FaultSpec
from control_core.plant.model import PlantSim


@pytest.mark.parametrize("kind", list(FaultKind))
def test_compiled_plant_matches_reference(kind: FaultKind) -> None:
    sims = [PlantSim([3], P.PlantParams(), radius_u_m=0.07, radius_r_m=0.03, tension0_n=0.5, mismatch=0.1)
            for _ in range(2)]
    assert sims[0]._consts is not None
    sims[1]._consts = None  # the reference: integrate_tick + measure on floats
    for sim in sims:
        if kind in (FaultKind.UNWINDER_POWER_LOSS, FaultKind.REWINDER_POWER_LOSS):
            sim.schedule(FaultSpec(kind, 1.0, brake="hold", brake_delay_s=0.1))
        else:
            sim.schedule(FaultSpec(kind, 1.0))
    rng = np.random.default_rng(0)
    for k in range(2500):
        # a torque sequence that turns both rolls, reverses them and drives the span slack and taut
        tau_u, tau_r = float(rng.normal(-0.02, 0.05)), float(rng.normal(0.05, 0.05)) * (1 if k < 1800 else -1)
        for sim in sims:
            sim.step(tau_u, tau_r)
        a, b = sims[0].s, sims[1].s
        for name in a.__slots__:
            va, vb = getattr(a, name), getattr(b, name)
            assert va == vb or (np.isnan(va) and np.isnan(vb)), (k, name, va, vb)
    assert sims[0].s.theta_r != 0.0 and sims[0].s.counts_u != 0.0
