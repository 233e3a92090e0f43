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


class ApiKeyPublic(Public):
    id: int
    name: str
    prefix: str
    role: Role
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None


class ApiKeyCreated(ApiKeyPublic):
    key: str = Field(description="the secret: shown only in this response, send it as X-API-Key")
