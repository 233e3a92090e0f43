from __future__ import annotations

from typing import Literal

from backend.roles import Role
from backend.schemas.common import Public


class Token(Public):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_in_s: int


class SessionInfo(Public):
    """Returned by login; ``csrf_token`` is also in the readable ``r2r_csrf`` cookie and must be sent
    back as the ``X-CSRF-Token`` header on every state-changing request."""

    username: str
    role: Role
    csrf_token: str
    expires_in_s: int


class Me(Public):
    kind: Literal["user", "api_key"]
    id: int
    name: str
    role: Role
    via: Literal["bearer", "cookie", "api_key"]
