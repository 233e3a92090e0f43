"""Service-level errors; the app translates them to HTTP at one place (``backend/api/errors.py``).

They subclass ``control_core.errors.R2RError`` so the CLI reports them like any other project error.
"""

from __future__ import annotations

from control_core.errors import ConfigError, R2RError


class NotFoundError(R2RError, LookupError):
    """The named resource does not exist (→ 404)."""


class ConflictError(R2RError, RuntimeError):
    """The request clashes with the stored state, e.g. a name already taken (→ 409)."""


class PreconditionFailedError(R2RError, RuntimeError):
    """An ``If-Match`` precondition does not hold: the resource changed since the client read it (→ 412)."""


class FieldError(ConfigError):
    """One input field is invalid for a reason only the service can see (→ 422 naming the field)."""

    def __init__(self, field: str, message: str, value: object = None) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message
        self.value = value
