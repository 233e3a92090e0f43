"""The app factory: ``create_app(settings) -> FastAPI``.

Nothing is built at import time. The factory wires the engine (no connection yet), the services and
the routers; the lifespan, when the server starts, resolves the signing key, applies the migrations
(``alembic upgrade head``), seeds the built-in recipes, creates the first admin if there are no
users, registers the shipped monitor models, marks runs a crash left ``running`` as ``aborted`` and
jobs it left ``queued``/``running`` as ``failed``; then it starts the control worker
(:class:`~backend.services.supervisor.Supervisor`), the telemetry recorder, the worker-backed line
service (which loads the active monitor model), the job runner, the alarm sources
(``backend.services.alarming``), the live-stream hub and the OPC UA server (``backend.services.opcua``,
on its own thread). On exit it stops them in the reverse order: running jobs are stopped, the worker
gets SIGTERM (SIGKILL after a timeout), the recorder writes what is left of the ring, a run still
active is ended ``aborted``.
A test may inject its own ``line`` service instead; then no worker is started.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import anyio.to_thread
from fastapi import APIRouter, Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from backend import __version__
from backend.api import API_PREFIX, contract
from backend.api.errors import install_error_handlers
from backend.api.router import api_routes, include_routers
from backend.api.stream import start_stream_hub
from backend.context import AppContext
from backend.db.migrate import head_revision, upgrade_head
from backend.db.session import make_engine, make_sessionmaker, url_kind
from backend.deps import declared_access
from backend.middleware.audit import AuditMiddleware
from backend.middleware.idempotency import IdempotencyMiddleware
from backend.middleware.limits import BodyLimitMiddleware
from backend.middleware.metrics import MetricsMiddleware
from backend.middleware.security import SecurityHeadersMiddleware
from backend.services import bootstrap, datadir, machine
from backend.services import models as model_registry
from backend.services import runs as runs_service
from backend.services.alarming import AlarmManager
from backend.services.alarming.conditions import ConditionSettings
from backend.services.alarming.sources import AlarmSources, HealthSettings
from backend.services.auth import Authenticator
from backend.services.events import EventBus
from backend.services.historian.retention import RetentionTask
from backend.services.jobs.runner import JobRunner
from backend.services.line import LineService
from backend.services.line_values import LineValuesReader
from backend.services.line_worker import WorkerLineService
from backend.services.metrics import HttpMetrics, Registry
from backend.services.passwords import Passwords
from backend.services.ratelimit import SlidingWindowLimiter
from backend.services.recorder import Recorder
from backend.services.stream import StreamHub
from backend.services.supervisor import Supervisor, WorkerConfig
from backend.services.tokens import TokenSigner
from backend.services.twin import Twin
from backend.settings import Settings, resolve_secret_key

if TYPE_CHECKING:
    from backend.services.opcua import OpcUaServer

log = logging.getLogger(__name__)
FRONTEND_DIR = Path(__file__).resolve().parents[1] / "frontend"


def startup(ctx: AppContext) -> None:
    """Everything the service does once before it answers requests (blocking; run in a thread)."""
    settings = ctx.settings
    if ctx.data_lock is not None:  # DataDirBusyError: another service (or a restore) has this data dir
        ctx.data_lock.acquire()
    datadir.prepare(settings.data_dir, settings.database_url)  # 0700 dir, 0600 database files
    ctx.auth = Authenticator(settings, TokenSigner(resolve_secret_key(settings)), ctx.passwords)
    upgrade_head(ctx.engine)
    ctx.db_head = head_revision()
    with ctx.sessions() as session:
        seeded = bootstrap.seed(session)
        if seeded:
            log.info("seeded built-in recipes: %s", ", ".join(seeded))
        admin = bootstrap.bootstrap_admin(session, settings, ctx.passwords)
        aborted = bootstrap.recover_runs(session, ctx.alarms, settings.line_id)
        registered = bootstrap.register_models(session, settings)
        failed_jobs = bootstrap.fail_stale_jobs(session, settings)
    if admin is not None and admin.generated_password is not None:
        print(f"\nR2R Supervisor: created user '{admin.username}' with password: {admin.generated_password}\n"
              f"  (shown once; also in {admin.password_file}, mode 0600. Set R2R_ADMIN_PASSWORD to choose "
              "it.)\n", file=sys.stderr, flush=True)
    elif admin is not None:
        log.info("created user %r with the password from R2R_ADMIN_PASSWORD", admin.username)
    if aborted:
        log.warning("runs left running by an earlier crash, now aborted: %s", aborted)
    if registered:
        log.info("registered the shipped monitor models: %s", ", ".join(f"{m.name} v{m.version}" for m in registered))
    if failed_jobs:
        log.warning("jobs left running by an earlier stop, now failed: %s", failed_jobs)


class R2RApp(FastAPI):
    """FastAPI whose OpenAPI document states each operation's minimum role (``x-min-role``)."""

    def check_access_declared(self) -> None:
        """Every API route must declare its minimum role or PUBLIC (see ``backend.deps``)."""
        missing = [f"{sorted(r.methods or ())} {r.path}" for r in api_routes(self) if declared_access(r) is None]
        if missing:
            raise RuntimeError(f"routes without a declared minimum role: {', '.join(missing)}")

    def include_router(self, router: APIRouter, *args: Any, **kwargs: Any) -> None:
        """Every included router's routes declare the error answers they can give (``backend.api.contract``)."""
        contract.declare_errors(r for r in router.routes if isinstance(r, APIRoute))
        super().include_router(router, *args, **kwargs)

    def check_contract(self) -> None:
        """Refuse unbounded integer parameters and clashing operationIds (``backend.api.contract``)."""
        routes = list(api_routes(self))
        contract.check_bounded_ints(routes)
        contract.check_operation_ids(routes)

    def openapi(self) -> dict[str, Any]:
        if self.openapi_schema is None:
            schema = super().openapi()
            contract.finish_document(self, schema, api_routes(self))
            for route in api_routes(self):
                access = declared_access(route)
                for method in route.methods or ():
                    op = schema["paths"].get(route.path_format, {}).get(method.lower())
                    if op is None or access is None:
                        continue
                    op["x-min-role"] = str(access)
                    who = "no authentication" if access == "public" else f"role `{access}` or higher"
                    op["description"] = f"{op.get('description', '')}\n\nRequires {who}.".strip()
            self.openapi_schema = schema
        return self.openapi_schema


