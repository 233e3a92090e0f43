"""Who is calling: users (password → token or session cookie) and API keys (MES clients).

A :class:`Principal` is resolved once per request by ``backend.deps``; its role always comes from
the database (a demoted user's old token carries the old role, but ``token_version`` kills it).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db.base import utcnow
from backend.db.models import ApiKey, User
from backend.roles import Role
from backend.services.passwords import Passwords
from backend.services.tokens import InvalidTokenError, TokenKind, TokenSigner
from backend.settings import Settings

API_KEY_PREFIX = "r2r"
LAST_USED_RESOLUTION_S = 60.0


@dataclass(frozen=True)
class Principal:
    kind: Literal["user", "api_key"]
    id: int
    name: str
    role: Role
    via: Literal["bearer", "cookie", "api_key"]
    csrf: str | None = None


@dataclass(frozen=True)
class NewSession:
    token: str
    csrf: str
    expires_in_s: int


@dataclass(frozen=True)
class NewApiKey:
    key: str
    prefix: str
    key_hash: str


def hash_api_key(key: str) -> str:
    # API keys carry ≥ 256 bits of randomness, so a fast hash is enough (no dictionary to attack)
    return hashlib.sha256(key.encode()).hexdigest()


def new_api_key() -> NewApiKey:
    """``r2r_<prefix>_<secret>``: the prefix identifies the key, the whole key is hashed."""
    prefix = secrets.token_hex(6)
    key = f"{API_KEY_PREFIX}_{prefix}_{secrets.token_urlsafe(32)}"
    return NewApiKey(key=key, prefix=prefix, key_hash=hash_api_key(key))


class Authenticator:
    def __init__(self, settings: Settings, signer: TokenSigner, passwords: Passwords) -> None:
        self.settings, self.signer, self.passwords = settings, signer, passwords

    def check_password(self, session: Session, username: str, password: str) -> User | None:
        user = session.scalar(select(User).where(User.username == username))
        ok = self.passwords.verify(user.password_hash if user else None, password)
        if user is None or not ok or not user.active:
            return None
        user.last_login_at = utcnow()
        session.commit()
        return user

    def access_token(self, user: User) -> str:
        return self.signer.issue(user_id=user.id, username=user.username, role=Role(user.role),
                                 token_version=user.token_version, kind="access",
                                 ttl_s=self.settings.token_ttl_s)

    def new_session(self, user: User) -> NewSession:
        csrf = secrets.token_urlsafe(24)
        token = self.signer.issue(user_id=user.id, username=user.username, role=Role(user.role),
                                  token_version=user.token_version, kind="session",
                                  ttl_s=self.settings.session_ttl_s, csrf=csrf)
        return NewSession(token=token, csrf=csrf, expires_in_s=self.settings.session_ttl_s)

    def from_token(self, session: Session, token: str, kind: TokenKind) -> Principal | None:
        try:
            claims = self.signer.verify(token, kind)
        except InvalidTokenError:
            return None
        user = session.get(User, claims.user_id)
        if user is None or not user.active or user.token_version != claims.token_version:
            return None
        return Principal(kind="user", id=user.id, name=user.username, role=Role(user.role),
                         via="bearer" if kind == "access" else "cookie", csrf=claims.csrf)

    def from_api_key(self, session: Session, key: str) -> Principal | None:
        parts = key.split("_", 2)
        if len(parts) != 3 or parts[0] != API_KEY_PREFIX:
            return None
        row = session.scalar(select(ApiKey).where(ApiKey.prefix == parts[1]))
        if row is None or row.revoked_at is not None or not hmac.compare_digest(row.key_hash, hash_api_key(key)):
            return None
        now = utcnow()
        if row.expires_at is not None and row.expires_at <= now:
            return None
        if row.last_used_at is None or (now - row.last_used_at).total_seconds() > LAST_USED_RESOLUTION_S:
            row.last_used_at = now  # not on every request: a 10 Hz MES poll must not mean 10 writes/s
            session.commit()
        return Principal(kind="api_key", id=row.id, name=f"api-key:{row.name}", role=Role(row.role),
                         via="api_key")
