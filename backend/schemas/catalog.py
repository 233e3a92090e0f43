"""Fault-monitor model versions and background jobs (tables exist; filled by later features)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from backend.schemas.common import Public


class ModelPublic(Public):
    id: int
    name: str
    version: int
    kind: str
    active: bool
    metrics: dict[str, Any] | None
    created_at: dt.datetime
    created_by: str | None


class JobPublic(Public):
    id: int
    kind: str
    state: str
    progress: float
    params: dict[str, Any] | None
    result: dict[str, Any] | None
    error: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    ended_at: dt.datetime | None
    created_by: str | None
