"""Between the service and the ``Line`` nodes: live values in, alarms as events, method calls out.

Runs on the OPC UA server's event loop (``backend.services.opcua.server``):

* :meth:`LineBridge.publish` writes one :class:`~backend.services.line_values.LineValues` snapshot.
  Each analog value gets the tick's **source timestamp** (when the service read it from the worker)
  and status ``Good``, or ``UncertainLastUsableValue`` when the values are not live (no worker, or a
  record older than 0.5 s); before the first record they are ``BadWaitingForInitialData``. Tags such
  as ``State`` are written when they change.
* :meth:`LineBridge.alarm` turns an ``alarm`` event of the service's bus into an
  ``AlarmConditionType`` event from ``Line`` (ConditionName = the alarm's kind, Severity from its
  priority, ActiveState/AckedState, Retain while it needs attention), so ``ConditionRefresh`` replays
  every alarm that still needs attention.
* :meth:`LineBridge.call` runs a method's command on a worker thread (it waits for the control worker)
  and maps the outcome to an OPC UA status code, with the reason in ``LastCommandResult``.
"""

from __future__ import annotations

import asyncio
import copy
import datetime as dt
import logging
from collections.abc import Callable, Mapping
from typing import Any, Final

from asyncua import Server, ua
from asyncua.server.event_generator import EventGenerator

from backend.services.line_values import LineValues
from backend.services.opcua.access import CALLER
from backend.services.opcua.commands import Caller, Outcome, OutcomeKind
from backend.services.opcua.nodes import ANALOG, LineNodes, node_id, status, ua_time

log = logging.getLogger(__name__)

SEVERITY: Final[dict[str, int]] = {"low": 250, "medium": 500, "high": 700, "urgent": 900, "critical": 900}
"""OPC UA event severity (1–1000) of each alarm priority."""
STATUS: Final[dict[OutcomeKind, int]] = {
    "denied": ua.StatusCodes.BadUserAccessDenied, "not_found": ua.StatusCodes.BadNotFound,
    "refused": ua.StatusCodes.BadInvalidState, "invalid": ua.StatusCodes.BadInvalidArgument}
"""Status code of each refused outcome (the HTTP status of REST: 403, 404, 409, 422)."""
_GOOD: Final = status(ua.StatusCodes.Good)
_STALE: Final = status(ua.StatusCodes.UncertainLastUsableValue)


def _utc(text: object) -> dt.datetime | None:
    if not isinstance(text, str):
        return None
    try:
        stamp = dt.datetime.fromisoformat(text)
    except ValueError:
        return None
    return stamp if stamp.tzinfo is not None else stamp.replace(tzinfo=dt.UTC)


