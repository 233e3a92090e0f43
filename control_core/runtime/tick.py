"""The worker's tick and its line state machine (DESIGN.md §1).

One tick: **sense → estimate → monitor → control → safety gate → actuate → publish**, then the
commands queued since the last tick are applied (at the tick boundary) and acknowledged.

States (``LineState``)::

    IDLE ──start──▶ RUNNING ──profile ends / stop──▶ STOPPING ──speed 0──▶ IDLE
      ▲                │  any trip (monitor, e-stop, watchdog, deadline, plant I/O)
      └────reset────── TRIPPED ◀──────────────────────────────────────────┘

In IDLE and TRIPPED both torque commands are zero every tick (the estimators keep running so the
HMI still sees live measurements). A trip is latched: only ``reset`` clears it, and the supervisor
allows that only once the trip's alarms are acknowledged. Trip causes beyond the detector's
(``monitor.detector.Cause``) are ``ESTOP``, ``SUPERVISOR_LOST``, ``DEADLINE`` and ``PLANT_IO``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control import compiled as CC
from control_core.control.cascade import CascadeController
from control_core.control.design import design_cascade
from control_core.errors import ConfigError, R2RError
from control_core.monitor.compiled import DET_RES, CompiledDetector, CompiledMonitor
from control_core.monitor.detector import CHANNEL, Cause
from control_core.monitor.online import OnlineMonitor, monitor_values
from control_core.monitor.predictor import StackedPredictor
from control_core.ops import FloatOps
from control_core.plant.base import Plant
from control_core.plant.faults import FaultKind, FaultSpec
from control_core.recipe import TORQUE_BUDGET, Recipe, parse_recipe, torque_needed_n_m
from control_core.runtime.telemetry import TELEMETRY_DTYPE, LineState
from control_core.setpoints import SetpointGenerator
from control_core.simulate import detector_settings


class RuntimeCause(IntEnum):
    """First-out codes of trips that do not come from the fault detector (detector codes are < 20)."""

    ESTOP = 20
    SUPERVISOR_LOST = 21
    DEADLINE = 22
    PLANT_IO = 23


STOP_DECEL_M_S2 = 0.5
"""Line deceleration of a controlled stop (and of the end of a profile)."""
STOP_HOLD_S = 0.5
"""Time at standstill, tension held, before a stopping line is IDLE."""
POST_TRIP_S = 5.0
"""Telemetry after a trip still belongs to the tripped run for this long (the coast-down is evidence)."""


def cause_text(code: int, detector: Any = None, values: dict[str, float] | None = None) -> str:
    """The first-out cause in an operator's words, with the values that matter."""
    v = values or {}
    t, t_ref = v.get("tension_meas_n", math.nan), v.get("tension_ref_n", math.nan)
    if code == RuntimeCause.ESTOP:
        return "Emergency stop pressed"
    if code == RuntimeCause.SUPERVISOR_LOST:
        return "Supervisor heartbeat lost: the control worker stopped the line"
    if code == RuntimeCause.DEADLINE:
        return "Control loop missed its deadline repeatedly: line stopped"
    if code == RuntimeCause.PLANT_IO:
        return "Plant I/O failed: drives set to zero"
    kind = detector.isolation() if detector is not None else "unknown"
    c = Cause(code)
    if kind == "yarn_break":
        return f"Yarn break detected: tension {t:.2f} N, expected {t_ref:.2f} N"
    if kind == "loadcell_stuck":
        return f"Load cell frozen at {t:.3f} N"
    if kind == "loadcell_drift":
        return f"Load cell drifting: it disagrees with the encoders' kinematics (reading {t:.2f} N)"
    if kind.startswith("encoder_loss"):
        roll = "unwinder" if kind.endswith("unwinder") else "rewinder"
        return f"Encoder lost on the {roll}: counts stopped while the roll was turning"
    if kind.endswith("power_loss"):
        roll = "Unwinder" if kind.startswith("unwinder") else "Rewinder"
        return f"{roll} drive power loss suspected ({CHANNEL.get(c, 'monitor')} residual out of band)"
    return f"Fault monitor tripped on {CHANNEL.get(c, 'monitor')}"


