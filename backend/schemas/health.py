from __future__ import annotations

from typing import Literal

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
    throughput_records_s: float
    last_write_ms: float
    last_flush_age_s: float | None


class Health(Public):
    status: Literal["ok", "degraded", "error"]
    worker: WorkerStatus
    db: DbStatus
    version: str
    recorder: RecorderStatus | None = None
