"""``/api/v1/alarms``: standing alarms, history, acknowledge."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from backend.api import API_PREFIX
from backend.deps import AuditDep, Operator, SessionDep, Viewer
from backend.schemas.alarms import AckRequest, AlarmPublic
from backend.services import alarms

router = APIRouter(prefix=f"{API_PREFIX}/alarms", tags=["alarms"])


@router.get("", summary="active = active or unacknowledged; history = all, newest first")
def list_alarms(_: Viewer, session: SessionDep, response: Response,
                state: Literal["active", "history"] = "active",
                limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                offset: Annotated[int, Query(ge=0)] = 0) -> list[AlarmPublic]:
    rows, total = alarms.list_alarms(session, state, limit=limit, offset=offset)
    response.headers["X-Total-Count"] = str(total)
    return [AlarmPublic.model_validate(a) for a in rows]


@router.post("/{alarm_id}/ack", responses={404: {"description": "no such alarm"},
                                           409: {"description": "already acknowledged"}})
def acknowledge(alarm_id: int, who: Operator, session: SessionDep, audit: AuditDep,
                body: AckRequest | None = None) -> AlarmPublic:
    comment = body.comment if body else None
    alarm = alarms.acknowledge(session, alarm_id, who.name, comment)
    audit.changed("alarm.ack", {"id": alarm.id, "acknowledged": False},
                  {"id": alarm.id, "acknowledged": True, "comment": comment})
    return AlarmPublic.model_validate(alarm)
