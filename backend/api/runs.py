"""``/api/v1/runs``: stored runs (telemetry queries join when the recorder lands)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from backend.api import API_PREFIX
from backend.deps import SessionDep, Viewer
from backend.schemas.runs import RunPublic, RunState, RunSummary
from backend.services import runs

router = APIRouter(prefix=f"{API_PREFIX}/runs", tags=["runs"])


@router.get("", summary="Runs, newest first (total count in X-Total-Count)")
def list_runs(_: Viewer, session: SessionDep, response: Response, state: RunState | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0)] = 0) -> list[RunSummary]:
    rows, total = runs.list_runs(session, state=state, limit=limit, offset=offset)
    response.headers["X-Total-Count"] = str(total)
    return [RunSummary.model_validate(r) for r in rows]


@router.get("/{run_id}", responses={404: {"description": "no such run"}})
def get_run(run_id: int, _: Viewer, session: SessionDep) -> RunPublic:
    return RunPublic.model_validate(runs.get_run(session, run_id))