API_DESCRIPTION = (
    "Supervisory control and HMI service for a roll-to-roll yarn line. See docs/API.md.\n\n"
    "Every error answer is a `Problem` (`detail`; a 422 also `errors`, one item per bad field with its "
    "`limit`). Commands accept an `Idempotency-Key` header; recipes carry an `ETag` and honour `If-Match`; "
    "runs, alarms and audit can be read incrementally with `after_id`. Unknown query parameters are a 422.")
TAGS = [
    {"name": "health", "description": "Liveness and the state of every part of the service (public)."},
    {"name": "auth", "description": "Bearer tokens, browser sessions, who am I."},
    {"name": "users", "description": "User accounts and roles (admin)."},
    {"name": "api-keys", "description": "API keys for machine clients such as an MES (admin)."},
    {"name": "recipes", "description": "Master recipes and their immutable versions; `ETag` / `If-Match` for "
     "optimistic concurrency."},
    {"name": "line", "description": "The line's state, latest values and commands (start with a production order, "
     "stop, e-stop, reset, set points, simulated faults); commands accept `Idempotency-Key`."},
    {"name": "runs", "description": "Stored runs with their order, production and per-segment results, the run "
     "report, telemetry windows and CSV; incremental sync with `after_id`."},
    {"name": "history", "description": "The line's telemetry over wall-clock time, across runs."},
    {"name": "alarms", "description": "Standing alarms, history and acknowledgement; incremental sync with "
     "`after_id`."},
    {"name": "audit", "description": "The append-only record of state-changing requests (engineer); incremental "
     "sync with `after_id`."},
    {"name": "models", "description": "Fault-monitor models: registry, activation, comparison, upload."},
    {"name": "jobs", "description": "Engineering jobs (training, identification) run off the control loop."},
    {"name": "machine settings", "description": "Identified machine parameters, versioned."},
    {"name": "metrics", "description": "Prometheus metrics."},
    {"name": "stream", "description": "The live-data WebSocket (frames and events)."},
]


