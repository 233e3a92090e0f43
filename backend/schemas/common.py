from __future__ import annotations

from pydantic import BaseModel, ConfigDict

INT64_MAX = 2**63 - 1
"""The largest id or version the database holds: every integer a request names a row by is bounded by
it, so a bigger one is a 422 naming the limit and never reaches the database (found by schemathesis:
SQLite raised OverflowError, a 500)."""


class Strict(BaseModel):
    """Request bodies: unknown fields are an error, not silently dropped."""

    model_config = ConfigDict(extra="forbid")


class Public(BaseModel):
    """Response bodies, built from ORM rows."""

    model_config = ConfigDict(from_attributes=True)
