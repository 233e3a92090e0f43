"""The service's OPC UA server (asyncua): namespace ``urn:r2r-supervisor``, object ``Objects/Line``.

* ``nodes`` — the address space: ``LineType``, the ``Line`` instance, engineering units;
* ``bridge`` — live values and alarms into the nodes, method calls out of them;
* ``commands`` — Start/Stop/Reset on the line service with the REST role rule and the audit log;
* ``access`` — users, roles and what a session may do;
* ``certs`` — the self-signed server certificate made at first start;
* ``server`` — the thread, event loop and life cycle.

docs/OPCUA.md is the user's description. :func:`from_context` builds the server for an app.
"""

from __future__ import annotations

from typing import Any

from backend.context import AppContext
from backend.services.alarming.records import AlarmFilter, list_alarms, record
from backend.services.line_values import LineValuesReader
from backend.services.opcua.access import ServiceUserManager, password_checker
from backend.services.opcua.commands import LineCommands
from backend.services.opcua.server import OpcUaInfo, OpcUaServer, OpcUaStartError

__all__ = ["OpcUaInfo", "OpcUaServer", "OpcUaStartError", "from_context"]

INITIAL_ALARMS_MAX = 1000


def from_context(ctx: AppContext, values: LineValuesReader) -> OpcUaServer:
    """The OPC UA server on the app's users, line, events and alarms (not started)."""
    users = ServiceUserManager(password_checker(ctx.sessions, lambda: ctx.auth), ctx.login_limiter,
                               allow_anonymous=ctx.settings.opcua_allow_anonymous)

    def initial_alarms() -> list[dict[str, Any]]:
        with ctx.sessions() as session:
            rows, _ = list_alarms(session, AlarmFilter("active"), limit=INITIAL_ALARMS_MAX, offset=0)
            return [record(r) for r in reversed(rows)]

    return OpcUaServer(ctx.settings, values=values, commands=LineCommands(ctx.sessions, ctx.line), events=ctx.events,
                       users=users, initial_alarms=initial_alarms)
