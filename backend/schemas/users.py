from __future__ import annotations

import datetime as dt

from pydantic import Field

from backend.roles import Role
from backend.schemas.common import Public, Strict
from backend.services.passwords import MIN_PASSWORD_LEN

Username = Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.@\-]*$")


class UserCreate(Strict):
    username: str = Username
    password: str = Field(min_length=MIN_PASSWORD_LEN, max_length=256)
    role: Role = Role.VIEWER


class UserUpdate(Strict):
    password: str | None = Field(None, min_length=MIN_PASSWORD_LEN, max_length=256)
    role: Role | None = None
    active: bool | None = None


class UserPublic(Public):
    id: int
    username: str
    role: Role
    active: bool
    created_at: dt.datetime
    updated_at: dt.datetime
    last_login_at: dt.datetime | None
