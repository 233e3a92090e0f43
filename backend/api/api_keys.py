"""``/api/v1/api-keys``: keys for MES clients (admin only); the secret is returned once."""

from __future__ import annotations

from fastapi import APIRouter, status

from backend.api import API_PREFIX
from backend.deps import Admin, AuditDep, SessionDep
from backend.roles import Role
from backend.schemas.api_keys import ApiKeyCreate, ApiKeyCreated, ApiKeyPublic
from backend.schemas.common import IdPath
from backend.services import api_keys

router = APIRouter(prefix=f"{API_PREFIX}/api-keys", tags=["api-keys"])


@router.get("")
def list_keys(_: Admin, session: SessionDep) -> list[ApiKeyPublic]:
    return [ApiKeyPublic.model_validate(k) for k in api_keys.list_keys(session)]


@router.post("", status_code=status.HTTP_201_CREATED)
def create_key(body: ApiKeyCreate, admin: Admin, session: SessionDep, audit: AuditDep) -> ApiKeyCreated:
    creator = admin.id if admin.kind == "user" else None
    row, secret = api_keys.create_key(session, body.name, Role(body.role), creator)
    audit.changed("api_key.create", None, {"id": row.id, "name": row.name, "prefix": row.prefix,
                                           "role": row.role})
    return ApiKeyCreated.model_validate({**ApiKeyPublic.model_validate(row).model_dump(), "key": secret})


@router.delete("/{key_id}", summary="Revoke a key (kept, marked revoked, for the audit trail)")
def revoke_key(key_id: IdPath, _: Admin, session: SessionDep, audit: AuditDep) -> ApiKeyPublic:
    row = api_keys.revoke_key(session, key_id)
    audit.changed("api_key.revoke", {"id": row.id, "revoked": False}, {"id": row.id, "revoked": True})
    return ApiKeyPublic.model_validate(row)
