"""Simulated R2R plant: two rolls, a yarn span, a load cell and two quadrature encoders.

Physics (PAPER-NOTES "Plant model", positive speeds = forward line direction for both rolls)::

    τ̇_i   = (sat(τ_cmd,i)·power_i − τ_i) / τ_drive                        drive current-loop lag
    J_u(R_u)·ω̇_u = τ_u − B_u·ω_u − τc_u·sgn(ω_u) + T·R_u                   yarn pulls the unwinder
    J_r(R_r)·ω̇_r = τ_r − B_r·ω_r − τc_r·sgn(ω_r) − T·R_r                   yarn holds the rewinder
    J(R)  = J_core + (π/2)·ρ·W·(R⁴ − R_core⁴)                               physical inertia law
    ṡ     = k_s·(R_r·ω_r − R_u·ω_u) − (v_take / L_s)·T,  T = max(s, 0)     elastic span + transport
    Ṙ_u   = −(c/2)·ω_u,  Ṙ_r = +(c/2)·ω_r,  c = t²/(π·W)                   wound length (R² = R₀² ∓ c·l)

``s`` is the span's elastic state in newtons; ``s < 0`` is slack (the yarn carries no compression).
``v_take`` is the surface speed of the roll that takes yarn up (the rewinder forward, the unwinder in
reverse): material enters the span unstretched from the paying-out package (T_in = 0), so a steady
tension needs the take-up surface to run faster by the strain, ``v_r − v_u = v_r·T/(k_s·L_s)``.
Coulomb friction (and a holding brake) is applied as a velocity-domain clamp after the smooth part,
so a roll sticks at rest under a torque below break-away instead of chattering.

Integration: ``n_sub`` semi-implicit Euler sub-steps per 1 ms control tick (default 2, 0.5 ms); the
drive lag is discretised exactly for the held command. The fastest mode (torque lag 0.5 ms) is handled
exactly; the mechanical modes are below 20 rad/s, two orders under the sub-step's Nyquist.

Measurements at the end of every tick: encoder counts ``floor(θ·10000/2π)``; load-cell reading ::

    y = g·T + σ·n[k] + a_v·(sin θ_u + sin θ_r) + a_h·sin(2π·50·t + φ) + bias,   quantised to the ADC LSB

Faults (DESIGN.md §3.1) act from their injection time on: a yarn break cuts the span for good; a
power loss removes the drive torque (the roll coasts, or a holding brake engages after a delay); a
stuck load cell freezes its last reading; a drifting one adds a bias ramp; a lost encoder stops counting.

The same code runs one session on floats and many on arrays (leading session axis): see
``control_core.ops``. Each session owns a ``numpy.random.Generator`` seeded from its own seed, drawn
in a fixed order (mismatch → hum phase → noise blocks), so session ``i`` of a batch equals the single
session with the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from control_core import params as P
from control_core.errors import ConfigError
from control_core.ops import ArrayOps, FloatOps, Ops
from control_core.plant.base import Plant, Sample
from control_core.plant.faults import FaultKind, FaultSpec

NOISE_BLOCK = 4096
TWO_PI = 2.0 * math.pi


@dataclass
class Resolved:
    """Per-session constants of the physics, as floats (one session) or arrays (batch)."""

    j_core_u: Any
    j_core_r: Any
    material: Any  # (π/2)·ρ·W  [kg/m²]
    core_r4: Any
    b_u: Any
    b_r: Any
    coul_u: Any
    coul_r: Any
    k_s: Any
    inv_len: Any
    half_c: Any
    core: Any
    drive_alpha: Any  # 1 − exp(−h/τ_drive)
    lc_gain: Any


def resolve(params: list[P.PlantParams], h_s: float, ops: Ops) -> Resolved:
    def col(f: Any) -> Any:
        vals = [float(f(p)) for p in params]
        return vals[0] if ops is FloatOps else np.array(vals)

    return Resolved(
        j_core_u=col(lambda p: p.j_core_u_kg_m2), j_core_r=col(lambda p: p.j_core_r_kg_m2),
        material=col(lambda p: 0.5 * math.pi * p.package_density_kg_m3 * p.winding_width_m),
        core_r4=col(lambda p: p.core_radius_m**4), b_u=col(lambda p: p.b_u_n_m_s),
        b_r=col(lambda p: p.b_r_n_m_s), coul_u=col(lambda p: p.coulomb_u_n_m),
        coul_r=col(lambda p: p.coulomb_r_n_m), k_s=col(lambda p: p.span_stiffness_n_per_m),
        inv_len=col(lambda p: 1.0 / p.span_length_m), half_c=col(lambda p: 0.5 * p.wound_area_rate_m),
        core=col(lambda p: p.core_radius_m), drive_alpha=col(lambda p: 1.0 - math.exp(-h_s / p.drive_lag_s)),
        lc_gain=col(lambda p: p.loadcell_gain),
    )


class State:
    """Plant state (floats or arrays). Angles in rad, speeds in rad/s, torques in N·m, span in N."""

    __slots__ = (
        "brake_r", "brake_u", "broken", "counts_r", "counts_u", "drift_bias_n", "drift_rate_n_s", "enc_lost_r",
        "enc_lost_u", "loadcell_n", "omega_r", "omega_u", "power_r", "power_u", "radius_r", "radius_u",
        "span_n", "stuck", "t_s", "tau_r", "tau_u", "theta_r", "theta_u",
    )

    def __init__(self, zero: Any, radius_u: Any, radius_r: Any, tension_n: Any) -> None:
        self.t_s = 0.0
        self.omega_u = zero + 0.0
        self.omega_r = zero + 0.0
        self.theta_u = zero + 0.0
        self.theta_r = zero + 0.0
        self.tau_u = zero + 0.0
        self.tau_r = zero + 0.0
        self.span_n = zero + tension_n
        self.radius_u = zero + radius_u
        self.radius_r = zero + radius_r
        self.broken = zero + 0.0
        self.power_u = zero + 1.0
        self.power_r = zero + 1.0
        self.brake_u = zero + 0.0
        self.brake_r = zero + 0.0
        self.enc_lost_u = zero + 0.0
        self.enc_lost_r = zero + 0.0
        self.stuck = zero + 0.0
        self.drift_rate_n_s = zero + 0.0
        self.drift_bias_n = zero + 0.0
        self.counts_u = zero + 0.0
        self.counts_r = zero + 0.0
        self.loadcell_n = zero + 0.0

    def tension_n(self, ops: Ops) -> Any:
        """True span tension [N]."""
        return ops.maximum(self.span_n, 0.0) * (1.0 - self.broken)


def integrate_tick(s: State, c: Resolved, tau_u_cmd: Any, tau_r_cmd: Any, brake_torque: tuple[Any, Any],
                   ops: Ops, n_sub: int, h: float) -> None:
    """Advance the physics by ``n_sub`` sub-steps of ``h`` seconds under held torque commands.

    Semi-implicit Euler: speeds from the old tension, then angles, span and radii from the new speeds;
    Coulomb friction and brakes as a velocity clamp ``ω ← sgn(ω)·max(|ω| − h·τc/J, 0)``.
    """
    lim = P.TORQUE_LIMIT_N_M
    cmd_u = ops.clip(tau_u_cmd, -lim, lim) * s.power_u
    cmd_r = ops.clip(tau_r_cmd, -lim, lim) * s.power_r
    tau_u, tau_r, wu, wr = s.tau_u, s.tau_r, s.omega_u, s.omega_r
    th_u, th_r, span, ru, rr = s.theta_u, s.theta_r, s.span_n, s.radius_u, s.radius_r
    k_eff = c.k_s * (1.0 - s.broken)
    # with no yarn through the span (broken / unthreaded) nothing is pulled off or wound on: radii hold
    half_c = c.half_c * (1.0 - s.broken)
    stick_u = c.coul_u + s.brake_u * brake_torque[0]
    stick_r = c.coul_r + s.brake_r * brake_torque[1]
    alpha = c.drive_alpha
    for _ in range(n_sub):
        tau_u = tau_u + (cmd_u - tau_u) * alpha
        tau_r = tau_r + (cmd_r - tau_r) * alpha
        tension = ops.maximum(span, 0.0)
        ru2 = ru * ru
        rr2 = rr * rr
        j_u = c.j_core_u + c.material * (ru2 * ru2 - c.core_r4)
        j_r = c.j_core_r + c.material * (rr2 * rr2 - c.core_r4)
        wu = wu + h * (tau_u - c.b_u * wu + tension * ru) / j_u
        wr = wr + h * (tau_r - c.b_r * wr - tension * rr) / j_r
        wu = ops.copysign(ops.maximum(ops.fabs(wu) - h * stick_u / j_u, 0.0), wu)
        wr = ops.copysign(ops.maximum(ops.fabs(wr) - h * stick_r / j_r, 0.0), wr)
        vu = ru * wu
        vr = rr * wr
        v_take = ops.maximum(vr, 0.0) + ops.maximum(-vu, 0.0)
        span = span + h * (k_eff * (vr - vu) - v_take * tension * c.inv_len)
        th_u = th_u + h * wu
        th_r = th_r + h * wr
        ru = ops.maximum(ru - half_c * h * wu, c.core)
        rr = ops.maximum(rr + half_c * h * wr, c.core)
    s.tau_u, s.tau_r, s.omega_u, s.omega_r = tau_u, tau_r, wu, wr
    s.theta_u, s.theta_r, s.span_n, s.radius_u, s.radius_r = th_u, th_r, span * (1.0 - s.broken), ru, rr


def measure(s: State, c: Resolved, sensor: P.SensorParams, noise: Any, hum_phase: Any, ops: Ops) -> None:
    """Encoder counts and the load-cell reading at time ``s.t_s`` (see module docstring)."""
    k = sensor.encoder_counts_per_rev / TWO_PI
    s.counts_u = ops.where(s.enc_lost_u > 0.5, s.counts_u, ops.floor(s.theta_u * k))
    s.counts_r = ops.where(s.enc_lost_r > 0.5, s.counts_r, ops.floor(s.theta_r * k))
    tension = s.tension_n(ops)
    y = (c.lc_gain * tension + sensor.noise_std_n * noise
         + sensor.vibration_n * (ops.sin(s.theta_u) + ops.sin(s.theta_r))
         + sensor.hum_n * ops.sin(TWO_PI * sensor.hum_hz * s.t_s + hum_phase) + s.drift_bias_n)
    lsb = sensor.adc_lsb_n
    full = sensor.adc_full_scale_v * sensor.loadcell_n_per_v
    y = ops.clip(ops.floor(y / lsb + 0.5) * lsb, -full, full)
    s.loadcell_n = ops.where(s.stuck > 0.5, s.loadcell_n, y)


class _Noise:
    """Per-session standard-normal noise, drawn in blocks from each session's own generator."""

    def __init__(self, rngs: list[np.random.Generator]) -> None:
        self.rngs = rngs
        self.block = np.empty((len(rngs), NOISE_BLOCK))
        self.pos = NOISE_BLOCK

    def next(self) -> np.ndarray:
        if self.pos == NOISE_BLOCK:
            for i, rng in enumerate(self.rngs):
                self.block[i] = rng.standard_normal(NOISE_BLOCK)
            self.block_t = np.ascontiguousarray(self.block.T)
            self.pos = 0
        col = self.block_t[self.pos]
        self.pos += 1
        return col


