"""Who an OPC UA client is, and what it may do: the service's users and roles over OPC UA.

* **Identity.** A client activates its session with a user name and password; :class:`ServiceUserManager`
  checks them against the service's users (``Authenticator.check_password``, the same argon2 check as
  ``POST /auth/token``, under the same failed-login limiter, keyed ``<username>|opcua``). Anonymous
  sessions exist only with ``R2R_OPCUA_ALLOW_ANONYMOUS`` and are read-only.
* **Services.** :class:`ServiceRuleset` lets every activated session browse, read, subscribe and call
  methods, and nobody write attributes, change the address space or update history: every change goes
  through a method, and each method checks the caller's role itself (operator or higher for Start, Stop
  and Reset; ``backend.services.opcua.commands``).
* **The caller of a method.** asyncua runs the ruleset check and the request it admits in the same
  task (``UaProcessor._process_message``), and awaits an ``async`` method callback in that task, so
  the check leaves the session's user in :data:`CALLER` for the callback to read. A callback that
  finds no :class:`ServiceUser` there refuses (fail safe).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import USER_TYPES, SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager
from sqlalchemy.orm import Session, sessionmaker

from backend.roles import Role
from backend.services.auth import Authenticator
from backend.services.ratelimit import SlidingWindowLimiter

log = logging.getLogger(__name__)

PasswordCheck = Callable[[str, str], "tuple[str, Role] | None"]

_READ_ONLY_TYPES = frozenset(USER_TYPES) - {
    ua.ObjectIds.WriteRequest_Encoding_DefaultBinary,
}
"""Request types an activated session may send (asyncua's user set less Write; node management is
not in it)."""


@dataclass
class ServiceUser(User):
    """An asyncua session user that knows the service's role (None: anonymous, read-only)."""

    service_role: Role | None = None


CALLER: ContextVar[ServiceUser | None] = ContextVar("r2r_opcua_caller", default=None)
"""The user of the request being processed (module docstring)."""


def password_checker(sessions: sessionmaker[Session], auth: Callable[[], Authenticator]) -> PasswordCheck:
    """``check(username, password) -> (username, role)`` against the service's users, or None."""

    def check(username: str, password: str) -> tuple[str, Role] | None:
        with sessions() as session:
            user = auth().check_password(session, username, password)
            return (user.username, Role(user.role)) if user is not None else None

    return check


class ServiceUserManager(UserManager):
    """asyncua's user manager on the service's users (module docstring)."""

    def __init__(self, check: PasswordCheck, limiter: SlidingWindowLimiter, *, allow_anonymous: bool) -> None:
        self._check, self._limiter, self._allow_anonymous = check, limiter, allow_anonymous

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:
        if not username:
            if self._allow_anonymous:
                return ServiceUser(role=UserRole.Anonymous, name=None, service_role=None)
            return None
        key = f"{username}|opcua"
        if self._limiter.retry_after_s(key) is not None:
            log.warning("OPC UA: login of %r refused: too many failed logins", username[:80])
            return None
        try:
            found = self._check(username, password or "")
        except Exception:  # a database problem must refuse the login, not kill the session handler
            log.exception("OPC UA: checking the password of %r failed", username[:80])
            return None
        if found is None:
            self._limiter.hit(key)
            log.info("OPC UA: login of %r refused: wrong user name or password", username[:80])
            return None
        self._limiter.reset(key)
        name, role = found
        log.info("OPC UA: %s (%s) logged in", name, role.value)
        return ServiceUser(role=UserRole.User, name=name, service_role=role)


class ServiceRuleset(SimpleRoleRuleset):
    """Read, browse, subscribe and call for every activated session; no writes, no node management."""

    def __init__(self) -> None:
        super().__init__()
        self._allowed = frozenset(ua.NodeId(ua.Int32(t)) for t in _READ_ONLY_TYPES)

    def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
        CALLER.set(user if isinstance(user, ServiceUser) else None)
        return action_type_id in self._allowed