def register_recorder_gauges(registry: Registry, recorder: Recorder) -> None:
    """Recorder health on ``/metrics``: lag behind the ring, what was stored, skipped and dropped."""
    for name, help_text, field in (
        ("r2r_recorder_lag_records", "Records published by the worker, not yet read by the recorder.", "lag_records"),
        ("r2r_recorder_stored_records", "Telemetry records stored since start.", "stored_records"),
        ("r2r_recorder_skipped_records", "Records lost to ring overruns since start.", "skipped_records"),
        ("r2r_recorder_dropped_records", "Records dropped after database write failures since start.",
         "dropped_records"),
        ("r2r_recorder_db_errors", "Database write errors of the recorder since start.", "db_errors"),
    ):
        registry.register_gauge(name, help_text, _stat_reader(recorder, field))


def _stat_reader(recorder: Recorder, field: str) -> Callable[[], float]:
    def read() -> float:
        return float(getattr(recorder.stats(), field))

    return read


def start_worker(ctx: AppContext) -> None:
    """Spawn the control worker and start the recorder and the retention task (blocking; run in a
    thread, after ``startup``)."""
    if ctx.supervisor is not None and ctx.recorder is not None:
        ctx.supervisor.start()
        ctx.recorder.start()
    if isinstance(ctx.line, WorkerLineService):
        ctx.line.sync_model()
    if ctx.jobs is not None:
        ctx.jobs.start()
    if ctx.retention is not None:
        ctx.retention.start()


def stop_worker(ctx: AppContext) -> None:
    """Jobs and retention stopped, worker down (SIGTERM, then SIGKILL), recorder drained, an active run ended
    ``aborted``."""
    if ctx.jobs is not None:
        ctx.jobs.shutdown()
    if ctx.retention is not None:
        ctx.retention.stop()
    if ctx.supervisor is not None:
        ctx.supervisor.shutdown()
    if ctx.recorder is not None:
        ctx.recorder.stop()
    if isinstance(ctx.line, WorkerLineService):
        ctx.line.shutdown()


def start_opcua(app: FastAPI) -> OpcUaServer | None:
    """Start ``app.state.opcua`` unless ``R2R_OPCUA_ENABLED`` is false (docs/OPCUA.md); OpcUaStartError
    at once if its port is taken and ``R2R_OPCUA_PORT_BUSY=fail``. Listening follows on its own thread."""
    ctx: AppContext = app.state.ctx
    if not ctx.settings.opcua_enabled:
        return None
    from backend.services.opcua import from_context  # asyncua loads only when the server is wanted

    server = from_context(ctx, app.state.line_values)
    server.start()
    app.state.opcua = server
    return server


def start_twin(ctx: AppContext, hub: StreamHub) -> None:
    """Start the viser 3D twin on the hub's frames (blocking; run in a thread) when the settings ask for
    it and a worker feeds live data. A twin that cannot start is logged and left out: the service
    runs on, and ``GET /api/v1/health`` says why in ``twin.detail``."""
    settings = ctx.settings
    if not settings.twin_enabled or ctx.supervisor is None:
        return
    line = ctx.line

    def trip_kind() -> str | None:
        trip = line.state().trip
        return trip.kind if trip is not None else None

    twin = Twin(settings.twin_host or settings.host, settings.twin_port, update_hz=settings.twin_update_hz,
                tension_scale_n=settings.twin_tension_scale_n, trip_kind=trip_kind)
    ctx.twin = twin
    try:
        twin.start()
    except Exception as exc:  # e.g. viser missing or no port to bind: the HMI shows the reason
        log.error("3D twin not started: %s", exc)
        twin.stop()
        twin.detail = f"failed to start: {exc}"
        return
    twin.remove_listener = hub.add_frame_listener(twin.on_frame)


def stop_twin(ctx: AppContext) -> None:
    if ctx.twin is not None:
        ctx.twin.stop()


