from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import Field

from backend.roles import Role
from backend.schemas.common import Public, Strict


class ApiKeyCreate(Strict):
    name: str = Field(min_length=1, max_length=80)
    role: Literal[Role.VIEWER, Role.OPERATOR, Role.ENGINEER] = Field(
        Role.OPERATOR, description="API keys cannot be admin: user management stays with people")
    expires_in_days: float | None = Field(None, gt=0, le=3650, description="the key stops working this many days "
                                          "from now (default: never)")


class ApiKeyRotate(Strict):
    grace_s: float = Field(0.0, ge=0, le=30 * 86400, description="the old key keeps working this long, so "
                           "clients can switch over [s]; 0 = it stops at once")
    expires_in_days: float | None = Field(None, gt=0, le=3650, description="expiry of the new key (default: the "
                                          "old key's remaining lifetime, or never)")


class ApiKeyPublic(Public):
    id: int
    name: str
    prefix: str
    role: Role
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None
    expires_at: dt.datetime | None = Field(None, description="refused after this (None: never expires)")
    replaced_by_id: int | None = Field(None, description="the key a rotation issued in its place")


class ApiKeyCreated(ApiKeyPublic):
    key: str = Field(description="the secret: shown only in this response, send it as X-API-Key")
