"""What a run produced, and how well each profile segment was held — from its recorded telemetry.

:func:`measure` is the one place these numbers come from (the run record, ``GET /runs/{id}/report``). It
reads the run's raw blocks once (column ``tick``, ``state``, ``omega_r_rad_s``, ``radius_u_m``,
``radius_r_m``, ``tension_meas_n``, ``tension_ref_n``) and computes:

* **wound length** — the rewinder's surface speed integrated over the recorded ticks, rectangle rule::

      length_m = Σ_k ω_r[k] · r_r[k] · Δt        [rad/s · m · s = m],  Δt = 1 ms

  (signed: reverse running unwinds the rewinder). When the winder's own product counter lands in the
  worker telemetry (issue 14) it replaces this integral here, and nowhere else.
* **yarn mass** — ``mass_g = 1000 · λ · length_m`` with the linear density of the recipe's yarn
  ``λ = ρ_pkg · t²`` [kg/m] (package density ρ_pkg [kg/m³], thickness t [m]: the wound cross-section per
  metre of yarn is t², the square packing the plant model's radius law ``d(R²)/dl = t²/(π·W)`` assumes).
* **radii** — first and last recorded radius estimate of each roll.
* **per segment** — the recipe's set points, its planned duration, the time the line actually ran in it,
  and the steady-state tension error ``e = tension_meas_n − tension_ref_n`` (max |e| and RMS) over its
  steady ticks: state RUNNING, outside the settling window ``[t_i, t_i + ramp_s + SETTLE_S)``. Profile
  time 0 is the run's first RUNNING tick (the profile starts there, after the pre-tensioning start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from backend.db.models import Run
from backend.services import history
from backend.services.historian.blocks import DT_S
from control_core.recipe import Recipe, profile_table
from control_core.runtime.telemetry import LineState

COLUMNS = ("tick", "state", "omega_r_rad_s", "radius_u_m", "radius_r_m", "tension_meas_n", "tension_ref_n")
SOURCE = "telemetry"
"""How ``length_m`` was obtained (``telemetry``: ∫ ω_r·r_r dt of the recorded ticks)."""


def linear_density_g_m(recipe: Recipe) -> float:
    """λ = ρ_pkg · t² [kg/m], as g/m."""
    return 1000.0 * recipe.yarn.package_density_kg_m3 * recipe.yarn.thickness_m ** 2


@dataclass
class _Segment:
    running_ticks: int = 0
    steady: int = 0
    err_max: float = 0.0
    err_sq: float = 0.0


@dataclass
class _Acc:
    length_m: float = 0.0
    first: dict[str, float] = field(default_factory=dict)
    last: dict[str, float] = field(default_factory=dict)
    origin_tick: int | None = None


def measure(session: Session, run: Run) -> dict[str, Any]:
    """``{"production": {...}, "segments": [...]}`` of ``run`` from its telemetry (see the module doc)."""
    recipe = Recipe.model_validate(run.recipe_snapshot)
    table = profile_table(recipe)
    starts = np.asarray(table.segment_start_s)
    settle = np.asarray(table.settle_until_s)
    ends = np.asarray([*table.segment_start_s[1:], table.segment_start_s[-1] + recipe.profile[-1].duration_s])
    segs = [_Segment() for _ in recipe.profile]
    acc = _Acc()
    ext = history.extent(session, run.id)
    if ext is not None:
        for b in history.iter_blocks(session, run.id, ext.origin_tick, ext.end_tick, COLUMNS, ext.origin_tick):
            _add(acc, segs, b, starts, settle, ends)
    length_m = acc.length_m
    production = {
        "length_m": round(length_m, 4),
        "mass_g": round(linear_density_g_m(recipe) * length_m, 4),
        "linear_density_g_m": round(linear_density_g_m(recipe), 6),
        "length_source": SOURCE,
        "unwinder": {"radius_start_m": _r(acc.first.get("radius_u_m")), "radius_end_m": _r(acc.last.get("radius_u_m"))},
        "rewinder": {"radius_start_m": _r(acc.first.get("radius_r_m")), "radius_end_m": _r(acc.last.get("radius_r_m"))},
    }
    segments = []
    for i, (spec, s) in enumerate(zip(recipe.profile, segs, strict=True)):
        segments.append({
            "index": i, "tension_n": spec.tension_n, "line_speed_m_s": spec.line_speed_m_s, "ramp_s": spec.ramp_s,
            "planned_duration_s": spec.duration_s, "duration_s": round(s.running_ticks * DT_S, 3),
            "steady_samples": s.steady,
            "tension_error_max_abs_n": round(s.err_max, 6) if s.steady else None,
            "tension_error_rms_n": round(math.sqrt(s.err_sq / s.steady), 6) if s.steady else None,
            "completed": s.running_ticks * DT_S >= spec.duration_s - 2 * DT_S,
        })
    return {"production": production, "segments": segments}


def _r(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, 6)


def _add(acc: _Acc, segs: list[_Segment], b: dict[str, np.ndarray], starts: np.ndarray, settle: np.ndarray,
         ends: np.ndarray) -> None:
    ticks = b["tick"]
    if len(ticks) == 0:
        return
    v = b["omega_r_rad_s"] * b["radius_r_m"]
    acc.length_m += float(np.nansum(v)) * DT_S
    for name in ("radius_u_m", "radius_r_m"):
        finite = np.flatnonzero(np.isfinite(b[name]))
        if len(finite):
            acc.first.setdefault(name, float(b[name][finite[0]]))
            acc.last[name] = float(b[name][finite[-1]])
    running = b["state"] == int(LineState.RUNNING)
    if acc.origin_tick is None:
        hits = np.flatnonzero(running)
        if not len(hits):
            return
        acc.origin_tick = int(ticks[hits[0]])
    t = (ticks - acc.origin_tick) * DT_S
    err = b["tension_meas_n"] - b["tension_ref_n"]
    for i, s in enumerate(segs):
        inside = running & (t >= starts[i] - 1e-9) & (t < ends[i] - 1e-9)
        s.running_ticks += int(inside.sum())
        steady = inside & (t >= settle[i]) & np.isfinite(err)
        n = int(steady.sum())
        if n:
            e = err[steady]
            s.steady += n
            s.err_max = max(s.err_max, float(np.abs(e).max()))
            s.err_sq += float(np.square(e).sum())


def of_run(session: Session, run: Run) -> dict[str, Any]:
    """The stored measurement of an ended run (computed and stored the first time, once the run's summary
    shows the recorder has written all of it), or a fresh one otherwise (not stored: it may still grow)."""
    if run.results is not None:
        return run.results
    measured = measure(session, run)
    if run.state != "running" and run.summary is not None:
        run.results = measured
        session.commit()
    return measured
