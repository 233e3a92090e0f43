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


class Health(Public):
    status: Literal["ok", "degraded", "error"]
    worker: WorkerStatus
    db: DbStatus
    version: str
