"""Headless closed-loop runs on the simulated plant, and their metrics (DESIGN.md §3.2).

One run: the plant (true parameters drawn with ``mismatch``), the cascade designed from the
*nominal* model, the recipe's set points, the safety gate, injected faults — stepped as fast as the
CPU allows. Errors are measured on the simulator's **true** tension and speeds.

Steady state: every segment after its settling window ``[t_i, t_i + ramp_s + 1 s)`` (see
``control_core.recipe.SETTLE_S``). Metrics:

* ``tension.steady_state_max_abs_error_n`` = max |T − T_sp| over steady state,
* ``tension.rms_error_n`` = RMS of T − T_sp over steady state,
* ``tension.overshoot_pct`` = the largest excursion past a new tension set point after a step,
  in % of that step (steps ≥ 0.05 N),
* ``velocity.*_max_abs_error_rad_s`` = max |ω − ω_ref| over steady state (``*_run`` keys: whole run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control import compiled as CC
from control_core.control.cascade import CascadeController
from control_core.control.design import design_cascade
from control_core.errors import ConfigError
from control_core.monitor.compiled import CompiledMonitor
from control_core.monitor.detector import CHANNEL, Cause, DetectorSettings
from control_core.monitor.online import OnlineMonitor
from control_core.monitor.predictor import StackedPredictor
from control_core.ops import FloatOps
from control_core.plant.faults import FaultSpec
from control_core.plant.model import SimulatedPlant
from control_core.recipe import Recipe
from control_core.setpoints import SetpointGenerator

TRACE_FIELDS = (
    "t_s", "tension_true_n", "tension_meas_n", "tension_est_n", "tension_ref_n", "omega_u_rad_s",
    "omega_r_rad_s", "omega_u_est_rad_s", "omega_r_est_rad_s", "omega_u_ref_rad_s", "omega_r_ref_rad_s",
    "tau_u_n_m", "tau_r_n_m", "radius_u_m", "radius_r_m", "radius_u_true_m", "radius_r_true_m",
    "line_speed_ref_m_s", "steady",
)


@dataclass
class SimulationResult:
    summary: dict[str, Any]
    trace: dict[str, np.ndarray] = field(default_factory=dict)


def run_simulation(recipe: Recipe, *, duration_s: float | None = None, seed: int = 0, mismatch: float = 0.0,
                   faults: Sequence[FaultSpec] = (), tension_filter: str | None = None,
                   nominal: P.PlantParams | None = None, keep_trace: bool = False,
                   predictor: StackedPredictor | None = None, compiled: bool = True) -> SimulationResult:
    """Run one headless closed-loop session and measure it.

    Args:
        recipe: what to run; its yarn defines the nominal plant around which the true plant is drawn.
        nominal: the controller's model when it is not the recipe's nominal one — e.g. an
            identification result (``IdentificationResult.apply_to``); the true plant is unchanged.
        duration_s: run length [s]; default the recipe's total duration (the last set points hold after).
        seed: seeds the true-parameter draw and every noise source.
        mismatch: ±fraction for the true plant parameters around the nominal ones.
        faults: faults to inject (``KIND@T``).
        tension_filter: override of ``recipe.control.tension_filter`` ("raw" = ``--no-kalman``).
        keep_trace: keep per-tick arrays (for plots and tests).
        predictor: the GPR monitor's stacked predictor (``None``: the rule-based checks only).
        compiled: run controller and monitor as the worker does, through the compiled kernels
            (``control.compiled``); ``False``: the Python reference classes (same results, ≈ 2.5×
            slower).
    """
    dt = P.CONTROL_DT_S
    dur = recipe.duration_s if duration_s is None else duration_s
    if not (dur > 0 and math.isfinite(dur)) or dur > 86_400:
        raise ConfigError(f"duration: {dur} s is outside the allowed range 0 < duration ≤ 86400 s")
    for f in faults:
        if f.at_s > dur:
            raise ConfigError(f"fault {f.kind.value}@{f.at_s}: the time is after the end of the run ({dur} s)")
    n_ticks = round(dur / dt)
    rolls = recipe.rolls
    truth_nominal = _with_core(recipe.plant_params(), rolls.core_radius_m)
    nom = _with_core(nominal, rolls.core_radius_m) if nominal is not None else truth_nominal
    t0_n = recipe.profile[0].tension_n
    plant = SimulatedPlant(truth_nominal, seed=seed, mismatch=mismatch, radius_u_m=rolls.unwinder_radius_m,
                           radius_r_m=rolls.rewinder_radius_m, tension0_n=t0_n)
    for f in faults:
        plant.inject_fault(f)
    design = design_cascade(nom, recipe.control, dt, tension_filter)
    start = {"radius_u0_m": rolls.unwinder_radius_m, "radius_r0_m": rolls.rewinder_radius_m, "tension0_n": t0_n}
    settings = detector_settings(recipe, predictor, nom)
    monitored = recipe.monitor.enabled
    # the worker's compiled kernels where the design has them (control.compiled), else the reference classes
    ctl: CascadeController | CC.CompiledCascade
    mon: OnlineMonitor | CompiledMonitor
    if compiled and CC.supports(design):
        ctl = CC.CompiledCascade(design, **start)
        mon = CompiledMonitor(predictor, settings, dt)
        kernel_args = ctl.kernel_args(mon)
        cst, ccfg = ctl.st, ctl.cfg
    else:
        ctl = CascadeController(design, ops=FloatOps, **start)
        mon = OnlineMonitor(predictor, settings, FloatOps, dt_s=dt)
    sp = SetpointGenerator(recipe)
    tr = {k: np.empty(n_ticks) for k in TRACE_FIELDS}
    st = plant.state
    sim = plant.sim
    enabled = 1.0
    trip_tick = -1
    inv_len = 1.0 / nom.span_length_m
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        t = k * dt
        sample_u, sample_r, y = st.counts_u, st.counts_r, st.loadcell_n
        t_sp, v_sp, a_sp = sp.at(t, ctl.radius_r)
        if isinstance(ctl, CC.CompiledCascade):
            tau_u, tau_r, tripped = CC.control_and_monitor(k, monitored, cst, ccfg, sample_u, sample_r, y, t_sp, v_sp,
                                                           a_sp, enabled, *kernel_args)
        else:
            tau_u, tau_r = ctl.step(sample_u, sample_r, y, t_sp, v_sp, a_sp, enabled)
            tripped = monitored and isinstance(mon, OnlineMonitor) and mon.observe(
                k, ctl, y, sample_u, sample_r, t_sp, v_sp, tau_u, tau_r, inv_len)
        if tripped:
            # safety gate: a latched trip zeroes both torque commands on the tick it is declared
            if trip_tick < 0:
                trip_tick = k
            tau_u = tau_r = 0.0
            enabled = 0.0
        sim.step(tau_u, tau_r)
        # record the state the commands produced, against the references they were computed for
        tr["t_s"][k] = t
        tr["tension_true_n"][k] = st.span_n if st.span_n > 0.0 else 0.0
        tr["tension_meas_n"][k] = y
        tr["tension_est_n"][k] = ctl.tension_est
        tr["tension_ref_n"][k] = t_sp
        tr["omega_u_rad_s"][k] = st.omega_u
        tr["omega_r_rad_s"][k] = st.omega_r
        tr["omega_u_est_rad_s"][k] = ctl.omega_u
        tr["omega_r_est_rad_s"][k] = ctl.omega_r
        tr["omega_u_ref_rad_s"][k] = ctl.omega_ref_u
        tr["omega_r_ref_rad_s"][k] = ctl.omega_ref_r
        tr["tau_u_n_m"][k] = tau_u
        tr["tau_r_n_m"][k] = tau_r
        tr["radius_u_m"][k] = ctl.radius_u
        tr["radius_r_m"][k] = ctl.radius_r
        tr["radius_u_true_m"][k] = st.radius_u
        tr["radius_r_true_m"][k] = st.radius_r
        tr["line_speed_ref_m_s"][k] = v_sp
    wall = time.perf_counter() - wall0
    steady = ~sp.settling_mask(tr["t_s"])
    tr["steady"] = steady.astype(float)
    summary = _summary(recipe, tr, steady, dur, dt, n_ticks, seed, wall, faults)
    if monitored:
        _fill_trip(summary, mon, trip_tick, dt, faults, tr)
    return SimulationResult(summary=summary, trace=tr if keep_trace else {})


def _with_core(nom: P.PlantParams, core_m: float) -> P.PlantParams:
    return replace(nom, core_radius_m=core_m)



def _summary(recipe: Recipe, tr: dict[str, np.ndarray], steady: np.ndarray, dur: float, dt: float,
             n_ticks: int, seed: int, wall: float, faults: Sequence[FaultSpec]) -> dict[str, Any]:
    first_fault = min((f.at_s for f in faults), default=math.inf)
    healthy = tr["t_s"] < first_fault
    ss = steady & healthy
    e_t = tr["tension_true_n"] - tr["tension_ref_n"]
    e_u = tr["omega_u_rad_s"] - tr["omega_u_ref_rad_s"]
    e_r = tr["omega_r_rad_s"] - tr["omega_r_ref_rad_s"]

    def mx(x: np.ndarray, mask: np.ndarray) -> float:
        return float(np.max(np.abs(x[mask]))) if mask.any() else math.nan

    rms = float(np.sqrt(np.mean(e_t[ss] ** 2))) if ss.any() else math.nan
    return {
        "duration_s": dur, "dt_s": dt, "ticks": n_ticks, "seed": seed, "recipe": recipe.name,
        "wall_s": round(wall, 4), "realtime_factor": round(dur / wall, 2) if wall > 0 else math.inf,
        "tension": {"steady_state_max_abs_error_n": mx(e_t, ss), "rms_error_n": rms,
                    "overshoot_pct": _overshoot_pct(tr, healthy)},
        "velocity": {"unwinder_max_abs_error_rad_s": mx(e_u, ss), "rewinder_max_abs_error_rad_s": mx(e_r, ss),
                     "unwinder_max_abs_error_run_rad_s": mx(e_u, healthy),
                     "rewinder_max_abs_error_run_rad_s": mx(e_r, healthy)},
        "steady_state_fraction": float(ss.mean()) if n_ticks else 0.0,
        "trip": {"tripped": False, "at_s": None, "channel": None, "fault_kind": None,
                 "torque_zero_after_ticks": None},
        "faults": [{"kind": f.kind.value, "injected_at_s": f.at_s, "detected_at_s": None, "delay_ticks": None,
                    "isolated_as": None} for f in faults],
        "false_alarms": 0,
    }


def _overshoot_pct(tr: dict[str, np.ndarray], healthy: np.ndarray) -> float:
    """Largest overshoot past a new tension set point, in % of the step (steps ≥ 0.05 N)."""
    ref, t_true, t = tr["tension_ref_n"], tr["tension_true_n"], tr["t_s"]
    worst = 0.0
    d_ref = np.diff(ref)
    moving = np.abs(d_ref) > 1e-12
    if not moving.any():
        return 0.0
    # ramps: contiguous runs of a moving reference
    edges = np.flatnonzero(np.diff(moving.astype(int)))
    starts = [0] if moving[0] else []
    starts += [int(i) + 1 for i in edges if not moving[i]]
    for s in starts:
        end = s
        while end < len(moving) and moving[end]:
            end += 1
        before, after = ref[s], ref[end]
        step = after - before
        if abs(step) < 0.05:
            continue
        window = (t >= t[end]) & (t < t[end] + 2.0) & healthy
        if not window.any():
            continue
        excess = (t_true[window] - after) * math.copysign(1.0, step)
        worst = max(worst, float(np.max(excess)) / abs(step) * 100.0)
    return max(worst, 0.0)


def detector_settings(recipe: Recipe, predictor: StackedPredictor | None,
                      nominal: P.PlantParams | None = None) -> DetectorSettings:
    """Detector settings from the recipe's monitor and limits (z from the confidence)."""
    m, lim = recipe.monitor, recipe.limits
    nom = nominal or _with_core(recipe.plant_params(), recipe.rolls.core_radius_m)
    return DetectorSettings(z=m.z, consecutive=m.consecutive_samples, web_break_tension_n=lim.web_break_tension_n,
                            web_break_ticks=max(1, round(lim.web_break_delay_s / P.CONTROL_DT_S)),
                            gpr_enabled=predictor is not None, nominal=nom)


def _fill_trip(summary: dict[str, Any], mon: OnlineMonitor | CompiledMonitor, trip_tick: int, dt: float,
               faults: Sequence[FaultSpec], tr: dict[str, np.ndarray]) -> None:
    det = mon.detector
    if trip_tick < 0:
        return
    at_s = trip_tick * dt
    cause = Cause(int(det.cause))
    kind = det.isolation()
    tau_zero = np.flatnonzero((tr["tau_u_n_m"][trip_tick:] == 0.0) & (tr["tau_r_n_m"][trip_tick:] == 0.0))
    summary["trip"] = {"tripped": True, "at_s": round(at_s, 6), "channel": CHANNEL[cause], "cause": cause.name.lower(),
                       "fault_kind": kind, "torque_zero_after_ticks": int(tau_zero[0]) if tau_zero.size else None}
    first = min((f.at_s for f in faults), default=math.inf)
    summary["false_alarms"] = 1 if at_s < first else 0
    for f in summary["faults"]:
        if at_s >= f["injected_at_s"] and at_s >= first:
            f["detected_at_s"] = round(at_s, 6)
            f["delay_ticks"] = round((at_s - f["injected_at_s"]) / dt)
            f["isolated_as"] = kind