class PlantSim:
    """The simulator core for one or many sessions; ``ops`` picks floats or arrays.

    Args:
        seeds: one seed per session (a batch of one on the float path).
        nominal: the nominal machine + yarn; each session's true plant is ``nominal.mismatched``.
        radius_u_m, radius_r_m, tension0_n: initial radii and pre-tension (floats or per-session arrays).
        mismatch: fraction for ``PlantParams.mismatched``.
    """

    def __init__(self, seeds: list[int], nominal: P.PlantParams, *, radius_u_m: Any, radius_r_m: Any,
                 tension0_n: Any, mismatch: float = 0.0, sensor: P.SensorParams | None = None,
                 dt_s: float = P.CONTROL_DT_S, n_sub: int = 2, batched: bool | None = None) -> None:
        if not seeds:
            raise ConfigError("seeds: at least one session is needed")
        if n_sub < 1:
            raise ConfigError(f"n_sub = {n_sub}: must be ≥ 1")
        self.ops: Ops = ArrayOps if (batched or len(seeds) > 1) else FloatOps
        self.n = len(seeds)
        self.dt_s = dt_s
        self.n_sub = n_sub
        self.h = dt_s / n_sub
        self.sensor = sensor or P.SensorParams()
        rngs = [np.random.default_rng(int(sd)) for sd in seeds]
        self.true_params = [nominal.mismatched(mismatch, rng) for rng in rngs]
        phases = [float(rng.uniform(0.0, TWO_PI)) for rng in rngs]
        self._noise = _Noise(rngs)
        self.c = resolve(self.true_params, self.h, self.ops)
        batch = self.ops is ArrayOps
        zero: Any = np.zeros(self.n) if batch else 0.0
        self.hum_phase: Any = np.array(phases) if batch else phases[0]
        self.s = State(zero, radius_u_m, radius_r_m, tension0_n)
        self.tick = 0
        self.brake_torque: tuple[Any, Any] = (zero + 0.0, zero + 0.0)
        self._faults: list[tuple[float, FaultSpec, Any]] = []  # (time, spec, session mask or None)
        self._next_fault_s = math.inf
        self._pending_brakes: list[tuple[float, str, Any, float]] = []
        # one session on floats: the compiled twin of integrate_tick + measure (plant.compiled)
        self._consts: np.ndarray | None = None
        if not batch:
            from control_core.plant.compiled import plant_constants, warm_up

            self._consts = plant_constants(self.c, self.sensor)
            warm_up()
        self._measure()

    # --- faults -------------------------------------------------------------------------------
    def schedule(self, spec: FaultSpec, sessions: Any = None) -> None:
        """Inject ``spec`` at ``spec.at_s`` in the given sessions (a boolean mask; default all)."""
        mask = None if sessions is None else np.asarray(sessions, dtype=bool)
        self._faults.append((spec.at_s, spec, mask))
        self._faults.sort(key=lambda f: f[0])
        self._next_fault_s = self._faults[0][0]

    def _flag(self, name: str, mask: Any, value: float = 1.0) -> None:
        if mask is None:
            setattr(self.s, name, getattr(self.s, name) * 0.0 + value)
        else:
            setattr(self.s, name, np.where(mask, value, getattr(self.s, name)))

    def _apply_due_faults(self) -> None:
        t = self.s.t_s + 1e-12
        while self._faults and self._faults[0][0] <= t:
            _, spec, mask = self._faults.pop(0)
            k = spec.kind
            if k is FaultKind.YARN_BREAK:
                self._flag("broken", mask)
            elif k in (FaultKind.UNWINDER_POWER_LOSS, FaultKind.REWINDER_POWER_LOSS):
                axis = "u" if k is FaultKind.UNWINDER_POWER_LOSS else "r"
                self._flag(f"power_{axis}", mask, 0.0)
                if spec.brake == "hold":
                    self._pending_brakes.append((spec.at_s + spec.brake_delay_s, axis, mask, spec.brake_torque_n_m))
            elif k is FaultKind.LOADCELL_STUCK:
                self._flag("stuck", mask)
            elif k is FaultKind.LOADCELL_DRIFT:
                self._flag("drift_rate_n_s", mask, spec.drift_rate_n_s)
            elif k is FaultKind.ENCODER_LOSS_UNWINDER:
                self._flag("enc_lost_u", mask)
            elif k is FaultKind.ENCODER_LOSS_REWINDER:
                self._flag("enc_lost_r", mask)
        for item in list(self._pending_brakes):
            at, axis, mask, torque = item
            if at <= t:
                self._flag(f"brake_{axis}", mask)
                i = 0 if axis == "u" else 1
                bt = list(self.brake_torque)
                bt[i] = np.where(mask, torque, bt[i]) if mask is not None else bt[i] * 0.0 + torque
                self.brake_torque = (bt[0], bt[1])
                self._pending_brakes.remove(item)
        self._next_fault_s = min([f[0] for f in self._faults] + [b[0] for b in self._pending_brakes],
                                 default=math.inf)

    # --- stepping -----------------------------------------------------------------------------
    def _measure(self) -> None:
        noise = self._noise.next()
        measure(self.s, self.c, self.sensor, noise if self.ops is ArrayOps else float(noise[0]),
                self.hum_phase, self.ops)

    def step(self, tau_u_cmd: Any, tau_r_cmd: Any) -> None:
        """Hold the torque commands for one tick, advance the physics, take the next measurement."""
        if self.s.t_s + 1e-12 >= self._next_fault_s:
            self._apply_due_faults()
        if self._consts is not None:
            self._step_compiled(self._consts, float(tau_u_cmd), float(tau_r_cmd))
            return
        integrate_tick(self.s, self.c, tau_u_cmd, tau_r_cmd, self.brake_torque, self.ops, self.n_sub, self.h)
        s = self.s
        self.tick += 1
        s.t_s = self.tick * self.dt_s
        s.drift_bias_n = s.drift_bias_n + s.drift_rate_n_s * self.dt_s
        self._measure()

    def _step_compiled(self, consts: np.ndarray, tau_u_cmd: float, tau_r_cmd: float) -> None:
        """``step`` for one session through ``plant.compiled.plant_tick`` (same operations, one call)."""
        from control_core.plant.compiled import plant_tick

        s = self.s
        self.tick += 1
        s.t_s = self.tick * self.dt_s
        s.drift_bias_n = s.drift_bias_n + s.drift_rate_n_s * self.dt_s
        noise = float(self._noise.next()[0])
        (s.tau_u, s.tau_r, s.omega_u, s.omega_r, s.theta_u, s.theta_r, s.span_n, s.radius_u, s.radius_r,
         s.counts_u, s.counts_r, s.loadcell_n) = plant_tick(
            consts, self.n_sub, self.h, tau_u_cmd, tau_r_cmd, float(s.power_u), float(s.power_r),
            float(s.brake_u * self.brake_torque[0]), float(s.brake_r * self.brake_torque[1]), float(s.broken),
            s.tau_u, s.tau_r, s.omega_u, s.omega_r, s.theta_u, s.theta_r, s.span_n, s.radius_u, s.radius_r,
            float(s.enc_lost_u), float(s.enc_lost_r), float(s.stuck), s.counts_u, s.counts_r, s.loadcell_n, noise,
            s.t_s, self.hum_phase, s.drift_bias_n)

    @property
    def tension_n(self) -> Any:
        return self.s.tension_n(self.ops)


