"""``/api/v1/health`` (no auth): is the service, its database and its control worker alive."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request, Response, status
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from backend import __version__
from backend.api import API_PREFIX
from backend.db.migrate import current_revision
from backend.db.session import url_kind
from backend.deps import PUBLIC, Ctx
from backend.schemas.health import (
    AlarmsStatus,
    DatabaseStatus,
    DbStatus,
    Health,
    JobsStatus,
    OpcUaStatus,
    RecorderStatus,
    TwinHealth,
)
from backend.schemas.line import WorkerStatus
from backend.services.alarming import records

router = APIRouter(prefix=API_PREFIX, tags=["health"])
log = logging.getLogger(__name__)


def _db(ctx: Ctx) -> DbStatus:
    kind, head = url_kind(ctx.settings.database_url), ctx.db_head
    try:
        with ctx.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        revision = current_revision(ctx.engine)
    except SQLAlchemyError as exc:
        log.warning("health: database check failed: %s", exc)
        return DbStatus(ok=False, url_kind=kind, revision=None, head=head, detail=type(exc).__name__)
    ok = revision == head
    return DbStatus(ok=ok, url_kind=kind, revision=revision, head=head,
                    detail=None if ok else "database schema is not at the migration head")


def _opcua(request: Request, ctx: Ctx) -> OpcUaStatus:
    server = getattr(request.app.state, "opcua", None)
    if server is None:
        return OpcUaStatus(enabled=False, running=False, endpoint=None, security_policies=[],
                           anonymous=False, clients=None,
                           detail=None if not ctx.settings.opcua_enabled else "not started")
    return OpcUaStatus.model_validate(server.info())


def _twin(ctx: Ctx) -> TwinHealth:
    if ctx.twin is not None:
        return TwinHealth.model_validate(ctx.twin.status())
    if not ctx.settings.twin_enabled:
        return TwinHealth(enabled=False, running=False, detail="turned off (R2R_TWIN_ENABLED=false or --no-twin)")
    return TwinHealth(enabled=True, running=False, detail="not started: the service runs without a control worker")


def _alarms(ctx: Ctx) -> AlarmsStatus | None:
    try:
        with ctx.sessions() as session:
            counts = records.counts(session)
        oos = ctx.alarms.out_of_service()
    except SQLAlchemyError:
        return None
    sources = ctx.alarm_sources
    return AlarmsStatus(**counts, out_of_service=oos, records_evaluated=sources.records_evaluated,
                        batches_dropped=sources.batches_dropped)


@router.get("/health", dependencies=[PUBLIC],
            summary="ok: all well; degraded: serving, but the control worker is not running or telemetry cannot be "
                    "written; error: no DB")
def get_health(ctx: Ctx, request: Request, response: Response) -> Health:
    db = _db(ctx)
    worker = WorkerStatus.model_validate(ctx.line.worker_health())
    recorder = RecorderStatus.model_validate(ctx.recorder.stats()) if ctx.recorder is not None else None
    database = None
    if ctx.retention is not None and db.ok:
        try:
            database = DatabaseStatus.model_validate(ctx.retention.stats())
        except SQLAlchemyError as exc:
            log.warning("health: database sizes unavailable: %s", exc)
    failing = recorder is not None and recorder.db_failing  # telemetry held in memory, not on disk
    state = "error" if not db.ok else ("ok" if worker.alive and not failing else "degraded")
    if state == "error":
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    jobs = JobsStatus.model_validate(ctx.jobs.counts()) if ctx.jobs is not None else None
    return Health(status=state, worker=worker, db=db, version=__version__, recorder=recorder,
                  opcua=_opcua(request, ctx), twin=_twin(ctx), jobs=jobs, alarms=_alarms(ctx) if db.ok else None,
                  database=database)
