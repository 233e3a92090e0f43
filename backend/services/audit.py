"""The audit log: one append-only row per state-changing request.

``backend.middleware.audit`` creates an :class:`AuditContext` per request; authentication fills in
who it was, handlers add what changed (``action``, ``old`` → ``new``), and the middleware writes the
row with the result before the response completes. Secrets (passwords, keys) never go in it.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.db.models import AuditEntry


@dataclass
class AuditContext:
    actor: str | None = None
    actor_kind: str = "anonymous"
    role: str | None = None
    action: str | None = None
    old: dict[str, Any] | None = None
    new: dict[str, Any] | None = None

    def changed(self, action: str, old: dict[str, Any] | None = None,
                new: dict[str, Any] | None = None) -> None:
        self.action, self.old, self.new = action, old, new


def result_of(status: int) -> str:
    if status < 400:
        return "ok"
    if status in (401, 403, 429):
        return "denied"
    return "rejected" if status < 500 else "error"


def record(session: Session, ctx: AuditContext, *, method: str, path: str, client: str | None,
           status: int, detail: str | None) -> AuditEntry:
    entry = AuditEntry(actor=ctx.actor, actor_kind=ctx.actor_kind, role=ctx.role, client=client,
                       method=method, path=path[:400], action=ctx.action, old=ctx.old, new=ctx.new,
                       result=result_of(status), status_code=status, detail=detail)
    session.add(entry)
    session.commit()
    return entry


def query(session: Session, *, since: dt.datetime | None, until: dt.datetime | None, actor: str | None,
          limit: int, offset: int, after_id: int | None = None) -> tuple[list[AuditEntry], int]:
    """Newest first; with ``after_id`` only entries with a greater id, oldest first (incremental sync)."""
    q = select(AuditEntry)
    if after_id is not None:
        q = q.where(AuditEntry.id > after_id)
    if since is not None:
        q = q.where(AuditEntry.at >= since)
    if until is not None:
        q = q.where(AuditEntry.at < until)
    if actor is not None:
        q = q.where(AuditEntry.actor == actor)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    order = AuditEntry.id.asc() if after_id is not None else AuditEntry.id.desc()
    rows = session.scalars(q.order_by(order).limit(limit).offset(offset))
    return list(rows), total