def twin_frame_origins(ctx: AppContext) -> Callable[[str], list[str]]:
    """The origins the HMI may frame (CSP frame-src): the twin's port on the host the browser used, and
    the twin's own URL (viser may have moved to another port than the one asked for)."""
    def origins(host: str) -> list[str]:
        twin = ctx.twin
        if twin is None or twin.port is None:
            return []
        name = host.rsplit(":", 1)[0] if host and not host.endswith("]") else host
        out = [f"http://{name}:{twin.port}"] if name else []
        if twin.url:
            out.append(twin.url.rstrip("/"))
        return out

    return origins


def _release_after_sysid(line: LineService) -> Callable[[int, str], None]:
    """The job runner's ``on_finished``: an identification job's end lifts its interlock on the line."""
    def on_finished(job_id: int, kind: str) -> None:
        if kind == "sysid":
            line.release()

    return on_finished


def database_dir(settings: Settings) -> Path:
    """Where the database's file lives (SQLite), else the data dir: the disk the free-space alarm watches."""
    url = make_url(settings.database_url)
    if url_kind(settings.database_url) == "sqlite" and url.database not in (None, "", ":memory:"):
        return Path(url.database).expanduser().resolve().parent
    return settings.data_dir


def make_alarm_sources(settings: Settings, alarms: AlarmManager, sessions: sessionmaker[Session],
                       supervisor: Supervisor | None, recorder: Recorder | None) -> AlarmSources:
    """The alarm sources of ``settings`` (``R2R_ALARM_*``; docs/ALARMS.md) on this app's parts."""
    conditions = ConditionSettings(
        on_delay_s=settings.alarm_on_delay_s, off_delay_s=settings.alarm_off_delay_s,
        deadband_pct=settings.alarm_deadband_pct, prewarning_fraction=settings.alarm_prewarning_fraction,
        prewarning_window_s=settings.alarm_prewarning_window_s, roll_warning_s=settings.alarm_roll_warning_s)
    health = HealthSettings(recorder_backlog_s=settings.alarm_recorder_backlog_s,
                            disk_free_min_mb=settings.alarm_disk_free_min_mb,
                            deadline_burst_misses=settings.alarm_deadline_burst_misses)
    return AlarmSources(alarms, sessions, conditions=conditions, health=health, data_dir=database_dir(settings),
                        recorder_stats=recorder.stats if recorder is not None else None,
                        worker_status=(lambda: (supervisor.generation, supervisor.status()))
                        if supervisor is not None else None)


