from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from backend.schemas.common import Public, Strict


class AlarmPublic(Public):
    id: int
    kind: str
    message: str
    priority: str
    run_id: int | None
    values: dict[str, Any] | None
    active: bool
    acknowledged: bool
    raised_at: dt.datetime
    cleared_at: dt.datetime | None
    acked_at: dt.datetime | None
    acked_by: str | None
    ack_comment: str | None
    shelved_until: dt.datetime | None
    suppressed: bool


class AckRequest(Strict):
    comment: str | None = Field(None, max_length=2000)
