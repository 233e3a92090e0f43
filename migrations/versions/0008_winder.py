"""Winder: roll records and the scrap mark of a run.

* ``rolls`` — one row per roll from its roll change to the next (``POST /line/roll-change``): position,
  start/end radius, length and mass wound onto or off it, runs;
* ``runs.scrap`` — a run marked scrap (OEE quality in ``GET /production``).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("scrap", sa.Boolean(), server_default="0", nullable=False))
    op.create_table(
        "rolls",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("line_id", sa.String(length=64), nullable=False),
        sa.Column("position", sa.String(length=16), nullable=False),
        sa.Column("radius_start_m", sa.Float(), nullable=False),
        sa.Column("radius_end_m", sa.Float(), nullable=True),
        sa.Column("length_m", sa.Float(), nullable=False),
        sa.Column("mass_g", sa.Float(), nullable=False),
        sa.Column("runs", sa.Integer(), nullable=False),
        sa.Column("mounted_at", sa.DateTime(), nullable=False),
        sa.Column("removed_at", sa.DateTime(), nullable=True),
        sa.Column("mounted_by", sa.String(length=80), nullable=True),
        sa.CheckConstraint("position IN ('unwinder', 'rewinder')", name=op.f("ck_rolls_position")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_rolls")),
    )
    op.create_index("ix_rolls_line_id_position_mounted_at", "rolls", ["line_id", "position", "mounted_at"])


def downgrade() -> None:
    op.drop_index("ix_rolls_line_id_position_mounted_at", table_name="rolls")
    op.drop_table("rolls")
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("scrap")
