"""The service's runtime wiring, in one place: what is built, what feeds what, in which order it starts.

::

                       commands (START, STOP, …)                status 20 Hz, worker lost
    WorkerLineService ───────────────────────▶ Supervisor ─────────────────────────────▶ WorkerLineService
      (backend.line)                         (backend.line)                               LineBook → derive →
            ▲                                      │ spawns, owns                         state events, GET /line,
            │ flush, trip record, counters          ▼                                     OPC UA State, twin
            │                               control worker (1 kHz)
            │                                      │ telemetry ring (shared memory)
            │                                      ▼
            │                           TelemetryReader (backend.telemetry.reader): the one reader
            │        lossless (every record, in order, own thread)     │     latest value (may skip)
            └──── TripCapture, WinderWatch ◀─────────────────────────────┼──────▶ StreamHub → WebSocket clients
                  Recorder → historian (database)                         ├──────▶ Twin (viser)
                  AlarmSources → AlarmManager (conditions, health)        └──────▶ reader.latest → GET /line/values,
                  ConditionWatch → health indicators, maintenance alarms,            OPC UA tags
                                   indicator history (GET /condition)

Every alarm is raised through the one :class:`~backend.alarming.AlarmManager` built here and passed to
whoever raises one (the line's bookkeeping, the recorder, the winder watch, the alarm sources, the
retention task); what the database refuses is kept by the one :class:`~backend.platform.deferred.DeferredWrites`.

:func:`build` makes the parts (nothing runs yet); :func:`startup` does what happens once before the service
answers (data dir, migrations, seeding, the first admin, crash recovery); :func:`start` and :func:`stop`
run and end the parts, in the order of the diagram (producers after their consumers, and the reverse at the
end). ``backend.app`` calls them from its lifespan.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy.engine import make_url
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend import bootstrap
from backend.alarming import AlarmManager
from backend.alarming.conditions import ConditionSettings
from backend.alarming.config import AlarmConfigStore, SeedDefaults
from backend.alarming.notify.dispatcher import Notifier, NotifySettings
from backend.alarming.notify.secrets import SecretBox
from backend.alarming.queries import AlarmFilter, active_kinds, list_alarms, record
from backend.alarming.sources import AlarmSources, HealthSettings
from backend.context import AppContext, Telemetry
from backend.db.migrate import head_revision, upgrade_head
from backend.db.session import make_engine, make_sessionmaker, url_kind
from backend.historian.retention import RetentionTask
from backend.jobs.runner import JobRunner
from backend.line.bookkeeping import LineTelemetry
from backend.line.commissioning import RigCommissioning, RigPort
from backend.line.presence import LinePresence, hmi_url
from backend.line.service import LineService, NoWorkerLineService
from backend.line.state_events import state_event_data
from backend.line.supervisor import Supervisor, WorkerConfig
from backend.line.trip_capture import TripCapture
from backend.line.values import LineValuesReader
from backend.line.winder_watch import WinderWatch
from backend.line.worker_line import WorkerLineService
from backend.platform import audit_retention, datadir
from backend.platform.audit_retention import AuditRetention
from backend.platform.deferred import DeferredWrites
from backend.platform.events import EventBus
from backend.platform.metrics import HttpMetrics, Registry
from backend.records import commissioning as rig_records
from backend.records import machine
from backend.records import runs as runs_service
from backend.records.order_tags import OrderTags
from backend.registry import models as model_registry
from backend.security.auth import Authenticator
from backend.security.passwords import Passwords
from backend.security.ratelimit import LoginLimiter, SlidingWindowLimiter
from backend.security.tokens import TokenSigner
from backend.settings import Settings, resolve_secret_key
from backend.telemetry.condition import ConditionWatch
from backend.telemetry.hub import StreamHub
from backend.telemetry.hub_client import Snapshot
from backend.telemetry.reader import TelemetryReader, WorkerSource
from backend.telemetry.recorder import Backlog, Recorder
from backend.telemetry.twin import Twin
from control_core.condition.alarms import PREFIX as MAINTENANCE_PREFIX

if TYPE_CHECKING:
    from backend.opcua import OpcUaServer
    from backend.sparkplug import SparkplugNode

log = logging.getLogger(__name__)

OPCUA_INITIAL_ALARMS_MAX = 1000
"""Active alarms the OPC UA server announces as conditions when it starts."""
CONDITION_STATE_FILE = "condition.json"
"""The condition monitor's saved state, in the data dir (``backend.telemetry.condition``)."""


