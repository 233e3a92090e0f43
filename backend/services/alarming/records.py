"""Reading alarms: the public record of a row, the ``GET /alarms`` filters, the standing set, counts."""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from typing import Any, Final, Literal, get_args

from sqlalchemy import ColumnElement, Select, and_, func, not_, or_, select
from sqlalchemy.orm import Session

from backend.db.models import Alarm
from backend.schemas.alarms import AlarmPublic
from backend.services.alarming.catalog import KINDS

StateFilter = Literal["active", "unacked", "shelved", "suppressed", "history"]
STATE_FILTERS: Final[tuple[str, ...]] = get_args(StateFilter)
_FIELDS: Final = tuple(f for f in AlarmPublic.model_fields if f != "category")


def to_public(alarm: Alarm) -> AlarmPublic:
    """The API/event record of ``alarm`` (its ``category`` from the catalog; ``system`` if unknown)."""
    entry = KINDS.get(alarm.kind)
    return AlarmPublic.model_validate({**{f: getattr(alarm, f) for f in _FIELDS},
                                       "category": entry.category if entry else "system"})


def record(alarm: Alarm) -> dict[str, Any]:
    """``to_public(alarm)`` as JSON-compatible data (datetimes as ISO 8601 strings)."""
    return to_public(alarm).model_dump(mode="json")


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no NaN or infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def standing() -> ColumnElement[bool]:
    """The alarms an operator must see (ISA-18.2 standing alarms): active or not yet acknowledged,
    and neither shelved nor out of service."""
    return and_(or_(Alarm.active.is_(True), Alarm.acknowledged.is_(False)), Alarm.shelved_until.is_(None),
                Alarm.suppressed.is_(False))


@dataclass(frozen=True)
class AlarmFilter:
    """``GET /alarms`` filters (``None`` = any). ``from_``/``to`` bound ``raised_at`` as ``[from_, to)``."""

    state: StateFilter = "active"
    kind: str | None = None
    priority: str | None = None
    run_id: int | None = None
    from_: dt.datetime | None = None
    to: dt.datetime | None = None

    def query(self) -> Select[Alarm]:
        q = select(Alarm)
        if self.state == "active":
            q = q.where(standing())
        elif self.state == "unacked":
            q = q.where(Alarm.acknowledged.is_(False), Alarm.suppressed.is_(False))
        elif self.state == "shelved":
            q = q.where(Alarm.shelved_until.is_not(None))
        elif self.state == "suppressed":
            q = q.where(Alarm.suppressed.is_(True))
        if self.kind is not None:
            q = q.where(Alarm.kind == self.kind)
        if self.priority is not None:
            q = q.where(Alarm.priority == self.priority)
        if self.run_id is not None:
            q = q.where(Alarm.run_id == self.run_id)
        if self.from_ is not None:
            q = q.where(Alarm.raised_at >= self.from_)
        if self.to is not None:
            q = q.where(Alarm.raised_at < self.to)
        return q


def list_alarms(session: Session, where: AlarmFilter, *, limit: int, offset: int,
                after_id: int | None = None) -> tuple[list[Alarm], int]:
    """Matching alarms, newest first, and how many match in all; with ``after_id`` only alarms with a
    greater id, oldest first (incremental sync: each alarm once, in the order they were raised)."""
    q = where.query()
    if after_id is not None:
        q = q.where(Alarm.id > after_id)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    order = (Alarm.id.asc(),) if after_id is not None else (Alarm.raised_at.desc(), Alarm.id.desc())
    rows = session.scalars(q.order_by(*order).limit(limit).offset(offset))
    return list(rows), total


def standing_alarms(session: Session) -> list[Alarm]:
    """The standing alarms, oldest first (the order a late-joining client is told them)."""
    return list(session.scalars(select(Alarm).where(standing()).order_by(Alarm.raised_at, Alarm.id)))


def counts(session: Session) -> dict[str, int]:
    """``{"standing", "active", "unacked", "shelved", "suppressed"}`` for ``GET /health``."""
    def n(*where: Any) -> int:
        return int(session.scalar(select(func.count()).select_from(Alarm).where(*where)) or 0)

    return {"standing": n(standing()), "active": n(Alarm.active.is_(True)),
            "unacked": n(Alarm.acknowledged.is_(False), not_(Alarm.suppressed)),
            "shelved": n(Alarm.shelved_until.is_not(None)), "suppressed": n(Alarm.suppressed.is_(True))}
