"""Many independent closed-loop sessions stepped as one array (leading session axis).

Used for the healthy training dataset (the paper's 30 sessions × 30 s at 1 kHz = 900,000 samples),
for ``r2r evaluate`` (hours of healthy operation and fault trials) and for tests. Each session has
its own seed, true plant (mismatch), initial radii and set-point profile; the plant, the cascade
controller and the monitor run on ``ArrayOps`` with the exact code of the single-session path.

Random operating profiles (``random_profile``) span the envelope of DESIGN.md §3.4 as the paper's
training sessions do: tension set points 0.2–1.6 N, line speeds 0.3–1.2 m/s in both directions
(reversals included), ramps of 0.3–2 s, and initial radii from a full unwinder to one near its core.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control.cascade import CascadeController
from control_core.control.design import design_cascade
from control_core.monitor.online import monitor_values
from control_core.ops import ArrayOps
from control_core.plant.model import PlantSim
from control_core.recipe import Control

#: dataset columns recorded per tick (see control_core.monitor.features for their meaning)
DATASET_COLUMNS = (
    "t_s", "tension_meas_n", "omega_u_rad_s", "omega_r_rad_s", "tension_ref_n", "line_speed_ref_m_s",
    "omega_u_ref_rad_s", "omega_r_ref_rad_s", "tau_u_n_m", "tau_r_n_m", "radius_u_m", "radius_r_m",
)


MAX_ACCEL_M_S2 = 1.0
"""Steepest line acceleration of a random profile (what the drives follow at every radius)."""


@dataclass(frozen=True)
class SessionPlan:
    """Initial state and set-point breakpoints of one session (times in s)."""

    seed: int
    radius_u_m: float
    radius_r_m: float
    t_s: np.ndarray
    tension_n: np.ndarray
    speed_m_s: np.ndarray


def random_profile(rng: np.random.Generator, duration_s: float, seed: int) -> SessionPlan:
    """A random healthy operating profile within the machine envelope (see module docstring)."""
    ru = float(rng.uniform(0.03, 0.085))
    rr = float(rng.uniform(0.022, 0.06))
    ts, tn, sp = [0.0], [float(rng.uniform(0.2, 1.6))], [0.0]
    t = 0.0
    direction = 1.0 if rng.random() < 0.7 else -1.0
    while t < duration_s:
        hold = float(rng.uniform(1.5, 5.0))
        if rng.random() < 0.2:
            direction = -direction
        tension = float(rng.uniform(0.2, 1.6))
        speed = direction * float(rng.uniform(0.3, 1.2))
        # ramps within the drives' reach: at most MAX_ACCEL_M_S2 of line acceleration
        ramp = max(float(rng.uniform(0.3, 2.0)), abs(speed - sp[-1]) / MAX_ACCEL_M_S2)
        ts += [t + ramp, t + ramp + hold]
        tn += [tension, tension]
        sp += [speed, speed]
        t += ramp + hold
    return SessionPlan(seed, ru, rr, np.array(ts), np.array(tn), np.array(sp))


def plan_from_recipe(recipe: Any, seed: int) -> SessionPlan:
    from control_core.recipe import profile_table

    tb = profile_table(recipe)
    return SessionPlan(seed, recipe.rolls.unwinder_radius_m, recipe.rolls.rewinder_radius_m,
                       np.array(tb.t_s), np.array(tb.tension_n), np.array(tb.speed_m_s))


class BatchRun:
    """A batch of closed-loop sessions on the simulated plant.

    Args:
        plans: one ``SessionPlan`` per session (seed, radii, set points).
        nominal: nominal machine + yarn (the controller's model); true plants are drawn around it.
        mismatch: ±fraction for each session's true parameters.
        duration_s: run length.
        control: recipe controller settings (bandwidths, tension filter).
    """

    def __init__(self, plans: Sequence[SessionPlan], *, duration_s: float, nominal: P.PlantParams | None = None,
                 mismatch: float = 0.0, control: Control | None = None, dt_s: float = P.CONTROL_DT_S) -> None:
        self.n = len(plans)
        self.dt_s = dt_s
        self.n_ticks = round(duration_s / dt_s)
        nom = nominal or P.PlantParams()
        ru = np.array([p.radius_u_m for p in plans])
        rr = np.array([p.radius_r_m for p in plans])
        t_grid = np.arange(self.n_ticks) * dt_s
        self.tension_sp = np.empty((self.n_ticks, self.n))
        self.speed_sp = np.empty((self.n_ticks, self.n))
        self.accel_sp = np.empty((self.n_ticks, self.n))
        for i, p in enumerate(plans):
            self.tension_sp[:, i] = np.interp(t_grid, p.t_s, p.tension_n)
            self.speed_sp[:, i] = np.interp(t_grid, p.t_s, p.speed_m_s)
            # slope of the piecewise-linear speed at each tick: the segment it lies in
            seg = np.clip(np.searchsorted(p.t_s, t_grid, side="right") - 1, 0, len(p.t_s) - 2)
            dt_seg = np.diff(p.t_s)[seg]
            dv = np.diff(p.speed_m_s)[seg]
            self.accel_sp[:, i] = np.where(dt_seg > 0, dv / np.where(dt_seg > 0, dt_seg, 1.0), 0.0)
            self.accel_sp[t_grid >= p.t_s[-1], i] = 0.0
        t0 = self.tension_sp[0].copy()
        self.plant = PlantSim([p.seed for p in plans], nom, radius_u_m=ru, radius_r_m=rr, tension0_n=t0,
                              mismatch=mismatch, dt_s=dt_s, batched=True)
        design = design_cascade(nom, control, dt_s)
        self.ctl = CascadeController(design, radius_u0_m=ru, radius_r0_m=rr, tension0_n=t0, ops=ArrayOps,
                                     zero=np.zeros(self.n))
        self.enabled = np.ones(self.n)

    def run(self, on_tick: Callable[[int, BatchRun, np.ndarray, np.ndarray], None] | None = None,
            record: Sequence[str] = (), record_every: int = 1) -> dict[str, np.ndarray]:
        """Step every session for ``n_ticks``; returns the recorded columns, each ``(n_rec, n)``.

        ``on_tick(k, run, tau_u, tau_r)`` (the monitor / safety gate) may modify the torque arrays in
        place and ``run.enabled`` before they reach the plant.
        """
        n_rec = math.ceil(self.n_ticks / record_every)
        out = {c: np.empty((n_rec, self.n)) for c in record}
        st, ctl, sim = self.plant.s, self.ctl, self.plant
        for k in range(self.n_ticks):
            y = st.loadcell_n
            cu, cr = st.counts_u, st.counts_r
            tau_u, tau_r = ctl.step(cu, cr, y, self.tension_sp[k], self.speed_sp[k], self.accel_sp[k], self.enabled)
            tau_u, tau_r = np.array(tau_u, dtype=float), np.array(tau_r, dtype=float)
            if on_tick is not None:
                on_tick(k, self, tau_u, tau_r)
            if record and k % record_every == 0:
                row = k // record_every
                vals = self.columns(k, y, tau_u, tau_r)
                for c in record:
                    out[c][row] = vals[c]
            sim.step(tau_u, tau_r)
        return out

    def columns(self, k: int, y: np.ndarray, tau_u: np.ndarray, tau_r: np.ndarray) -> dict[str, Any]:
        """The dataset row of tick ``k`` (measurement at k, references of k, commands computed in k)."""
        c = self.ctl
        st = self.plant.s
        row = monitor_values(c, y, self.tension_sp[k], self.speed_sp[k], tau_u, tau_r)
        row.update(t_s=k * self.dt_s, tension_true_n=st.tension_n(ArrayOps), omega_u_true_rad_s=st.omega_u,
                   omega_r_true_rad_s=st.omega_r, counts_u=st.counts_u, counts_r=st.counts_r)
        return row


def healthy_dataset(n_sessions: int = 30, duration_s: float = 30.0, *, seed: int = 0, mismatch: float = 0.1,
                    nominal: P.PlantParams | None = None,
                    progress: Callable[[float, str], None] | None = None) -> dict[str, np.ndarray]:
    """The healthy training set: ``n_sessions`` random sessions, flattened to rows (session-major).

    Returns the ``DATASET_COLUMNS`` plus ``session`` (int), each of length ``n_sessions·n_ticks``.
    """
    rng = np.random.default_rng(seed)
    plans = [random_profile(rng, duration_s, seed=int(rng.integers(0, 2**31 - 1))) for _ in range(n_sessions)]
    run = BatchRun(plans, duration_s=duration_s, nominal=nominal, mismatch=mismatch)
    step = max(1, run.n_ticks // 50)

    def tick(k: int, _run: BatchRun, _u: np.ndarray, _r: np.ndarray) -> None:
        if progress is not None and k % step == 0:
            progress(k / run.n_ticks, f"simulating {n_sessions} healthy sessions")

    rec = run.run(on_tick=tick, record=DATASET_COLUMNS)
    ds = {c: np.ascontiguousarray(rec[c].T).ravel() for c in DATASET_COLUMNS}
    ds["session"] = np.repeat(np.arange(n_sessions), run.n_ticks)
    if progress is not None:
        progress(1.0, "dataset ready")
    return ds
