"""Production counters: each run's wound length and mass, the rolls they went onto and off, and the
production report of a time window (``GET /api/v1/production?from&to``; docs/WINDER.md).

A run's ``production`` block (``summary.production``: ``length_m``, ``mass_g``, ``radius_start_m`` /
``radius_end_m`` per roll) is the worker's wound-length counter at the run's end (``WinderWatch``),
mass = length · the recipe's yarn ``grams_per_m``. Every roll change (``POST /line/roll-change``)
closes the position's current roll record and opens a new one; each ended run adds its length, mass
and one run to both current rolls and sets their end radius.

The report of ``[from, to)`` (a shift, a day): the runs that started in it; their length and mass;
trips by cause; time running (each run from start to end, clipped to the window), tripped (from a
tripped run's end to the next run's start, clipped) and idle (the rest); and OEE::

    availability = running / (running + tripped)            (trips are the unplanned stops)
    performance  = Σ length / Σ planned length              (what the recipes would have wound in that time)
    quality      = (Σ length − Σ length of scrap runs) / Σ length
    oee          = availability · performance · quality
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db.base import utcnow
from backend.db.models import Roll, Run
from control_core.recipe import Recipe

POSITIONS = ("unwinder", "rewinder")


def grams_per_m(recipe_snapshot: dict[str, Any]) -> float:
    return Recipe.model_validate(recipe_snapshot).yarn.grams_per_m


def planned_length_m(recipe_snapshot: dict[str, Any], duration_s: float) -> float:
    """``∫|v_sp| dt`` of the recipe's profile over its first ``duration_s`` seconds [m] (ramps linear)."""
    recipe = Recipe.model_validate(recipe_snapshot)
    t, v_prev, total = 0.0, 0.0, 0.0
    for s in recipe.profile:
        if t >= duration_s:
            break
        for t0, t1, va, vb in ((t, t + s.ramp_s, v_prev, s.line_speed_m_s),
                               (t + s.ramp_s, t + s.duration_s, s.line_speed_m_s, s.line_speed_m_s)):
            end = min(t1, duration_s)
            if end <= t0:
                continue
            f = (end - t0) / (t1 - t0)
            vend = va + f * (vb - va)
            total += _abs_integral(va, vend, end - t0)
        v_prev, t = s.line_speed_m_s, t + s.duration_s
    return total


def _abs_integral(va: float, vb: float, width_s: float) -> float:
    """``∫|v|`` of a linear ``v`` from ``va`` to ``vb`` over ``width_s``."""
    if va * vb >= 0.0:
        return 0.5 * (abs(va) + abs(vb)) * width_s
    zero = width_s * abs(va) / (abs(va) + abs(vb))
    return 0.5 * abs(va) * zero + 0.5 * abs(vb) * (width_s - zero)


def current_roll(session: Session, line_id: str, position: str) -> Roll | None:
    return session.scalar(select(Roll).where(Roll.line_id == line_id, Roll.position == position,
                                             Roll.removed_at.is_(None)).order_by(Roll.id.desc()).limit(1))


def roll_change(session: Session, line_id: str, position: str, radius_m: float, who: str) -> Roll:
    """Close the position's current roll and record the new one (after the worker accepted the change)."""
    now = utcnow()
    old = current_roll(session, line_id, position)
    if old is not None:
        old.removed_at = now
    roll = Roll(line_id=line_id, position=position, radius_start_m=radius_m, radius_end_m=radius_m, length_m=0.0,
                mass_g=0.0, runs=0, mounted_at=now, mounted_by=who)
    session.add(roll)
    session.commit()
    return roll


def record_run(session: Session, run: Run, production: dict[str, Any]) -> None:
    """Store the run's ``production`` block in its summary and add it to the rolls on the machine."""
    run.summary = {**(run.summary or {}), "production": production}
    for position in POSITIONS:
        roll = current_roll(session, run.line_id, position)
        if roll is None:
            continue
        roll.length_m += abs(float(production["length_m"]))
        roll.mass_g += abs(float(production["mass_g"]))
        roll.runs += 1
        roll.radius_end_m = float(production["radius_end_m"][position])
    session.commit()


def _clip(a: dt.datetime, b: dt.datetime, lo: dt.datetime, hi: dt.datetime) -> float:
    return max(0.0, (min(b, hi) - max(a, lo)).total_seconds())


def report(session: Session, line_id: str, t_from: dt.datetime, t_to: dt.datetime) -> dict[str, Any]:
    """The production report of ``[t_from, t_to)`` (module docstring)."""
    window_s = (t_to - t_from).total_seconds()
    now = utcnow()
    rows = list(session.scalars(select(Run).where(Run.line_id == line_id, Run.started_at < t_to)
                                .order_by(Run.started_at)))
    running_s = tripped_s = length = mass = planned = scrap_len = 0.0
    trips: dict[str, int] = {}
    counted = 0
    for i, run in enumerate(rows):
        end = run.ended_at or now
        running_s += _clip(run.started_at, end, t_from, t_to)
        if run.state == "tripped" and run.ended_at is not None:
            nxt = rows[i + 1].started_at if i + 1 < len(rows) else min(now, t_to)
            tripped_s += _clip(run.ended_at, nxt, t_from, t_to)
        if run.started_at < t_from:
            continue
        counted += 1
        if run.trip_cause:
            trips[run.trip_cause] = trips.get(run.trip_cause, 0) + 1
        prod = (run.summary or {}).get("production") or {}
        run_len = abs(float(prod.get("length_m", 0.0)))
        length += run_len
        mass += abs(float(prod.get("mass_g", 0.0)))
        planned += planned_length_m(run.recipe_snapshot, (end - run.started_at).total_seconds())
        if run.scrap:
            scrap_len += run_len
    idle_s = max(0.0, window_s - running_s - tripped_s)
    availability = running_s / (running_s + tripped_s) if running_s + tripped_s > 0 else None
    performance = length / planned if planned > 0 else None
    quality = (length - scrap_len) / length if length > 0 else None
    oee = availability * performance * quality \
        if availability is not None and performance is not None and quality is not None else None

    def r(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else round(x, 6)

    return {"line_id": line_id, "from": t_from, "to": t_to, "runs": counted, "length_m": r(length),
            "mass_g": r(mass), "scrap_length_m": r(scrap_len), "planned_length_m": r(planned),
            "trips": {"total": sum(trips.values()), "by_cause": trips},
            "time_s": {"running": r(running_s), "tripped": r(tripped_s), "idle": r(idle_s), "window": r(window_s)},
            "oee": {"availability": availability, "performance": performance, "quality": quality, "oee": oee}}
