"""``/api/v1/runs``: stored runs and their telemetry (window queries, min/max downsampling, CSV)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import StreamingResponse

from backend.api import API_PREFIX
from backend.deps import Ctx, SessionDep, Viewer
from backend.schemas.common import IdPath, Offset
from backend.schemas.runs import RunPublic, RunState, RunSummary
from backend.services import history, runs

router = APIRouter(prefix=f"{API_PREFIX}/runs", tags=["runs"])

FromS = Annotated[float, Query(ge=0.0, le=1e7, description="window start, run time [s]")]
ToS = Annotated[float | None, Query(ge=0.0, le=1e7, description="window end, run time [s] (default: the end)")]
Columns = Annotated[str | None, Query(max_length=2000, description="comma-separated columns (default: all)")]
TELEMETRY_EXAMPLE = {"tick": [5000, 5001], "t_s": [0.0, 0.001], "tension_meas_n": [1.002, 0.998]}


def query_error(exc: history.WindowError) -> RequestValidationError:
    """A window problem as FastAPI's own 422 shape, located in the query string."""
    return RequestValidationError([{"loc": ("query", exc.field), "msg": exc.message, "type": "value_error",
                                    "input": exc.value, "ctx": exc.limit}])


@router.get("", summary="Runs, newest first (total count in X-Total-Count)")
def list_runs(_: Viewer, ctx: Ctx, session: SessionDep, response: Response, state: RunState | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Offset = 0) -> list[RunSummary]:
    rows, total = runs.list_runs(session, state=state, limit=limit, offset=offset, line_id=ctx.settings.line_id)
    response.headers["X-Total-Count"] = str(total)
    return [RunSummary.model_validate(r) for r in rows]


@router.get("/{run_id}", responses={404: {"description": "no such run"}})
def get_run(run_id: IdPath, _: Viewer, session: SessionDep) -> RunPublic:
    return RunPublic.model_validate(runs.get_run(session, run_id))


@router.get("/{run_id}/telemetry", response_class=Response,
            summary="Telemetry window, column-major, min/max-downsampled to max_points (or raw)",
            responses={200: {"description": "column-major JSON; X-Samples, X-Points, X-Bucket-Samples and "
                                            "X-Resolution (raw | minmax) and X-Tier (raw | 100ms | 1s | 1min: the "
                                            "coarsest level read) headers describe the answer",
                             "content": {"application/json": {"example": TELEMETRY_EXAMPLE}}},
                       404: {"description": "no such run"}})
def get_telemetry(run_id: IdPath, _: Viewer, session: SessionDep, from_s: FromS = 0.0, to_s: ToS = None,
              max_points: Annotated[int, Query(ge=history.MAX_POINTS_MIN, le=history.MAX_POINTS_MAX)] = 2000,
              resolution: Literal["auto", "raw"] = "auto", columns: Columns = None) -> Response:
    runs.get_run(session, run_id)
    try:
        window = history.window(session, run_id, from_s=from_s, to_s=to_s, max_points=max_points,
                                raw=resolution == "raw", columns=history.parse_columns(columns))
    except history.WindowError as exc:
        raise query_error(exc) from exc
    headers = {"X-Samples": str(window.samples), "X-Points": str(window.points),
               "X-Bucket-Samples": str(window.bucket_samples),
               "X-Resolution": "raw" if window.bucket_samples == 1 else "minmax", "X-Tier": window.tier}
    return Response(history.to_json(window.columns), media_type="application/json", headers=headers)


@router.get("/{run_id}/telemetry.csv", response_class=StreamingResponse,
            summary="Every sample of a telemetry window as CSV (streamed)",
            responses={200: {"content": {"text/csv": {}}}, 404: {"description": "no such run"}})
def get_telemetry_csv(run_id: IdPath, _: Viewer, ctx: Ctx, session: SessionDep, from_s: FromS = 0.0, to_s: ToS = None,
                  columns: Columns = None) -> StreamingResponse:
    runs.get_run(session, run_id)
    try:
        cols = history.parse_columns(columns)
        if to_s is not None and to_s < from_s:
            raise history.WindowError("to_s", f"must be ≥ from_s = {from_s}", to_s, {"ge": from_s})
    except history.WindowError as exc:
        raise query_error(exc) from exc
    body = history.iter_csv(ctx.sessions, run_id, from_s=from_s, to_s=to_s, columns=cols)
    headers: dict[str, Any] = {"Content-Disposition": f'attachment; filename="run-{run_id}-telemetry.csv"'}
    return StreamingResponse(body, media_type="text/csv", headers=headers)