class LineBridge:
    """The service side of the ``Line`` nodes (module docstring)."""

    def __init__(self, server: Server, nodes: LineNodes) -> None:
        self._server, self._nodes = server, nodes
        self._tags: dict[str, Any] = {}
        self._analog_status: ua.StatusCode | None = None
        self._last_tick: int | None = None
        self._alarm_gen: EventGenerator | None = None
        self._alarm_template: Any = None
        self._attention: set[int] = set()

    async def setup(self) -> None:
        """Analog values wait for their first record; ``Line`` becomes an event notifier for alarms."""
        waiting = ua.DataValue(StatusCode=status(ua.StatusCodes.BadWaitingForInitialData),
                               ServerTimestamp=ua_time(dt.datetime.now(dt.UTC)))
        for spec in ANALOG:
            await self._server.write_attribute_value(self._nodes.variables[spec.name], waiting)
        self._alarm_gen = await self._server.get_event_generator(ua.ObjectIds.AlarmConditionType,
                                                                 self._nodes.line)
        self._alarm_template = copy.deepcopy(self._alarm_gen.event)

    # --- values ----------------------------------------------------------------------------------
    async def _write(self, name: str, variant: ua.Variant, source: dt.datetime, now: dt.datetime,
                     code: ua.StatusCode = _GOOD) -> None:
        await self._server.write_attribute_value(self._nodes.variables[name], ua.DataValue(
            variant, StatusCode=code, SourceTimestamp=ua_time(source), ServerTimestamp=ua_time(now)))

    async def set_tag(self, name: str, variant: ua.Variant, *, force: bool = False) -> None:
        """Write a tag if its value changed (or ``force``)."""
        if not force and self._tags.get(name) == variant.Value:
            return
        self._tags[name] = variant.Value
        now = dt.datetime.now(dt.UTC)
        await self._write(name, variant, now, now)

    async def publish(self, v: LineValues) -> None:
        now = dt.datetime.now(dt.UTC)
        await self.set_tag("State", ua.Variant(v.state, ua.VariantType.String))
        await self.set_tag("Recipe", ua.Variant(v.recipe or "", ua.VariantType.String))
        await self.set_tag("RecipeVersion", ua.Variant(v.recipe_version or 0, ua.VariantType.Int32))
        await self.set_tag("RunId", ua.Variant(v.run_id or 0, ua.VariantType.Int64))
        await self.set_tag("TripCause", ua.Variant(v.trip_cause or "", ua.VariantType.String))
        await self.set_tag("ModelId", ua.Variant(v.model_id or "", ua.VariantType.String))
        await self.set_tag("Live", ua.Variant(v.live, ua.VariantType.Boolean))
        if v.tick is None or v.source_timestamp is None:
            return
        quality = _GOOD if v.live else _STALE
        if v.tick == self._last_tick and quality == self._analog_status:
            return  # nothing new since the last write
        self._last_tick, self._analog_status = v.tick, quality
        source = v.source_timestamp
        for spec in ANALOG:
            value = v.values[spec.field]
            if value is None:
                await self._write(spec.name, ua.Variant(None, ua.VariantType.Null), source, now,
                                  status(ua.StatusCodes.BadOutOfRange))
            else:
                await self._write(spec.name, ua.Variant(value, ua.VariantType.Double), source, now, quality)
        await self._write("Tick", ua.Variant(v.tick, ua.VariantType.Int64), source, now, quality)

    # --- alarms ----------------------------------------------------------------------------------
    async def alarm(self, data: Mapping[str, Any], at: dt.datetime | None = None) -> None:
        """One alarm record (``id``, ``kind``, ``message``, ``priority``, ``active``, ``acknowledged``)
        as an AlarmConditionType event; records without an integer ``id`` or a ``kind`` are skipped."""
        gen, template = self._alarm_gen, self._alarm_template
        alarm_id, kind = data.get("id"), data.get("kind")
        if gen is None or not isinstance(alarm_id, int) or isinstance(alarm_id, bool) or not isinstance(kind, str):
            log.warning("OPC UA: alarm event without an id and a kind skipped: %r", dict(data))
            return
        active, acked = bool(data.get("active", True)), bool(data.get("acknowledged", False))
        message = str(data.get("message") or kind)
        event = copy.deepcopy(template)
        event.NodeId = node_id(self._nodes.idx, f"Line.Alarm.{alarm_id}")  # the ConditionId
        event.ConditionName = kind
        event.Severity = SEVERITY.get(str(data.get("priority")), 500)
        event.Retain = active or not acked
        event.EnabledState = ua.LocalizedText("Enabled")
        setattr(event, "EnabledState/Id", True)
        event.ActiveState = ua.LocalizedText("Active" if active else "Inactive")
        setattr(event, "ActiveState/Id", active)
        event.AckedState = ua.LocalizedText("Acknowledged" if acked else "Unacknowledged")
        setattr(event, "AckedState/Id", acked)
        gen.event = event
        await gen.trigger(time_attr=at, message=message)
        (self._attention.add if event.Retain else self._attention.discard)(alarm_id)
        await self.set_tag("ActiveAlarms", ua.Variant(len(self._attention), ua.VariantType.UInt32))

    async def alarm_event(self, data: Mapping[str, Any], ts: str) -> None:
        await self.alarm(data, _utc(ts))

    # --- methods ---------------------------------------------------------------------------------
    async def call(self, method: str, run: Callable[[Caller], Outcome]) -> ua.StatusCode | list[ua.Variant]:
        """Run ``run(caller)`` on a worker thread for the session's user (access module docstring)."""
        user = CALLER.get()
        name = user.name if user is not None and user.service_role is not None else None
        outcome = await asyncio.to_thread(run, Caller(name))
        who = name or "anonymous"
        await self.set_tag("LastCommandResult", ua.Variant(f"{method} by {who}: {outcome.message}",
                                                           ua.VariantType.String), force=True)
        if not outcome.ok:
            log.info("OPC UA: %s by %s refused: %s", method, who, outcome.message)
            return status(STATUS[outcome.kind])
        log.info("OPC UA: %s by %s: %s", method, who, outcome.message)
        if outcome.run_id is not None:
            return [ua.Variant(outcome.run_id, ua.VariantType.Int64)]
        return []