def database_dir(settings: Settings) -> Path:
    """Where the database's file lives (SQLite), else the data dir: the disk the free-space alarm watches."""
    url = make_url(settings.database_url)
    if url_kind(settings.database_url) == "sqlite" and url.database not in (None, "", ":memory:"):
        return Path(url.database).expanduser().resolve().parent
    return settings.data_dir


def _alarm_sources(settings: Settings, alarms: AlarmManager, sessions: sessionmaker[Session],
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


def _maintenance_kinds(sessions: sessionmaker[Session], line_id: str) -> list[str]:
    """This line's active maintenance alarms' kinds (the condition watch adopts them at start)."""
    with sessions() as session:
        return active_kinds(session, line_id, MAINTENANCE_PREFIX)


def alarm_config(settings: Settings, sessions: sessionmaker[Session]) -> AlarmConfigStore:
    """The master alarm database of this line, its first edition made from ``R2R_ALARM_*`` (docs/ALARMS.md)."""
    owned = {name: float(getattr(settings, name)) for name in (
        "alarm_prewarning_fraction", "alarm_roll_warning_s", "alarm_recorder_backlog_s", "alarm_disk_free_min_mb",
        "alarm_deadline_burst_misses")}
    return AlarmConfigStore(sessions, settings.line_id, defaults=SeedDefaults(
        on_delay_s=settings.alarm_on_delay_s, off_delay_s=settings.alarm_off_delay_s,
        deadband_pct=settings.alarm_deadband_pct, settings=owned))


def _backlog(reader: TelemetryReader, name: str) -> Callable[[], Backlog]:
    def backlog() -> Backlog:
        stats = reader.stats()
        queued = next((c.queued_records for c in stats.consumers if c.name == name), 0)
        return Backlog(stats.attached, stats.generation, stats.lag_records + queued)

    return backlog


def _register_gauges(registry: Registry, recorder: Recorder, supervisor: Supervisor,
                     reader: TelemetryReader) -> None:
    """Recorder, reader and worker figures on ``/metrics``."""
    def stat(field: str) -> Callable[[], float]:
        return lambda: float(getattr(recorder.stats(), field))

    for name, help_text, field in (
        ("r2r_recorder_lag_records", "Records published by the worker, not yet taken by the recorder.", "lag_records"),
        ("r2r_recorder_stored_records", "Telemetry records stored since start.", "stored_records"),
        ("r2r_recorder_skipped_records", "Records lost to ring overruns since start.", "skipped_records"),
        ("r2r_recorder_dropped_records", "Records dropped after database write failures since start.",
         "dropped_records"),
        ("r2r_recorder_db_errors", "Database write errors of the recorder since start.", "db_errors"),
    ):
        registry.register_gauge(name, help_text, stat(field))
    registry.register_gauge("r2r_telemetry_skipped_records", "Telemetry records the reader lost to ring overruns.",
                            lambda: float(reader.skipped_records))

    def status(attr: str) -> Callable[[], float | None]:
        def read() -> float | None:
            snap = supervisor.status()
            return None if snap is None else float(getattr(snap, attr))
        return read

    for name, attr, text in (
            ("r2r_worker_tick_compute_p50_us", "compute_p50_us", "Control tick compute time, median [µs]."),
            ("r2r_worker_tick_compute_p99_us", "compute_p99_us", "Control tick compute time, p99 [µs]."),
            ("r2r_worker_tick_compute_max_us", "compute_max_us", "Control tick compute time, maximum [µs]."),
            ("r2r_worker_lateness_p99_us", "lateness_p99_us", "Tick wake-up lateness, 99th percentile [µs]."),
            ("r2r_worker_lateness_max_us", "lateness_max_us", "Tick wake-up lateness, maximum [µs]."),
            ("r2r_worker_deadline_misses", "deadline_misses", "Ticks that missed their deadline since the "
                                                              "worker started."),
            ("r2r_worker_tick", "tick", "Last tick of the control worker.")):
        registry.register_gauge(name, text, status(attr))


def stream_snapshot(line: LineService, alarms: AlarmManager) -> Snapshot:
    """What a new stream client is told first: the line's state, the standing alarms (blocking: the hub calls
    it on a worker thread)."""
    state = state_event_data(line.state(), previous=None, cause="snapshot")
    try:
        standing, alarm_seq = alarms.standing_snapshot()
    except SQLAlchemyError:  # the line state still goes out; alarm events follow as they happen
        log.exception("live stream: the standing alarms could not be read for a new client's snapshot")
        standing, alarm_seq = [], 0
    return Snapshot(state, standing, alarm_seq)


def build(settings: Settings, *, line: LineService | None = None, passwords: Passwords | None = None,
          telemetry_source: WorkerSource | None = None) -> AppContext:
    """Every part of one service for ``settings`` (module docstring), not started. By default the line is
    the supervised control worker on ``settings.plant``; ``line`` replaces it (then no worker is started:
    test fakes, or ``NoWorkerLineService``), and ``telemetry_source`` gives that app a telemetry reader on
    rings of the test's making. ``passwords`` is the password hasher (tests use a cheap one)."""
    engine = make_engine(settings.database_url)
    registry = Registry()
    sessions = make_sessionmaker(engine)
    events = EventBus()
    deferred = DeferredWrites()
    alarms = AlarmManager(sessions, events, shelve_max_minutes=settings.alarm_shelve_max_minutes,
                          first_out_window_s=settings.alarm_first_out_window_s, deferred=deferred,
                          line_id=settings.line_id, config=alarm_config(settings, sessions),
                          flood_group_after=settings.alarm_flood_group_after)
    supervisor: Supervisor | None = None
    if line is None:
        supervisor = Supervisor(WorkerConfig(plant=settings.plant, log_path=settings.data_dir / "worker.log",
                                             winder=settings.winder, quanser_sdk=settings.quanser_sdk,
                                             virtual_rig=settings.virtual_rig, spin_us=settings.worker_spin_us,
                                             segments_file=settings.data_dir / "worker.segments"))
        telemetry_source = supervisor
    reader = TelemetryReader(telemetry_source) if telemetry_source is not None else None
    recorder = (Recorder(sessions, alarms=alarms, deferred=deferred, backlog=_backlog(reader, Recorder.name),
                         line_id=settings.line_id) if reader is not None and supervisor is not None else None)
    trips, winder = TripCapture(), WinderWatch(alarms)
    condition = ConditionWatch(alarms, sessions, line_id=settings.line_id,
                               state_path=settings.data_dir / CONDITION_STATE_FILE,
                               standing=functools.partial(_maintenance_kinds, sessions, settings.line_id))
    if line is None:
        if reader is None or supervisor is None:
            raise RuntimeError("the worker-backed line needs the supervisor and its telemetry reader")
        flush_trips = functools.partial(reader.flush, consumers=(TripCapture.name,))
        line = WorkerLineService(sessions, supervisor, LineTelemetry(reader.flush, flush_trips, trips, winder),
                                 alarms=alarms,
                                 events=events, deferred=deferred, plant=settings.plant, line_id=settings.line_id,
                                 model_for=model_registry.selector(sessions, settings.models_dir, settings.line_id),
                                 nominal_for=machine.nominal_provider(sessions, settings.line_id),
                                 calibration_for=rig_records.calibration_provider(sessions, settings.line_id),
                                 start_gate=rig_records.start_gate(sessions, settings.line_id, settings.plant),
                                 faults=supervisor.config.simulated)
    alarm_sources = _alarm_sources(settings, alarms, sessions, supervisor, recorder)
    worker_line = line
    hub = StreamHub((lambda: reader.attached) if reader is not None else (lambda: False), registry=registry,
                    events=events, snapshot=lambda: stream_snapshot(worker_line, alarms),
                    queue_messages=settings.stream_frame_queue,
                    event_queue_messages=settings.stream_event_queue_messages, event_lag_s=settings.stream_event_lag_s)
    if reader is not None:  # a test's app without a worker has no runs to record: no recorder
        for lossless in (trips, winder, alarm_sources, condition, recorder):
            if lossless is not None:
                reader.add_lossless(lossless)
        reader.add_latest(hub)
        if supervisor is not None and recorder is not None:
            _register_gauges(registry, recorder, supervisor, reader)

    def run_origin(run_id: int) -> int | None:  # run time 0 of GET /line/values: the recorder knows it first
        known = recorder.run_origin_tick(run_id) if recorder is not None else None
        return known if known is not None else runs_service.origin_tick(sessions, run_id)

    # a test's own fake line has no rig to commission: commissioning is refused as without a worker
    rig_port: RigPort = line if isinstance(line, WorkerLineService | NoWorkerLineService) \
        else NoWorkerLineService(settings.plant)
    rig = RigCommissioning(sessions, rig_port, plant=settings.plant, line_id=settings.line_id,
                           virtual=settings.plant == "quanser" and settings.quanser_sdk == "virtual")
    logins = LoginLimiter(per_user_address=settings.login_rate_limit, per_user=settings.login_rate_limit_user,
                          per_address=settings.login_rate_limit_address, window_s=settings.login_rate_window_s,
                          delay_s=settings.login_user_delay_s)
    ctx = AppContext(settings=settings, engine=engine, sessions=sessions, passwords=passwords or Passwords(),
                     login_limiter=logins,
                     line=line, registry=registry, http_metrics=HttpMetrics(registry), events=events, alarms=alarms,
                     alarm_sources=alarm_sources, supervisor=supervisor, recorder=recorder, deferred=deferred,
                     telemetry=Telemetry(reader, hub, trips, winder, condition),
                     values=LineValuesReader(line, reader, status=supervisor.status if supervisor is not None
                                             else lambda: None, run_origin=run_origin), commissioning=rig)
    served = line

    def on_job_finished(job_id: int, kind: str) -> None:  # an identification's end lifts its interlock
        if kind == "sysid":
            served.release()

    ctx.jobs = JobRunner(sessions, settings, events, worker_pid=lambda: supervisor.pid if supervisor else None,
                         on_finished=on_job_finished)
    ctx.presence = LinePresence(sessions, line, events, line_id=settings.line_id, plant=settings.plant,
                                hmi_url=hmi_url(settings.public_url, settings.host, settings.port))
    if settings.notify_enabled:
        ctx.notifier = Notifier(sessions, events, line_id=settings.line_id, settings=NotifySettings(
            queue=settings.notify_queue, retries=settings.notify_retries, backoff_s=settings.notify_backoff_s,
            timeout_s=settings.notify_timeout_s, poll_s=settings.notify_poll_s, timezone=settings.notify_timezone))
    ctx.data_lock = datadir.DataDirLock(settings.data_dir)
    audit_rules = AuditRetention(anonymous_days=settings.audit_anonymous_days,
                                 retention_days=settings.audit_retention_days, max_rows=settings.audit_max_rows)
    ctx.retention = RetentionTask(engine, sessions, settings, alarms=alarms,
                                  also=lambda: audit_retention.prune(sessions, audit_rules))
    ctx.anon_limiter = SlidingWindowLimiter(settings.anon_rate_limit, settings.anon_rate_window_s)
    return ctx


def startup(ctx: AppContext) -> None:
    """Everything the service does once before it answers requests (blocking; run in a thread): the data dir
    and its lock, the signing key, migrations, the built-in recipes, the first admin, the shipped models, the
    telemetry a killed service left in its worker's ring, runs and jobs a crash left behind."""
    settings = ctx.settings
    if ctx.data_lock is not None:  # DataDirBusyError: another service (or a restore) has this data dir
        ctx.data_lock.acquire()
    datadir.prepare(settings.data_dir, settings.database_url)  # 0700 dir, 0600 database files
    ctx.auth = Authenticator(settings, TokenSigner(resolve_secret_key(settings)), ctx.passwords)
    upgrade_head(ctx.engine)
    ctx.db_head = head_revision()
    ctx.alarms.config.load()  # the master alarm database: kinds it has not seen yet get their first edition
    with ctx.sessions() as session:
        seeded = bootstrap.seed(session)
        admin = bootstrap.bootstrap_admin(session, settings, ctx.passwords)
    if seeded:
        log.info("seeded built-in recipes: %s", ", ".join(seeded))
    if admin is not None and admin.password_file is not None:  # the password itself goes to the file only
        print(f"\nR2R Supervisor: created user '{admin.username}' with a generated password: it is in "
              f"{admin.password_file} (mode 0600; read it once, then delete it). Set R2R_ADMIN_PASSWORD to "
              "choose it.\n", file=sys.stderr, flush=True)
    elif admin is not None:
        log.info("created user %r with the password from R2R_ADMIN_PASSWORD", admin.username)
    recover_telemetry(ctx)
    with ctx.sessions() as session:
        aborted = bootstrap.recover_runs(session, ctx.alarms, settings.line_id)
        registered = bootstrap.register_models(session, settings)
        failed_jobs = bootstrap.fail_stale_jobs(session, settings)
    if isinstance(ctx.line, WorkerLineService):
        for run_id in aborted:  # its telemetry is all stored (recovered above): its records_stored holds
            try:
                ctx.line.records.summarize(run_id, flush=False)
            except Exception:  # an old run this version cannot summarise must not keep the service down
                log.exception("run %d: no summary", run_id)
    if aborted:
        log.warning("runs left running by an earlier crash, now aborted: %s", aborted)
    if registered:
        log.info("registered the shipped monitor models: %s", ", ".join(f"{m.name} v{m.version}" for m in registered))
    if failed_jobs:
        log.warning("jobs left running by an earlier stop, now failed: %s", failed_jobs)


def recover_telemetry(ctx: AppContext) -> int:
    """Store what the worker of a killed service wrote into its ring after the recorder's last commit
    (``TelemetryReader.recover``); the ring is unlinked when the supervisor starts. Returns the records read."""
    supervisor, reader = ctx.supervisor, ctx.telemetry.reader
    names = supervisor.left_behind() if supervisor is not None else None
    if names is None or reader is None:
        return 0
    n = reader.recover(names)
    stored = ctx.recorder.stats().recovered_records if ctx.recorder is not None else 0
    log.warning("telemetry left by the previous service in %s: %d records read, %d not yet stored were stored",
                names.ring, n, stored)
    return n


def start(ctx: AppContext) -> None:
    """Start the parts, consumers before producers (blocking; run in a thread, after :func:`startup`)."""
    reader = ctx.telemetry.reader
    if reader is not None:
        reader.start()
    ctx.alarm_sources.start()
    if ctx.notifier is not None:
        ctx.notifier.start(SecretBox(resolve_secret_key(ctx.settings)))
    if ctx.supervisor is not None:
        ctx.supervisor.configure(ctx.commissioning.worker_config(ctx.supervisor.config))  # the card's settings
        ctx.supervisor.start()
    if isinstance(ctx.line, WorkerLineService):
        ctx.line.sync_model()
        ctx.commissioning.log_safety()
        if ctx.settings.plant == "quanser":
            log.info("load-cell calibration: %s", ctx.commissioning.apply_calibration())
    if ctx.jobs is not None:
        ctx.jobs.start()
    if ctx.retention is not None:
        ctx.retention.start()
    if ctx.presence is not None:
        ctx.presence.start()


def stop(ctx: AppContext) -> None:
    """Jobs and retention stopped, worker down (SIGTERM, then SIGKILL), the telemetry read to its end and
    stored, an active run ended ``aborted``, kept writes tried once more."""
    if ctx.jobs is not None:
        ctx.jobs.shutdown()
    if ctx.retention is not None:
        ctx.retention.stop()
    ctx.alarm_sources.stop()
    if ctx.supervisor is not None:
        ctx.supervisor.shutdown()
    if ctx.notifier is not None:  # after the worker: a trip at the end is still told
        ctx.notifier.stop()
    reader = ctx.telemetry.reader
    if reader is not None:
        reader.stop()
    if isinstance(ctx.line, WorkerLineService):
        ctx.line.shutdown()
    if ctx.presence is not None:
        ctx.presence.stop()
    ctx.deferred.retry()
    ctx.deferred.stop()


def start_opcua(ctx: AppContext) -> OpcUaServer | None:
    """Start the OPC UA server unless ``R2R_OPCUA_ENABLED`` is false (docs/OPCUA.md); OpcUaStartError at once if
    its port is taken and ``R2R_OPCUA_PORT_BUSY=fail``. Listening follows on its own thread."""
    if not ctx.settings.opcua_enabled:
        return None
    from backend.opcua.access import ServiceUserManager  # asyncua loads only when wanted
    from backend.opcua.methods import AlarmCommands, LineCommands
    from backend.opcua.server import OpcUaServer

    users = ServiceUserManager(allow_anonymous=ctx.settings.opcua_allow_anonymous)

    commands = LineCommands(ctx.sessions, ctx.line, ctx.settings.line_id)
    server = OpcUaServer(ctx.settings, values=ctx.values, commands=commands,
                         events=ctx.events, users=users, logins=ctx.logins,
                         orders=OrderTags(ctx.sessions, ctx.settings.line_id),
                         initial_alarms=lambda: _standing_alarms(ctx),
                         alarm_commands=AlarmCommands(ctx.sessions, ctx.alarms))
    server.start()
    ctx.opcua = server
    return server


def _standing_alarms(ctx: AppContext) -> list[dict[str, Any]]:
    """The alarms that need attention now (as alarm records), for a protocol server that starts."""
    with ctx.sessions() as session:
        rows, _ = list_alarms(session, ctx.settings.line_id, AlarmFilter("active"), limit=OPCUA_INITIAL_ALARMS_MAX,
                              offset=0)
        return [record(r) for r in reversed(rows)]


def start_sparkplug(ctx: AppContext) -> SparkplugNode | None:
    """The line as a Sparkplug B edge node when ``R2R_MQTT_URL`` is set and a worker feeds live data
    (docs/MQTT.md): a latest-value consumer of the telemetry reader and a subscriber of the event bus, on a
    thread of its own; a broker that is down or slow delays nothing else."""
    from backend.sparkplug import SparkplugConfig, SparkplugNode
    from backend.sparkplug.metrics import LineTags

    config, reader = SparkplugConfig.from_settings(ctx.settings), ctx.telemetry.reader
    if config is None or reader is None:
        return None
    tags = LineTags(ctx.line, OrderTags(ctx.sessions, ctx.settings.line_id), attached=lambda: reader.attached)
    node = SparkplugNode(config, tags, ctx.events, attached=lambda: reader.attached,
                         initial_alarms=lambda: _standing_alarms(ctx))
    reader.add_latest(node)
    node.start()
    ctx.sparkplug = node
    return node


def stop_sparkplug(ctx: AppContext) -> None:
    """DDEATH and NDEATH published, disconnected (before the worker stops: the births' values were live)."""
    if ctx.sparkplug is not None:
        ctx.sparkplug.stop()


def start_twin(ctx: AppContext) -> None:
    """Start the viser 3D twin (blocking; run in a thread) when the settings ask for it and a worker feeds live
    data: a latest-value consumer of the telemetry reader. A twin that cannot start is logged and left out: the
    service runs on, and ``GET /api/v1/health`` says why in ``twin.detail``."""
    settings, reader = ctx.settings, ctx.telemetry.reader
    if not settings.twin_enabled or ctx.supervisor is None or reader is None:
        return
    line = ctx.line

    def trip_kind() -> str | None:
        trip = line.state().trip
        return trip.kind if trip is not None else None

    twin = Twin(settings.twin_port, update_hz=settings.twin_update_hz,  # loopback only: /twin/ proxies it
                tension_scale_n=settings.twin_tension_scale_n, trip_kind=trip_kind)
    ctx.twin = twin
    try:
        twin.start()
    except Exception as exc:  # e.g. viser missing or no port to bind: the HMI shows the reason
        log.error("3D twin not started: %s", exc)
        twin.stop()
        twin.detail = f"failed to start: {exc}"
        return
    reader.add_latest(twin)


def stop_twin(ctx: AppContext) -> None:
    if ctx.twin is not None:
        ctx.twin.stop()
