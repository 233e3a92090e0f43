"""``/api/v1/audit``: the append-only record of state-changing requests (engineer and up)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated

from fastapi import APIRouter, Query, Response

from backend.api import API_PREFIX
from backend.deps import Engineer, SessionDep
from backend.schemas.audit import AuditPublic
from backend.schemas.common import TOTAL_COUNT, AfterId, Limit, Offset
from backend.services import audit

router = APIRouter(prefix=f"{API_PREFIX}/audit", tags=["audit"])


def _utc(t: dt.datetime | None) -> dt.datetime | None:
    """Times without a zone are taken as UTC."""
    return None if t is None else (t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t)


@router.get("", summary="Newest first; filter by time [since, until) and actor (total in X-Total-Count); "
            "with after_id, the entries after it oldest first (incremental sync)",
            responses={200: {"headers": TOTAL_COUNT}})
def list_audit(_: Engineer, session: SessionDep, response: Response, since: dt.datetime | None = None,
               until: dt.datetime | None = None,
               actor: Annotated[str | None, Query(max_length=80)] = None,
               after_id: AfterId = None, limit: Limit = 100, offset: Offset = 0) -> list[AuditPublic]:
    rows, total = audit.query(session, since=_utc(since), until=_utc(until), actor=actor, limit=limit,
                              offset=offset, after_id=after_id)
    response.headers["X-Total-Count"] = str(total)
    return [AuditPublic.model_validate(e) for e in rows]
