from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field

from backend.schemas.common import Public

RunState = Literal["running", "completed", "stopped", "tripped", "aborted"]


class RunSummary(Public):
    id: int
    recipe_name: str
    recipe_version: int
    state: RunState
    plant: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    started_by: str | None
    trip_cause: str | None
    model_id: int | None = Field(None, description="the monitor model (GET /api/v1/models/{id}) that watched the run")
    line_id: str = "line-1"


class RunPublic(RunSummary):
    recipe_snapshot: dict[str, Any]
    trip_detail: dict[str, Any] | None
    summary: dict[str, Any] | None
