"""API keys: optional expiry and rotation.

* ``api_keys.expires_at`` — after it the key is refused like a revoked one (NULL: never expires);
* ``api_keys.replaced_by_id`` — the key that a rotation issued in its place (NULL: not rotated).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("api_keys", sa.Column("expires_at", sa.DateTime(), nullable=True))
    op.add_column("api_keys", sa.Column("replaced_by_id", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("replaced_by_id")
        batch.drop_column("expires_at")