class SimulatedPlant(Plant):
    """One simulated session behind the ``Plant`` interface (used by the runtime, sysid and tests).

    ``threaded=False`` starts with no yarn in the span (as for axis identification on a real rig).
    ``true_params`` and ``state`` expose the simulator's truth for tests and for ``r2r sysid``'s
    ``true`` block; a controller must never read them.
    """

    supports_fault_injection = True

    def __init__(self, nominal: P.PlantParams | None = None, *, seed: int = 0, mismatch: float = 0.0,
                 radius_u_m: float = P.TABLE2_R_U_M, radius_r_m: float = P.TABLE2_R_R_M,
                 tension0_n: float = 0.0, sensor: P.SensorParams | None = None,
                 dt_s: float = P.CONTROL_DT_S, n_sub: int = 2, threaded: bool = True) -> None:
        self.sim = PlantSim([seed], nominal or P.PlantParams(), radius_u_m=radius_u_m, radius_r_m=radius_r_m,
                            tension0_n=tension0_n if threaded else 0.0, mismatch=mismatch, sensor=sensor,
                            dt_s=dt_s, n_sub=n_sub)
        if not threaded:  # yarn not threaded through the span: the rolls are mechanically independent
            self.sim.s.broken = 1.0
            self.sim.s.span_n = 0.0
            self.sim._measure()
        self.dt_s = dt_s
        self._cmd = (0.0, 0.0)

    @property
    def true_params(self) -> P.PlantParams:
        return self.sim.true_params[0]

    @property
    def state(self) -> State:
        return self.sim.s

    def sense(self) -> Sample:
        s = self.sim.s
        return Sample(t_s=s.t_s, counts_u=int(s.counts_u), counts_r=int(s.counts_r), loadcell_n=float(s.loadcell_n))

    def actuate(self, tau_u_n_m: float, tau_r_n_m: float) -> None:
        self._cmd = (tau_u_n_m, tau_r_n_m)
        self.sim.step(tau_u_n_m, tau_r_n_m)

    def zero_outputs(self) -> None:
        self._cmd = (0.0, 0.0)

    def inject_fault(self, spec: FaultSpec) -> None:
        if spec.at_s < self.sim.s.t_s - 1e-12:
            spec = FaultSpec(**{**spec.__dict__, "at_s": self.sim.s.t_s})
        self.sim.schedule(spec)
