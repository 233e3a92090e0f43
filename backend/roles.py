"""User roles, ordered by privilege: ``viewer < operator < engineer < admin``."""

from __future__ import annotations

from enum import StrEnum


class Role(StrEnum):
    VIEWER = "viewer"
    OPERATOR = "operator"
    ENGINEER = "engineer"
    ADMIN = "admin"

    @property
    def rank(self) -> int:
        return ROLE_ORDER.index(self)

    def at_least(self, other: Role) -> bool:
        return self.rank >= other.rank


ROLE_ORDER: tuple[Role, ...] = (Role.VIEWER, Role.OPERATOR, Role.ENGINEER, Role.ADMIN)
ROLE_VALUES: tuple[str, ...] = tuple(r.value for r in ROLE_ORDER)
