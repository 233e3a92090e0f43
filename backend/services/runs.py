"""Runs as stored: listing, lookup, and the start-up sweep of runs a crash left ``running``."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.db.base import utcnow
from backend.db.models import DEFAULT_LINE_ID, RecipeVersion, Run
from backend.errors import NotFoundError
from backend.services.line import ResolvedRecipe

ABORTED_ON_RESTART = "service_restart"


def list_runs(session: Session, *, state: str | None, limit: int, offset: int,
              line_id: str | None = None) -> tuple[list[Run], int]:
    """Runs newest first (of one line, when ``line_id`` is given: lines may share a database)."""
    q = select(Run)
    if line_id is not None:
        q = q.where(Run.line_id == line_id)
    if state is not None:
        q = q.where(Run.state == state)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = session.scalars(q.order_by(Run.id.desc()).limit(limit).offset(offset))
    return list(rows), total


def get_run(session: Session, run_id: int) -> Run:
    run = session.get(Run, run_id)
    if run is None:
        raise NotFoundError(f"no run with id {run_id}")
    return run


def create_run(session: Session, recipe: ResolvedRecipe, *, started_by: str, plant: str,
               model_id: int | None = None, line_id: str = DEFAULT_LINE_ID) -> Run:
    """A new ``running`` run with a snapshot of its recipe version, which becomes immutable (``used``)
    in the same transaction; ``model_id``: the monitor model loaded for it. For the worker-backed line
    service, when the worker accepts a start."""
    version = session.get(RecipeVersion, recipe.version_id)
    if version is None:
        raise NotFoundError(f"no recipe version with id {recipe.version_id}")
    version.used = True
    run = Run(recipe_version_id=version.id, recipe_name=recipe.name, recipe_version=recipe.version,
              recipe_snapshot=recipe.recipe.model_dump(mode="json"), state="running", plant=plant,
              started_by=started_by, model_id=model_id, line_id=line_id)
    session.add(run)
    session.commit()
    return run


def abort_stale_runs(session: Session, line_id: str = DEFAULT_LINE_ID) -> list[Run]:
    """Mark every run of this line still ``running`` as ``aborted``: at start-up no worker can be
    running one (another line's runs, in a shared database, are its own service's business).

    Called before the worker is started, so every such run was left behind by a process that died
    (crash, kill -9, power loss). The telemetry recorded up to then is kept.
    """
    stale = list(session.scalars(select(Run).where((Run.state == "running") & (Run.line_id == line_id))
                                 .order_by(Run.id)))
    now = utcnow()
    for run in stale:
        run.state = "aborted"
        run.ended_at = now
        run.trip_cause = run.trip_cause or ABORTED_ON_RESTART
    session.commit()
    return stale
