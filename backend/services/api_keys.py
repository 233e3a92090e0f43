"""API keys for MES clients: the secret is shown once at creation and stored only as a hash."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db.base import utcnow
from backend.db.models import ApiKey
from backend.errors import ConflictError, NotFoundError
from backend.roles import Role
from backend.services.auth import new_api_key


def create_key(session: Session, name: str, role: Role, created_by_id: int | None) -> tuple[ApiKey, str]:
    """Store a new key; returns the row and the secret (never stored, never shown again)."""
    fresh = new_api_key()
    row = ApiKey(name=name, prefix=fresh.prefix, key_hash=fresh.key_hash, role=role.value,
                 created_by_id=created_by_id)
    session.add(row)
    session.commit()
    return row, fresh.key


def list_keys(session: Session) -> list[ApiKey]:
    return list(session.scalars(select(ApiKey).order_by(ApiKey.id)))


def revoke_key(session: Session, key_id: int) -> ApiKey:
    row = session.get(ApiKey, key_id)
    if row is None:
        raise NotFoundError(f"no API key with id {key_id}")
    if row.revoked_at is not None:
        raise ConflictError(f"API key {key_id} ({row.name!r}) is already revoked")
    row.revoked_at = utcnow()
    session.commit()
    return row
