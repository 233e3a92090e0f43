"""Alarms (basic): raise, clear, acknowledge, list.

An alarm "needs attention" while it is active or not yet acknowledged (ISA-18.2's standing alarms);
``state=active`` lists those, ``state=history`` everything, newest first. Shelving and the full
lifecycle come later; the table already has ``shelved_until``, ``shelved_by`` and ``suppressed``.
"""

from __future__ import annotations

from typing import Any, Literal

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from backend.db.base import utcnow
from backend.db.models import ALARM_PRIORITIES, Alarm
from backend.errors import ConflictError, NotFoundError

Priority = Literal["low", "medium", "high", "critical"]


def raise_alarm(session: Session, kind: str, message: str, priority: Priority, *,
                values: dict[str, Any] | None = None, run_id: int | None = None) -> Alarm:
    if priority not in ALARM_PRIORITIES:
        raise ValueError(f"alarm priority {priority!r}: expected one of {', '.join(ALARM_PRIORITIES)}")
    alarm = Alarm(kind=kind, message=message, priority=priority, values=values, run_id=run_id,
                  active=True, acknowledged=False, suppressed=False)
    session.add(alarm)
    session.commit()
    return alarm


def clear_alarm(session: Session, alarm_id: int) -> Alarm:
    """The condition has returned to normal (the alarm stays listed until acknowledged)."""
    alarm = get_alarm(session, alarm_id)
    if alarm.active:
        alarm.active = False
        alarm.cleared_at = utcnow()
        session.commit()
    return alarm


def get_alarm(session: Session, alarm_id: int) -> Alarm:
    alarm = session.get(Alarm, alarm_id)
    if alarm is None:
        raise NotFoundError(f"no alarm with id {alarm_id}")
    return alarm


def acknowledge(session: Session, alarm_id: int, by: str, comment: str | None) -> Alarm:
    alarm = get_alarm(session, alarm_id)
    if alarm.acknowledged:
        when = f" at {alarm.acked_at:%Y-%m-%d %H:%M:%S} UTC" if alarm.acked_at else ""
        raise ConflictError(f"alarm {alarm_id} was already acknowledged by {alarm.acked_by}{when}")
    alarm.acknowledged = True
    alarm.acked_by, alarm.acked_at, alarm.ack_comment = by, utcnow(), comment
    session.commit()
    return alarm


def list_alarms(session: Session, state: Literal["active", "history"], *, limit: int,
                offset: int) -> tuple[list[Alarm], int]:
    q = select(Alarm)
    if state == "active":
        q = q.where(or_(Alarm.active.is_(True), Alarm.acknowledged.is_(False)))
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = session.scalars(q.order_by(Alarm.raised_at.desc(), Alarm.id.desc()).limit(limit).offset(offset))
    return list(rows), total


def unacknowledged_count(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(Alarm).where(Alarm.acknowledged.is_(False))) or 0
