"""The notifier: from the alarm events on the bus to messages on the channels, never in the alarm's way.

::

    AlarmManager ──publish──▶ EventBus ──on_event (put_nowait; a full queue drops, counted)──▶ events queue
                                                                                                  │ notifier thread
        rules (DB) ◀── match: line, kinds, min_priority; the chain on call now (rules.Rule) ◀──────┘
        deliveries (DB, queued) ──▶ one bounded queue and one sender thread per channel kind ──▶ SMTP, webhook, MQTT
                                         attempt → sent | retrying (backoff b·2ⁿ⁻¹) | dead (after R retries)

The bus calls :meth:`Notifier.on_event` inside the alarm manager's lock, so it only puts the record on a bounded
queue: a channel that hangs for its whole timeout delays a sender thread of its own kind, never an alarm, the
notifier's matching, or the other channel kinds. Every poll (``R2R_NOTIFY_POLL_S``) the notifier thread
re-submits the retries that are due and walks the escalations: an alarm still unacknowledged (and neither
shelved nor suppressed) ``escalate_after_s`` after the last step goes to the next recipient on call.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.alarming import queries
from backend.alarming.notify import store
from backend.alarming.notify.channels import SENDERS, SendError
from backend.alarming.notify.compose import compose
from backend.alarming.notify.rules import Rule, parse
from backend.alarming.notify.secrets import SecretBox, SecretError
from backend.db.alarm_tables import CHANNEL_KINDS, NotificationDelivery, NotificationEscalation, NotificationRule
from backend.db.base import utcnow
from backend.db.tables import Alarm
from backend.errors import ConflictError
from backend.platform.events import Event, EventBus

log = logging.getLogger(__name__)

ANNOUNCED: Final = frozenset({"raised", "reannounced", "unsuppressed"})
"""Alarm event actions after which an operator must be told (the alarm is announced)."""
DETAIL_MAX: Final = 300


@dataclass(frozen=True)
class NotifySettings:
    queue: int = 1000
    retries: int = 5
    backoff_s: float = 2.0
    timeout_s: float = 10.0
    poll_s: float = 1.0
    timezone: str = "UTC"


class Notifier:
    """See the module docstring. ``start(box)`` once the service's secret key is known."""

    def __init__(self, sessions: sessionmaker[Session], events: EventBus, *, line_id: str,
                 settings: NotifySettings | None = None, clock: Callable[[], dt.datetime] = utcnow) -> None:
        self.sessions, self.events, self.line_id = sessions, events, line_id
        self.settings = s = settings or NotifySettings()
        self.clock = clock
        self.secrets: SecretBox | None = None
        # None in a queue is the wake-up ``stop()`` sends: its threads end now, not at their next poll
        self._events: queue.Queue[dict[str, Any] | None] = queue.Queue(s.queue)
        self._sends: dict[str, queue.Queue[int | None]] = {k: queue.Queue(s.queue) for k in CHANNEL_KINDS}
        self._inflight: set[int] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._unsubscribe: Callable[[], None] | None = None
        self.dropped_events = 0
        """Alarm events dropped because the notifier's queue was full (its thread stalled)."""

    # --- life cycle ---------------------------------------------------------------------------------
    def start(self, box: SecretBox) -> None:
        if self._threads:
            return
        self.secrets = box
        self._stop.clear()
        self._unsubscribe = self.events.subscribe(self.on_event)
        self._threads = [threading.Thread(target=self._main, name="r2r-notify", daemon=True)]
        self._threads += [threading.Thread(target=self._sender, args=(kind,), name=f"r2r-notify-{kind}", daemon=True)
                          for kind in CHANNEL_KINDS]
        for thread in self._threads:
            thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        self._stop.set()
        wakes: list[queue.Queue[Any]] = [self._events, *self._sends.values()]
        for q in wakes:
            with contextlib.suppress(queue.Full):  # a full queue's thread is busy: it sees the stop next
                q.put_nowait(None)
        for thread in self._threads:
            thread.join(timeout_s)
        self._threads = []

    # --- the bus (any thread, inside the alarm manager's lock: never block) --------------------------
    def on_event(self, event: Event) -> None:
        data = event.data
        if event.topic != "alarm" or data.get("action") not in ANNOUNCED or data.get("suppressed"):
            return
        if data.get("shelved_until") is not None:
            return
        try:
            self._events.put_nowait(dict(data))
        except queue.Full:
            self.dropped_events += 1
            log.warning("notifier: event queue full; alarm %s not notified", data.get("id"))

    # --- the notifier thread -------------------------------------------------------------------------
    def _main(self) -> None:
        next_poll = 0.0
        while not self._stop.is_set():
            try:
                alarm = self._events.get(timeout=self.settings.poll_s)
            except queue.Empty:
                alarm = None
            if self._stop.is_set():  # stop()'s wake-up (None), or a stop while it waited
                break
            try:
                if alarm is not None:
                    self.notify(alarm)
                now = self.clock().timestamp()
                if now >= next_poll:
                    next_poll = now + self.settings.poll_s
                    self.poll()
            except SQLAlchemyError:  # the database is down: try again at the next event or poll
                log.exception("notifier: database error")
            except Exception:
                log.exception("notifier: failed")

    def _rules(self, session: Session) -> list[Rule]:
        rows = session.scalars(select(NotificationRule).where(NotificationRule.line_id == self.line_id,
                                                               NotificationRule.enabled.is_(True)))
        return [parse(r.id, r.name, r.line_id, r.rule) for r in rows]

    def notify(self, alarm: Mapping[str, Any]) -> list[int]:
        """Deliveries for every rule ``alarm`` (an alarm record) matches: step 0 to the first recipient on call,
        and the rule's escalation armed. Returns the delivery ids."""
        now, made = self.clock(), []
        with self.sessions() as session:
            for rule in self._rules(session):
                if not rule.matches(alarm, self.line_id):
                    continue
                chain = rule.chain(now, self.settings.timezone)
                if not chain:
                    log.warning("notifier: rule %s: nobody on call for alarm %s", rule.name, alarm.get("id"))
                    continue
                made += self._deliver(session, alarm, rule, 0, chain[0].channel, chain[0].to, "raised", now)
                if rule.escalate_after_s is not None and alarm.get("id") is not None:
                    esc = session.get(NotificationEscalation, (alarm["id"], rule.id)) or NotificationEscalation(
                        alarm_id=alarm["id"], rule_id=rule.id)
                    esc.step, esc.done, esc.escalate_after_s = 0, False, rule.escalate_after_s
                    esc.due_at = now + dt.timedelta(seconds=rule.escalate_after_s)
                    session.add(esc)
            session.commit()
        self._submit_all(made)
        return made

    def _deliver(self, session: Session, alarm: Mapping[str, Any], rule: Rule | None, step: int, channel_name: str,
                 to: str, event: str, now: dt.datetime) -> list[int]:
        channel = store.channels_by_name(session, [channel_name]).get(channel_name)
        if channel is None or not channel.enabled:
            log.warning("notifier: channel %r missing or disabled; alarm %s not sent", channel_name, alarm.get("id"))
            return []
        row = store.new_delivery(session, line_id=self.line_id, alarm_id=alarm.get("id"),
                                 rule_id=rule.id if rule else None, channel=channel, recipient=to, step=step,
                                 event=event, now=now)
        row.payload = queries.json_safe(compose(alarm, line_id=self.line_id, event=event, step=step, recipient=to,
                                                delivery_id=row.id, now=now))
        return [row.id]

    def test(self, channel_name: str, to: str) -> int | None:
        """A test message on a channel (``POST /notifications/channels/{id}/test``); the delivery id."""
        now = self.clock()
        sample = {"id": None, "kind": "test", "priority": "low", "message": "Test of the notification channel",
                  "raised_at": now.isoformat(), "state": "cleared", "guidance": None, "config_version": None}
        with self.sessions() as session:
            made = self._deliver(session, sample, None, 0, channel_name, to, "test", now)
            session.commit()
        self._submit_all(made)
        return made[0] if made else None

    def poll(self) -> None:
        """Retries that are due, and the escalation steps that are due."""
        now = self.clock()
        with self.sessions() as session:
            due = list(session.scalars(select(NotificationDelivery.id).where(
                NotificationDelivery.line_id == self.line_id, NotificationDelivery.status.in_(("queued", "retrying")),
                NotificationDelivery.next_attempt_at <= now)))
            made = self._escalate(session, now)
            session.commit()
        self._submit_all([*due, *made])

    def _escalate(self, session: Session, now: dt.datetime) -> list[int]:
        made: list[int] = []
        rules = {r.id: r for r in self._rules(session)}
        for esc in session.scalars(select(NotificationEscalation).where(NotificationEscalation.done.is_(False),
                                                                        NotificationEscalation.due_at <= now)):
            alarm, rule = session.get(Alarm, esc.alarm_id), rules.get(esc.rule_id)
            if alarm is None or rule is None or alarm.acknowledged or alarm.suppressed or alarm.shelved_until:
                esc.done, esc.due_at = True, None
                continue
            chain = rule.chain(now, self.settings.timezone)
            nxt = esc.step + 1
            if nxt >= len(chain):
                esc.done, esc.due_at = True, None
                log.warning("notifier: alarm %d unacknowledged and no further recipient on call (rule %s)",
                            alarm.id, rule.name)
                continue
            made += self._deliver(session, queries.record(alarm), rule, nxt, chain[nxt].channel, chain[nxt].to,
                                  "escalated", now)
            esc.step, esc.due_at = nxt, now + dt.timedelta(seconds=esc.escalate_after_s)
        return made

    # --- sending ---------------------------------------------------------------------------------------
    def _submit_all(self, ids: list[int]) -> None:
        if not ids:
            return
        with self.sessions() as session:
            kinds = {d.id: d.channel_id for d in session.scalars(select(NotificationDelivery).where(
                NotificationDelivery.id.in_(ids)))}
            channel_kind = {c.id: c.kind for c in store.list_channels(session)}
        for delivery_id in ids:
            kind = channel_kind.get(kinds.get(delivery_id) or -1)
            with self._lock:
                if kind is None or delivery_id in self._inflight:
                    continue
                self._inflight.add(delivery_id)
            try:
                self._sends[kind].put_nowait(delivery_id)
            except queue.Full:  # left queued: the next poll submits it again
                with self._lock:
                    self._inflight.discard(delivery_id)

    def _sender(self, kind: str) -> None:
        q = self._sends[kind]
        while not self._stop.is_set():
            try:
                delivery_id = q.get(timeout=0.2)
            except queue.Empty:
                continue
            if delivery_id is None:  # stop()'s wake-up
                continue
            try:
                self.attempt(delivery_id)
            except Exception:
                log.exception("notifier: delivery %d failed unexpectedly", delivery_id)
            finally:
                with self._lock:
                    self._inflight.discard(delivery_id)

    def attempt(self, delivery_id: int) -> str:
        """One attempt of a delivery; its new status."""
        with self.sessions() as session:
            row = store.get_delivery(session, delivery_id)
            channel = store.get_channel(session, row.channel_id) if row.channel_id else None
            if row.status in ("sent", "dead"):
                return row.status
            if row.next_attempt_at is not None and row.next_attempt_at > self.clock():
                # not due: a poll read it as due just before its last attempt ended and set the backoff
                return row.status
            config, kind = (dict(channel.config), channel.kind) if channel else ({}, "")
            try:
                secret = store.channel_secret(channel, self._box()) if channel else None
            except SecretError as exc:
                return self._record(session, row, False, str(exc), permanent=True)
            payload, to = dict(row.payload), row.recipient
        if channel is None:
            with self.sessions() as session:
                return self._record(session, store.get_delivery(session, delivery_id), False,
                                    "its channel was deleted", permanent=True)
        try:
            detail = SENDERS[kind](config, secret, to, payload, self.settings.timeout_s)
            ok, permanent = True, False
        except SendError as exc:
            detail, ok, permanent = str(exc), False, exc.permanent
        with self.sessions() as session:
            status = self._record(session, store.get_delivery(session, delivery_id), ok, detail, permanent=permanent)
        (log.info if ok else log.warning)("notifier: delivery %d (%s to %s): %s — %s", delivery_id, kind, to, status,
                                          detail)
        return status

    def _record(self, session: Session, row: NotificationDelivery, ok: bool, detail: str, *, permanent: bool) -> str:
        now = self.clock()
        row.attempts = [*row.attempts, {"at": now.isoformat(), "ok": ok, "detail": detail[:DETAIL_MAX]}]
        if ok:
            row.status, row.sent_at, row.next_attempt_at = "sent", now, None
        elif permanent or len(row.attempts) > self.settings.retries:
            row.status, row.next_attempt_at = "dead", None
        else:
            wait = self.settings.backoff_s * 2 ** (len(row.attempts) - 1)
            row.status, row.next_attempt_at = "retrying", now + dt.timedelta(seconds=wait)
        session.commit()
        return row.status

    def retry(self, delivery_id: int) -> None:
        """Send a delivery of the dead-letter list again (``POST /notifications/deliveries/{id}/retry``): one more
        attempt, recorded after the earlier ones; failing, it is dead again."""
        with self.sessions() as session:
            row = store.get_delivery(session, delivery_id)
            if row.status != "dead":
                raise ConflictError(f"delivery {delivery_id} is {row.status}: only a dead one is retried by hand")
            row.status, row.next_attempt_at = "queued", self.clock()
            session.commit()
        self._submit_all([delivery_id])

    def _box(self) -> SecretBox:
        if self.secrets is None:
            raise SecretError("the notifier has not started: no secret key")
        return self.secrets