RUNTIME_KINDS = {RuntimeCause.ESTOP: "estop", RuntimeCause.SUPERVISOR_LOST: "supervisor_lost",
                 RuntimeCause.DEADLINE: "deadline", RuntimeCause.PLANT_IO: "plant_io"}


def trip_kind(code: int, detector: Any) -> str:
    """The trip's kind as the service names its alarms: the isolated fault kind (DESIGN.md §3.1) for
    a monitor trip, ``monitor_trip`` when isolation has no kind for it, else the runtime cause."""
    if code in RUNTIME_KINDS:
        return RUNTIME_KINDS[RuntimeCause(code)]
    kind = detector.isolation() if detector is not None else "none"
    return "monitor_trip" if kind in ("none", "unknown") else str(kind)


@dataclass(frozen=True)
class TickSettings:
    """Worker settings fixed at start-up."""

    dt_s: float = P.CONTROL_DT_S
    supervisor_timeout_s: float = 0.5
    max_consecutive_misses: int = 5
    simulated: bool = True
    compiled: bool = True
    """Run estimate → control → monitor as one numba-compiled call (``control.compiled``); ``False`` runs
    the Python reference classes (the same equations, ~3× slower)."""


class LineTick:
    """State machine + the one-tick pipeline over pre-allocated state.

    Args:
        plant_factory: ``plant_factory(recipe | None, seed, mismatch) -> Plant``; called at start-up
            (``None``: the idle line) and, on the simulator, at every start (a fresh roll pair with the
            recipe's radii). On hardware it returns the same open card every time.
        predictor: the GPR monitor (``None``: rules only).
        publish: ``publish(record)`` — the telemetry ring's ``write``.
    """

    def __init__(self, plant_factory: Callable[[Recipe | None, int, float], Plant], *,
                 predictor: StackedPredictor | None, publish: Callable[[np.ndarray], Any],
                 settings: TickSettings | None = None) -> None:
        self.cfg = settings or TickSettings()
        self.plant_factory = plant_factory
        self.predictor = predictor
        self.publish = publish
        self.plant: Plant = plant_factory(None, 0, 0.0)
        self.state = LineState.IDLE
        self.tick = 0
        self.run_id = 0
        self.run_t0_tick = 0
        self.recipe: Recipe | None = None
        self.recipe_version = 0
        self.trip_code = 0
        self.trip_tick = -1
        self.trip_text = ""
        self.trip_kind = ""
        self.end_reason = ""
        self.record = np.zeros((), dtype=TELEMETRY_DTYPE)
        self.record["tension_true_n"] = math.nan
        self.override: tuple[float, float, float, float, float, float] | None = None
        self.stop_from: tuple[float, float, float] | None = None
        self._idle_controller()
        if self.compiled:
            self._warm_up()

    # --- set-up --------------------------------------------------------------------------------
    def _idle_controller(self) -> None:
        from control_core.recipe import builtin_recipe

        r = self.recipe or builtin_recipe("paper-fig9")
        self._build(r)

    def _build(self, r: Recipe) -> None:
        nominal = replace(r.plant_params(), core_radius_m=r.rolls.core_radius_m)
        design = design_cascade(nominal, r.control, self.cfg.dt_s)
        start = {"radius_u0_m": r.rolls.unwinder_radius_m, "radius_r0_m": r.rolls.rewinder_radius_m,
                 "tension0_n": r.profile[0].tension_n}
        predictor = self.predictor if r.monitor.enabled else None
        settings = detector_settings(r, self.predictor)
        self.compiled = self.cfg.compiled and CC.supports(design)
        self.ctl: CascadeController | CC.CompiledCascade
        self.monitor: OnlineMonitor | CompiledMonitor
        if self.compiled:
            self.ctl = ctl = CC.CompiledCascade(design, **start)
            self.monitor = mon = CompiledMonitor(predictor, settings, self.cfg.dt_s)
            self._kernel_args = ctl.kernel_args(mon)
        else:
            self.ctl = CascadeController(design, ops=FloatOps, **start)
            self.monitor = OnlineMonitor(predictor, settings, FloatOps, dt_s=self.cfg.dt_s)
        self.sp = SetpointGenerator(r)
        self.duration_s = r.duration_s
        self.inv_len = 1.0 / nominal.span_length_m
        self.last_sp = (r.profile[0].tension_n, 0.0, 0.0)

    def _warm_up(self) -> None:
        """Compile the tick's kernel (or load it from numba's on-disk cache) before the first real tick,
        on copies of the state so nothing of the line changes."""
        if not isinstance(self.ctl, CC.CompiledCascade):
            return
        args: tuple[Any, ...] = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in self._kernel_args)
        CC.control_and_monitor(0, True, self.ctl.st.copy(), self.ctl.cfg, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 1.0, *args)

    # --- commands (applied between ticks) ------------------------------------------------------
    def start(self, payload: dict[str, Any]) -> str:
        if self.state is not LineState.IDLE:
            raise ConfigError(f"start refused: the line is {self.state.name.lower()}"
                              + (" — reset the trip first" if self.state is LineState.TRIPPED else ""))
        recipe = parse_recipe(payload["recipe"])
        run_id = int(payload.get("run_id", 0))
        if run_id <= 0:
            raise ConfigError(f"run_id: {run_id} must be a positive integer")
        self.recipe, self.recipe_version = recipe, int(payload.get("version", 1))
        self.plant.zero_outputs()
        self.plant = self.plant_factory(recipe, int(payload.get("seed", run_id)), float(payload.get("mismatch", 0.0)))
        self._build(recipe)
        self.run_id, self.run_t0_tick = run_id, self.tick
        self.override = self.stop_from = None
        self.trip_code, self.trip_text, self.trip_kind, self.end_reason = 0, "", "", ""
        self.state = LineState.RUNNING
        return f"run {run_id} started with {recipe.name} v{self.recipe_version}"

    def stop(self) -> str:
        if self.state is not LineState.RUNNING:
            raise ConfigError(f"stop refused: the line is {self.state.name.lower()}")
        self._begin_stop("stopped")
        return "controlled stop"

    def estop(self) -> str:
        self.trip(RuntimeCause.ESTOP)
        return "emergency stop: torque zero"

    def reset(self) -> str:
        if self.state is not LineState.TRIPPED:
            raise ConfigError(f"reset refused: the line is {self.state.name.lower()}, not tripped")
        self.monitor.detector.reset()
        self.state = LineState.IDLE
        self.trip_code, self.trip_text, self.trip_kind = 0, "", ""
        return "trip reset: line idle"

    def setpoint(self, payload: dict[str, Any]) -> str:
        if self.state is not LineState.RUNNING or self.recipe is None:
            raise ConfigError(f"setpoint refused: the line is {self.state.name.lower()}, not running")
        t_now, v_now, _ = self.last_sp
        tension = float(payload.get("tension_n", t_now))
        speed = float(payload.get("line_speed_m_s", v_now))
        ramp = float(payload.get("ramp_s", 1.0))
        lim = self.recipe.limits
        if not P.LOADCELL_MIN_N <= tension <= min(P.LOADCELL_MAX_N, lim.tension_high_n):
            high = min(P.LOADCELL_MAX_N, lim.tension_high_n)
            raise ConfigError(f"tension_n = {tension}: must be within {P.LOADCELL_MIN_N}–{high} N "
                              "(load cell range and the recipe's tension_high_n)")
        r_min = min(self.ctl.radius_u, self.ctl.radius_r)
        if abs(speed) > P.SPEED_LIMIT_RAD_S * r_min:
            raise ConfigError(f"line_speed_m_s = {speed}: above {P.SPEED_LIMIT_RAD_S * r_min:.2f} m/s, the 3000 rpm "
                              f"limit at the current radius {r_min:.4f} m")
        nominal = self.ctl.d.nominal
        for roll, radius in (("unwinder", self.ctl.radius_u), ("rewinder", self.ctl.radius_r)):
            need = torque_needed_n_m(nominal, roll, radius, 0.0, abs(speed), tension)
            if need > TORQUE_BUDGET * P.TORQUE_LIMIT_N_M:
                raise ConfigError(f"line_speed_m_s = {speed}, tension_n = {tension}: the {roll} would need "
                                  f"{need:.2f} N·m at radius {radius:.4f} m, above {TORQUE_BUDGET:.0%} of the "
                                  f"{P.TORQUE_LIMIT_N_M} N·m drive limit")
        if not 0.0 <= ramp <= 600.0:
            raise ConfigError(f"ramp_s = {ramp}: must be within 0–600 s")
        t0 = (self.tick - self.run_t0_tick) * self.cfg.dt_s
        self.override = (t0, max(ramp, abs(speed - v_now) / STOP_DECEL_M_S2 if speed != v_now else ramp),
                         t_now, tension, v_now, speed)
        return f"set point: {tension} N, {speed} m/s over {ramp} s"

    def inject_fault(self, payload: dict[str, Any]) -> str:
        if not getattr(self.plant, "supports_fault_injection", False):
            raise ConfigError("fault injection refused: the plant is real hardware")
        kind = FaultKind(str(payload.get("kind")))
        at = max(float(payload.get("at_s", 0.0)), 0.0)
        t_plant = self.plant.sense().t_s
        self.plant.inject_fault(FaultSpec(kind, t_plant + at))
        return f"{kind.value} injected"

    def trip(self, code: int, values: dict[str, float] | None = None) -> None:
        if self.state is LineState.TRIPPED:
            return
        self.trip_code = int(code)
        self.trip_tick = self.tick
        self.trip_text = cause_text(int(code), self.monitor.detector, values)
        self.trip_kind = trip_kind(int(code), self.monitor.detector)
        self.state = LineState.TRIPPED
        self.end_reason = "tripped"
        self.plant.zero_outputs()

    def _begin_stop(self, reason: str) -> None:
        t, v, _ = self.last_sp
        self.stop_from = ((self.tick - self.run_t0_tick) * self.cfg.dt_s, t, v)
        self.end_reason = reason
        self.state = LineState.STOPPING

    # --- set points -----------------------------------------------------------------------------
    def _setpoints(self, t_run: float) -> tuple[float, float, float]:
        if self.stop_from is not None:
            t0, tension, v0 = self.stop_from
            dur = abs(v0) / STOP_DECEL_M_S2
            if t_run - t0 >= dur:
                return tension, 0.0, 0.0
            return tension, v0 - math.copysign(STOP_DECEL_M_S2, v0) * (t_run - t0), -math.copysign(STOP_DECEL_M_S2, v0)
        if self.override is not None:
            t0, ramp, ta, tb, va, vb = self.override
            f = 1.0 if ramp <= 0 else min(max((t_run - t0) / ramp, 0.0), 1.0)
            accel = (vb - va) / ramp if 0 < f < 1 and ramp > 0 else 0.0
            return ta + f * (tb - ta), va + f * (vb - va), accel
        return self.sp.at(t_run, self.ctl.radius_r)

    # --- the tick -------------------------------------------------------------------------------
    def step(self, lateness_us: float = 0.0, compute_prev_us: float = 0.0) -> None:
        """One tick of the pipeline (module docstring); never leaves torque on after a trip."""
        k = self.tick
        try:
            sample = self.plant.sense()
        except R2RError:
            self.trip(RuntimeCause.PLANT_IO)
            self._publish_idle(k, lateness_us, compute_prev_us)
            self.tick += 1
            return
        running = self.state in (LineState.RUNNING, LineState.STOPPING)
        t_run = (k - self.run_t0_tick) * self.cfg.dt_s
        t_sp, v_sp, a_sp = self._setpoints(t_run) if running else (self.last_sp[0], 0.0, 0.0)
        ctl = self.ctl
        values: dict[str, float] | None = None
        if isinstance(ctl, CC.CompiledCascade):
            tau_u, tau_r, tripped = CC.control_and_monitor(
                k - self.run_t0_tick, running, ctl.st, ctl.cfg, float(sample.counts_u), float(sample.counts_r),
                sample.loadcell_n, t_sp, v_sp, a_sp, 1.0 if running else 0.0, *self._kernel_args)
        else:
            tau_u, tau_r = ctl.step(sample.counts_u, sample.counts_r, sample.loadcell_n, t_sp, v_sp, a_sp,
                                    1.0 if running else 0.0)
            tripped = running and isinstance(self.monitor, OnlineMonitor) and self.monitor.observe(
                k - self.run_t0_tick, ctl, sample.loadcell_n, sample.counts_u, sample.counts_r, t_sp, v_sp, tau_u,
                tau_r, self.inv_len)
        if tripped:
            values = monitor_values(ctl, sample.loadcell_n, t_sp, v_sp, tau_u, tau_r)
            self.trip(int(self.monitor.detector.cause), values)
        # safety gate: nothing but RUNNING/STOPPING may drive the rolls
        if self.state not in (LineState.RUNNING, LineState.STOPPING):
            tau_u = tau_r = 0.0
        try:
            self.plant.actuate(tau_u, tau_r)
        except R2RError:
            self.trip(RuntimeCause.PLANT_IO, values)
            tau_u = tau_r = 0.0
        self.last_sp = (t_sp, v_sp, a_sp)
        if self.state is LineState.RUNNING and self.stop_from is None and self.override is None \
                and self.recipe is not None and t_run >= self.duration_s:
            self._begin_stop("completed")
        if self.state is LineState.STOPPING and self.stop_from is not None and v_sp == 0.0 \
                and t_run - self.stop_from[0] >= abs(self.stop_from[2]) / STOP_DECEL_M_S2 + STOP_HOLD_S:
            self.state = LineState.IDLE
        self._fill(k, sample.loadcell_n, t_sp, v_sp, tau_u, tau_r, lateness_us, compute_prev_us)
        self.publish(self.record)
        self.tick += 1

    def _fill(self, k: int, y: float, t_sp: float, v_sp: float, tau_u: float, tau_r: float, lateness_us: float,
              compute_us: float) -> None:
        """Write this tick's record in one assignment (field order of ``TELEMETRY_DTYPE``)."""
        c, det = self.ctl, self.monitor.detector
        st = getattr(self.plant, "state", None)
        in_run = self.state in (LineState.RUNNING, LineState.STOPPING) or (
            self.state is LineState.TRIPPED and k - self.trip_tick < POST_TRIP_S / self.cfg.dt_s)
        if isinstance(c, CC.CompiledCascade) and isinstance(det, CompiledDetector):
            # one conversion each instead of a property read per field
            _, w_u, w_r, _, _, w_ref_u, w_ref_r, _, _, r_u, r_r, t_est = c.vals.tolist()
            rt = det.st[DET_RES: DET_RES + 6].tolist()  # residuals, then thresholds
        else:
            t_est, w_u, w_r, w_ref_u, w_ref_r = c.tension_est, c.omega_u_meas, c.omega_r_meas, c.omega_ref_u, \
                c.omega_ref_r
            r_u, r_r = c.radius_u, c.radius_r
            rt = [*det.residual, *det.threshold]
        self.record[()] = (
            k, k * self.cfg.dt_s, y, t_est, t_sp,
            st.tension_n(FloatOps) if st is not None else math.nan,
            w_u, w_r, w_ref_u, w_ref_r, tau_u, tau_r, r_u, r_r,
            v_sp, rt[0], rt[1], rt[2], rt[3], rt[4], rt[5], int(self.state),
            (1 << self.trip_code) if 0 < self.trip_code < 32 else 0, compute_us, lateness_us,
            self.run_id if in_run else 0)

    def _publish_idle(self, k: int, lateness_us: float, compute_us: float) -> None:
        self.record["tick"] = k
        self.record["state"] = int(self.state)
        self.record["tau_u_n_m"] = self.record["tau_r_n_m"] = 0.0
        self.record["lateness_us"] = lateness_us
        self.record["compute_us"] = compute_us
        self.publish(self.record)
