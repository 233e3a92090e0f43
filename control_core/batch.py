"""Many independent closed-loop sessions through the production tick kernel, in parallel.

Used for the healthy training dataset (the paper's 30 sessions × 30 s at 1 kHz = 900,000 samples),
for ``r2r evaluate`` (hours of healthy operation and fault trials) and for tests. Each session has
its own seed, true plant (mismatch), initial radii, set-point plan and fault schedule; all of them
run :func:`control_core.runtime.kernel.tick_once` — the worker's tick, with its set points, controller,
monitor, safety gate and plant — in ``runtime.kernel.run_sessions`` (``prange`` over sessions), in
chunks of the plant's noise block so that each session's noise comes from its own generator.

Random operating profiles (``random_profile``) span the envelope of DESIGN.md §3.4 as the paper's
training sessions do: tension set points 0.2–1.6 N, line speeds 0.3–1.2 m/s in both directions
(reversals included), ramps of 0.3–2 s, and initial radii from a full unwinder to one near its core.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from control_core import params as P
from control_core.control.design import design_cascade
from control_core.jit import records
from control_core.monitor.dataset import dataset_from_columns
from control_core.monitor.detector import DetectorSettings, isolation_of
from control_core.monitor.features import COLUMNS
from control_core.monitor.predictor import StackedPredictor
from control_core.plant.faults import FaultSpec
from control_core.plant.model import NOISE_BLOCK, PLANT_DTYPE, TRUTH_DTYPE, draw_session, measure_now, refill_noise
from control_core.plant.model import schedule_fault as schedule_plant_fault
from control_core.recipe import Control
from control_core.runtime.kernel import run_sessions
from control_core.runtime.session import init_session, new_sessions
from control_core.runtime.telemetry import TELEMETRY_DTYPE
from control_core.setpoints import init_setpoints

DATASET_COLUMNS = COLUMNS
"""Dataset columns recorded per tick (``monitor.features.COLUMNS``; telemetry fields of the same name)."""

MAX_ACCEL_M_S2 = 1.0
"""Steepest line acceleration of a random profile (what the drives follow at every radius)."""

Chunk = Callable[[int, np.ndarray, np.ndarray], None]
"""``on_chunk(k0, records (n, m), truths (n, m))``: ticks ``k0 … k0 + m − 1`` of every session."""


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


def _plan_setpoints(sp: Any, *, plan: SessionPlan, core_m: float) -> None:
    init_setpoints(sp, plan.t_s, plan.tension_n, plan.speed_m_s, core_m=core_m)


class BatchRun:
    """A batch of closed-loop sessions on the simulated plant, all RUNNING from tick 0.

    Args:
        plans: one ``SessionPlan`` per session (seed, radii, set points).
        duration_s: run length (the profile's end: a session's line would stop after it).
        nominal: nominal machine + yarn (the controller's model); true plants are drawn around it.
        mismatch: ±fraction for each session's true parameters.
        control: recipe controller settings (bandwidths, tension filter).
        predictor, detector: the monitor (``None`` detector: nothing trips — the healthy dataset).
    """

    def __init__(self, plans: Sequence[SessionPlan], *, duration_s: float, nominal: P.PlantParams | None = None,
                 mismatch: float = 0.0, control: Control | None = None, predictor: StackedPredictor | None = None,
                 detector: DetectorSettings | None = None, dt_s: float = P.CONTROL_DT_S) -> None:
        self.n = len(plans)
        self.dt_s = dt_s
        self.n_ticks = round(duration_s / dt_s)
        nom = nominal or P.PlantParams()
        self.detector = detector or DetectorSettings(z=math.inf, consecutive=1, gpr_enabled=False, rules=False)
        design = design_cascade(nom, control, dt_s)
        self.S, self.PL = new_sessions(self.n), records(PLANT_DTYPE, self.n)
        self.rngs: list[np.random.Generator] = []
        self.buf = np.zeros(1)
        for i, p in enumerate(plans):
            t0 = float(p.tension_n[0])
            _, rng = draw_session(self.PL, i, nom, seed=p.seed, mismatch=mismatch, dt_s=dt_s, radius_u_m=p.radius_u_m,
                                  radius_r_m=p.radius_r_m, tension0_n=t0)
            self.rngs.append(rng)
            self.buf = init_session(
                self.S, i, design=design, radius_u0_m=p.radius_u_m, radius_r0_m=p.radius_r_m, tension0_n=t0,
                detector=self.detector, predictor=predictor, duration_s=duration_s, simulated=True, running=True,
                setpoints=partial(_plan_setpoints, plan=p, core_m=nom.core_radius_m))
        measure_now(self.PL)

    def schedule(self, spec: FaultSpec, sessions: Sequence[int]) -> None:
        """Inject ``spec`` (time from the start) in the given sessions."""
        for i in sessions:
            schedule_plant_fault(self.PL, int(i), spec)

    def run(self, on_chunk: Chunk | None = None, *, keep: bool = True) -> None:
        """Step every session for ``n_ticks``; ``on_chunk`` sees each chunk's records (``keep``) or nothing."""
        m_max = NOISE_BLOCK if keep else 1
        recs, truths = records(TELEMETRY_DTYPE, (self.n, m_max)), records(TRUTH_DTYPE, (self.n, m_max))
        done = np.zeros(self.n, dtype=np.int64)
        k0 = 0
        while k0 < self.n_ticks:
            m = min(NOISE_BLOCK, self.n_ticks - k0)
            run_sessions(self.S, self.PL, self.buf, recs, truths, m, keep, done)
            ran = int(done[0])
            if not np.all(done == ran):
                raise RuntimeError(f"sessions ran {sorted(set(done.tolist()))} ticks in one chunk: noise out of step")
            if on_chunk is not None and keep:
                on_chunk(k0, recs[:, :ran], truths[:, :ran])
            k0 += ran
            if ran < m or int(self.PL["s"]["noise_pos"][0]) >= NOISE_BLOCK:
                for i, rng in enumerate(self.rngs):
                    refill_noise(self.PL, i, rng)

    # --- what the sessions ended with --------------------------------------------------------------
    def trip_ticks(self) -> np.ndarray:
        """Tick of each session's latched trip, −1 where none."""
        line = self.S["line"]
        return np.where(line["trip_code"] > 0, line["trip_tick"], -1)

    def isolations(self) -> list[str]:
        """Each session's isolated fault kind (``none`` where nothing tripped)."""
        trips = self.trip_ticks()
        return [isolation_of(self.S["det"][i], self.detector.web_break_tension_n) if trips[i] >= 0 else "none"
                for i in range(self.n)]

    def causes(self) -> np.ndarray:
        """Each session's first-out cause code (0 where nothing tripped)."""
        return np.asarray(self.S["line"]["trip_code"])


def healthy_dataset(n_sessions: int = 30, duration_s: float = 30.0, *, seed: int = 0, mismatch: float = 0.1,
                    nominal: P.PlantParams | None = None, progress: Callable[[float, str], None] | None = None
                    ) -> dict[str, np.ndarray]:
    """The healthy training set: ``n_sessions`` random sessions, flattened to rows (session-major).

    Returns the ``DATASET_COLUMNS`` plus ``session`` (int), each of length ``n_sessions·n_ticks``.
    Callable from any process (the service's training job runs it in its own).
    """
    rng = np.random.default_rng(seed)
    plans = [random_profile(rng, duration_s, seed=int(rng.integers(0, 2**31 - 1))) for _ in range(n_sessions)]
    run = BatchRun(plans, duration_s=duration_s, nominal=nominal, mismatch=mismatch)
    cols = {c: np.empty((run.n, run.n_ticks)) for c in DATASET_COLUMNS}

    def chunk(k0: int, recs: np.ndarray, _truths: np.ndarray) -> None:
        for c in DATASET_COLUMNS:
            cols[c][:, k0: k0 + recs.shape[1]] = recs[c]
        if progress is not None:
            progress((k0 + recs.shape[1]) / run.n_ticks, f"simulating {n_sessions} healthy sessions")

    run.run(chunk)
    ds = dataset_from_columns({c: v.ravel() for c, v in cols.items()}, np.repeat(np.arange(n_sessions), run.n_ticks))
    if progress is not None:
        progress(1.0, "dataset ready")
    return ds

