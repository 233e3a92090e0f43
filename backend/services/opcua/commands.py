"""The line commands of the OPC UA methods: the same line service, role rule and audit log as REST.

``Start(recipe)``, ``Stop()`` and ``Reset()`` call :class:`~backend.services.line.LineService` as
``POST /api/v1/line/start|stop|reset`` do, after the same check: the caller must hold ``operator`` or a
higher role — read again from the database at each call, so a user deactivated or demoted since the
OPC UA session began is refused. Every call, accepted or not, is one audit row (method ``OPCUA``,
path ``opc.tcp Line.<Method>``) with the HTTP status the same request would get on REST, so the audit
log reads the same whichever way a command came.

Blocking (database, and the worker's acknowledgement of up to 2 s): the OPC UA server runs these on a
worker thread, never on its event loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.db.models import User
from backend.errors import NotFoundError
from backend.roles import Role
from backend.services import audit, recipes
from backend.services.audit import AuditContext
from backend.services.line import LineService
from control_core.errors import InterlockError

MIN_ROLE: Final = Role.OPERATOR
RECIPE_NAME_MAX: Final = 80
OutcomeKind = Literal["ok", "denied", "not_found", "refused", "invalid"]
HTTP_STATUS: Final[dict[OutcomeKind, int]] = {"ok": 202, "denied": 403, "not_found": 404, "refused": 409,
                                              "invalid": 422}


@dataclass(frozen=True)
class Caller:
    """Who calls: a service user name, or None for an anonymous session."""

    name: str | None


@dataclass(frozen=True)
class Outcome:
    kind: OutcomeKind
    message: str
    run_id: int | None = None

    @property
    def ok(self) -> bool:
        return self.kind == "ok"


class LineCommands:
    """Start / Stop / Reset for the OPC UA server (module docstring)."""

    def __init__(self, sessions: sessionmaker[Session], line: LineService) -> None:
        self._sessions, self._line = sessions, line

    def start(self, caller: Caller, recipe: object) -> Outcome:
        def start(session: Session, who: str) -> Outcome:
            if not isinstance(recipe, str) or not 1 <= len(recipe) <= RECIPE_NAME_MAX:
                return Outcome("invalid", f"recipe: must be a recipe name of 1 to {RECIPE_NAME_MAX} characters, "
                                          f"got {repr(recipe)[:40]}")
            resolved = recipes.resolve(session, recipe)
            run_id = self._line.start(resolved, who)
            return Outcome("ok", f"started run {run_id} of {resolved.name} v{resolved.version}", run_id)

        return self._run(caller, "Start", "line.start", {"recipe": str(recipe)[:RECIPE_NAME_MAX]}, start)

    def stop(self, caller: Caller) -> Outcome:
        def stop(session: Session, who: str) -> Outcome:
            self._line.stop()
            return Outcome("ok", "stop accepted")

        return self._run(caller, "Stop", "line.stop", None, stop)

    def reset(self, caller: Caller) -> Outcome:
        def reset(session: Session, who: str) -> Outcome:
            self._line.reset()
            return Outcome("ok", "reset accepted")

        return self._run(caller, "Reset", "line.reset", None, reset)

    def _run(self, caller: Caller, method: str, action: str, new: dict[str, Any] | None,
             fn: Callable[[Session, str], Outcome]) -> Outcome:
        with self._sessions() as session:
            role = self._role(session, caller)
            ctx = AuditContext(actor=caller.name, actor_kind="user" if caller.name else "anonymous",
                               role=role.value if role else None)
            ctx.changed(action, {"state": self._line.state().state}, new)
            if caller.name is None:
                outcome = Outcome("denied", f"{method} refused: anonymous sessions may only read; log in as a "
                                            f"user with role {MIN_ROLE.value} or higher")
            elif role is None:
                outcome = Outcome("denied", f"{method} refused: user {caller.name!r} is no longer active")
            elif not role.at_least(MIN_ROLE):
                outcome = Outcome("denied", f"{method} refused: requires role {MIN_ROLE.value} or higher; "
                                            f"{caller.name} is {role.value}")
            else:
                try:
                    outcome = fn(session, caller.name)
                except InterlockError as exc:
                    outcome = Outcome("refused", str(exc))
                except NotFoundError as exc:
                    outcome = Outcome("not_found", str(exc))
            if outcome.run_id is not None:
                ctx.new = {**(ctx.new or {}), "run_id": outcome.run_id}
            audit.record(session, ctx, method="OPCUA", path=f"opc.tcp Line.{method}", client=None,
                         status=HTTP_STATUS[outcome.kind], detail=None if outcome.ok else outcome.message)
        return outcome

    @staticmethod
    def _role(session: Session, caller: Caller) -> Role | None:
        """The caller's role now (None: anonymous, unknown or inactive)."""
        if caller.name is None:
            return None
        user = session.scalar(select(User).where(User.username == caller.name))
        return Role(user.role) if user is not None and user.active else None
