"""Everything one app instance holds, built by ``create_app`` and reached through ``backend.deps``."""

from __future__ import annotations

from dataclasses import dataclass, field

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from backend.services.alarming import AlarmManager
from backend.services.alarming.sources import AlarmSources
from backend.services.auth import Authenticator
from backend.services.datadir import DataDirLock
from backend.services.events import EventBus
from backend.services.historian.retention import RetentionTask
from backend.services.jobs.runner import JobRunner
from backend.services.line import LineService
from backend.services.metrics import HttpMetrics, Registry
from backend.services.passwords import Passwords
from backend.services.ratelimit import SlidingWindowLimiter
from backend.services.recorder import Recorder
from backend.services.supervisor import Supervisor
from backend.services.twin import Twin
from backend.settings import Settings


@dataclass
class AppContext:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    passwords: Passwords
    login_limiter: SlidingWindowLimiter
    line: LineService
    registry: Registry
    http_metrics: HttpMetrics
    events: EventBus
    """Line, alarm, run, job and model events for every push transport (``backend.services.events``)."""
    alarms: AlarmManager
    """Every alarm state change goes through it (``backend.services.alarming``)."""
    alarm_sources: AlarmSources
    """The thread that raises and clears condition and health alarms."""
    db_head: str | None = None
    supervisor: Supervisor | None = None
    """The control-worker supervisor (None when the app runs without a worker, e.g. an injected line)."""
    recorder: Recorder | None = None
    data_lock: DataDirLock | None = None
    """The data dir's lock, held while the app runs (``backend.services.datadir``)."""
    retention: RetentionTask | None = None
    """Retention, disk budget and database sizes (``backend.services.historian.retention``)."""
    twin: Twin | None = None
    """The viser 3D twin (None when turned off or when the app runs without a worker)."""
    jobs: JobRunner | None = None
    """The engineering-job runner (``backend.services.jobs.runner``), started in the app's lifespan."""
    _auth: Authenticator | None = field(default=None, repr=False)

    @property
    def auth(self) -> Authenticator:
        if self._auth is None:
            raise RuntimeError("the app has not started: the signing key is resolved in its lifespan")
        return self._auth

    @auth.setter
    def auth(self, value: Authenticator) -> None:
        self._auth = value
