from __future__ import annotations

from typing import Literal

from pydantic import Field

from backend.schemas.common import Public
from backend.schemas.line import WorkerStatus


class DbStatus(Public):
    ok: bool
    url_kind: str
    revision: str | None
    head: str | None
    detail: str | None = None


class RecorderStatus(Public):
    """The telemetry recorder (``backend.services.recorder.RecorderStats``); counts since start-up."""

    attached: bool
    generation: int
    lag_records: int
    pending_records: int
    stored_records: int
    stored_blocks: int
    stored_bytes: int
    skipped_records: int
    dropped_records: int
    db_errors: int
    last_error: str | None
    db_failing: bool = Field(False, description="writes are failing now (disk full, read-only, locked): samples "
                             "are held in memory and retried; the service is degraded until one succeeds")
    throughput_records_s: float
    last_write_ms: float
    last_flush_age_s: float | None


class OpcUaStatus(Public):
    """The OPC UA server (docs/OPCUA.md)."""

    enabled: bool = Field(description="R2R_OPCUA_ENABLED")
    running: bool = Field(description="listening")
    endpoint: str | None = Field(description="endpoint URL, e.g. opc.tcp://127.0.0.1:4840/r2r")
    security_policies: list[str] = Field(description="offered, e.g. Basic256Sha256/SignAndEncrypt; None only "
                                         "with R2R_OPCUA_ALLOW_NONE_SECURITY")
    anonymous: bool = Field(description="anonymous read-only sessions allowed")
    clients: int | None = Field(description="connected OPC UA clients")
    detail: str | None = None


class TwinHealth(Public):
    """The viser 3D twin (``backend.services.twin``): where it listens, if it runs."""

    enabled: bool = Field(description="R2R_TWIN_ENABLED (r2r serve --no-twin turns it off)")
    running: bool
    url: str | None = Field(None, description="the twin's page, with the port viser really bound")
    port: int | None = None
    update_hz: float | None = Field(None, description="scene updates per second [Hz] (≤ 30)")
    clients: int = Field(0, description="browsers viewing the twin")
    updates: int = Field(0, description="scene updates applied since start")
    detail: str | None = Field(None, description="why it is not running, or its last error")


class JobsStatus(Public):
    """The engineering-job runner: job processes running, jobs waiting, processes allowed at once."""

    running: int
    queued: int
    workers: int


class AlarmsStatus(Public):
    """The alarm system (``backend.services.alarming``): counts now, and the sources' progress."""

    standing: int = Field(description="active or unacknowledged, not shelved, not out of service")
    active: int
    unacked: int
    shelved: int
    suppressed: int
    out_of_service: list[str] = Field(description="alarm kinds an engineer has taken out of service")
    records_evaluated: int = Field(description="telemetry records the condition alarms have seen since start")
    batches_dropped: int = Field(description="telemetry batches skipped because evaluation fell behind (0 normally)")
class TierSizeStatus(Public):
    rows: int
    bytes: int
    oldest_ms: int | None = Field(description="oldest stored time [ms since the Unix epoch]")
    newest_ms: int | None


class DatabaseStatus(Public):
    """The database's size per tier and against its disk budget (``historian.retention``)."""

    url_kind: str
    total_bytes: int | None = Field(description="the whole database on disk (SQLite: file + WAL)")
    budget_bytes: int
    used_pct: float | None
    alarm_pct: float
    tiers: dict[str, TierSizeStatus] = Field(description="raw, 100ms, 1s, 1min: this line's rows")
    retention_removed: dict[str, int] = Field(description="rows deleted by retention since start, per tier")
    measured_at_ms: int | None
    last_error: str | None = None


class Health(Public):
    status: Literal["ok", "degraded", "error"]
    worker: WorkerStatus
    db: DbStatus
    version: str
    recorder: RecorderStatus | None = None
    opcua: OpcUaStatus | None = None
    twin: TwinHealth | None = None
    jobs: JobsStatus | None = None
    alarms: AlarmsStatus | None = None
    database: DatabaseStatus | None = None