def create_app(settings: Settings, *, line: LineService | None = None,
               passwords: Passwords | None = None) -> FastAPI:
    """The service for ``settings``: by default the line is the supervised control worker on
    ``settings.plant`` (``sim`` or ``quanser``). ``line`` replaces it (test fakes, or
    ``NoWorkerLineService`` for an app without a worker); ``passwords`` the password hasher (tests use
    a cheap one)."""
    engine = make_engine(settings.database_url)
    registry = Registry()
    sessions = make_sessionmaker(engine)
    events = EventBus()
    alarms = AlarmManager(sessions, events, shelve_max_minutes=settings.alarm_shelve_max_minutes,
                          first_out_window_s=settings.alarm_first_out_window_s)
    supervisor = recorder = None
    if line is None:
        supervisor = Supervisor(WorkerConfig(plant=settings.plant, log_path=settings.data_dir / "worker.log",
                                             winder=settings.winder))
        recorder = Recorder(sessions, supervisor, line_id=settings.line_id)
        line = WorkerLineService(sessions, supervisor, recorder, plant=settings.plant, line_id=settings.line_id,
                                 model_for=model_registry.selector(sessions, settings.models_dir),
                                 nominal_for=machine.nominal_provider(sessions), alarms=alarms, events=events)
    if recorder is not None:
        register_recorder_gauges(registry, recorder)
    ctx = AppContext(settings=settings, engine=engine, sessions=sessions,
                     passwords=passwords or Passwords(),
                     login_limiter=SlidingWindowLimiter(settings.login_rate_limit, settings.login_rate_window_s),
                     line=line, registry=registry, http_metrics=HttpMetrics(registry), events=events,
                     alarms=alarms, alarm_sources=make_alarm_sources(settings, alarms, sessions, supervisor, recorder),
                     supervisor=supervisor, recorder=recorder)
    ctx.jobs = JobRunner(sessions, settings, ctx.events, worker_pid=lambda: supervisor.pid if supervisor else None,
                         on_finished=_release_after_sysid(line))
    ctx.data_lock = datadir.DataDirLock(settings.data_dir)
    rec = recorder
    ctx.retention = RetentionTask(engine, sessions, settings,
                                  on_alarm=lambda: rec.on_alarm if rec is not None else None,
                                  on_clear=lambda: rec.on_clear if rec is not None else None)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(startup, ctx)
        opcua: OpcUaServer | None = None
        stream_hub = None
        worker_started = False
        try:
            opcua = start_opcua(app)  # a port in use fails here, before the worker is spawned
            worker_started = True
            await anyio.to_thread.run_sync(start_worker, ctx)
            ctx.alarm_sources.start()
            stream_hub = await start_stream_hub(app)  # live-data WebSocket hub (backend/services/stream.py)
            await anyio.to_thread.run_sync(start_twin, ctx, stream_hub)  # viser 3D twin (backend/services/twin.py)
            if opcua is not None:
                await anyio.to_thread.run_sync(opcua.wait_ready)  # it started beside the worker, on its thread
            yield
        finally:
            await anyio.to_thread.run_sync(stop_twin, ctx)
            if opcua is not None:
                await anyio.to_thread.run_sync(opcua.stop)
            if stream_hub is not None:
                await stream_hub.stop()
            await anyio.to_thread.run_sync(ctx.alarm_sources.stop)
            if worker_started:
                await anyio.to_thread.run_sync(stop_worker, ctx)
            engine.dispose()
            if ctx.data_lock is not None:
                ctx.data_lock.release()

    app = R2RApp(title="R2R Supervisor", version=__version__, lifespan=lifespan,
                  openapi_url=f"{API_PREFIX}/openapi.json", docs_url="/docs", redoc_url=None,
                  description=API_DESCRIPTION, openapi_tags=TAGS,
                  servers=[{"url": f"http://{settings.host}:{settings.port}",
                            "description": "this service as configured (R2R_HOST, R2R_PORT); paths start /api/v1"}],
                  generate_unique_id_function=contract.operation_id,
                  dependencies=[Depends(contract.strict_query)])
    app.state.ctx = ctx
    def run_origin(run_id: int) -> int | None:  # run time 0 of GET /line/values: the recorder knows it first
        known = recorder.run_origin_tick(run_id) if recorder is not None else None
        return known if known is not None else runs_service.origin_tick(sessions, run_id)

    app.state.line_values = LineValuesReader(line, lambda: getattr(app.state, "stream_hub", None),
                                             run_origin=run_origin)
    include_routers(app)
    app.check_access_declared()
    app.check_contract()
    install_error_handlers(app)
    app.add_middleware(IdempotencyMiddleware, sessions=ctx.sessions)
    app.add_middleware(AuditMiddleware, sessions=ctx.sessions,
                       on_failure=lambda: ctx.http_metrics.audit_failures.inc())
    app.add_middleware(MetricsMiddleware, metrics=ctx.http_metrics)
    if settings.cors_allowed_origins:  # closed by default: no Access-Control-Allow-* header at all
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_allowed_origins, allow_credentials=False,
                           allow_methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
                           allow_headers=["Authorization", "X-API-Key", "Content-Type", "If-Match",
                                          "Idempotency-Key"],
                           expose_headers=["ETag", "X-Total-Count", "X-Samples", "X-Resolution", "Idempotent-Replayed",
                                          "X-Run-Started-At", "X-Run-Origin-Ms", "Retry-After"])
    app.add_middleware(SecurityHeadersMiddleware, frame_origins=twin_frame_origins(ctx))
    limits = contract.body_limits(api_routes(app))
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes, timeout_s=settings.body_timeout_s,
                       route_limits=lambda: limits)
    if (FRONTEND_DIR / "index.html").is_file():
        app.mount("/", StaticFiles(directory=FRONTEND_DIR, html=True), name="frontend")
    return app
