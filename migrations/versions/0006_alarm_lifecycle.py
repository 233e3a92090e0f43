"""Alarm lifecycle (ISA-18.2): priorities low/medium/high/urgent (``critical`` rows become ``urgent``),
shelving with a reason, out-of-service kinds, first-out, the last annunciation time.

* ``alarms``: ``announced_at`` (back-filled with ``raised_at``), ``shelved_at``, ``shelve_reason``,
  ``suppressed_at``, ``suppressed_by``, ``first_out`` (false for existing rows), ``first_out_id``
  (→ ``alarms.id``), an index on ``kind``; the priority check allows ``urgent`` instead of ``critical``.
* ``alarm_suppressions``: the alarm kinds an engineer has taken out of service.

``alarms`` is recreated in batch mode (SQLite), which is safe here: no other table references it yet
(``alarm_suppressions`` is created last). A later batch recreate of ``alarms`` would, with
``foreign_keys=ON``, set ``first_out_id`` and ``alarm_suppressions.alarm_id`` to NULL when the old
table is dropped (their ``ON DELETE SET NULL``) — prefer ``ALTER TABLE ... ADD COLUMN`` then.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

NEW_PRIORITIES = "priority IN ('low', 'medium', 'high', 'urgent')"
OLD_PRIORITIES = "priority IN ('low', 'medium', 'high', 'critical')"


def upgrade() -> None:
    with op.batch_alter_table("alarms") as batch:
        batch.drop_constraint(op.f("ck_alarms_priority"), type_="check")
        batch.add_column(sa.Column("announced_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("shelved_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("shelve_reason", sa.Text(), nullable=True))
        batch.add_column(sa.Column("suppressed_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("suppressed_by", sa.String(length=80), nullable=True))
        batch.add_column(sa.Column("first_out", sa.Boolean(), nullable=False, server_default=sa.false()))
        batch.add_column(sa.Column("first_out_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(op.f("fk_alarms_first_out_id_alarms"), "alarms", ["first_out_id"], ["id"],
                                 ondelete="SET NULL")
        batch.create_index("ix_alarms_kind", ["kind"], unique=False)
    op.execute("UPDATE alarms SET priority = 'urgent' WHERE priority = 'critical'")
    op.execute("UPDATE alarms SET announced_at = raised_at")
    with op.batch_alter_table("alarms") as batch:
        batch.alter_column("first_out", server_default=None, existing_type=sa.Boolean(), existing_nullable=False)
        batch.create_check_constraint(op.f("ck_alarms_priority"), NEW_PRIORITIES)
    op.create_table("alarm_suppressions",
        sa.Column("kind", sa.String(length=64), nullable=False),
        sa.Column("since", sa.DateTime(), nullable=False),
        sa.Column("by", sa.String(length=80), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("alarm_id", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(["alarm_id"], ["alarms.id"], name=op.f("fk_alarm_suppressions_alarm_id_alarms"),
                                ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("kind", name=op.f("pk_alarm_suppressions")))


def downgrade() -> None:
    op.drop_table("alarm_suppressions")
    with op.batch_alter_table("alarms") as batch:
        batch.drop_constraint(op.f("ck_alarms_priority"), type_="check")
    op.execute("UPDATE alarms SET priority = 'critical' WHERE priority = 'urgent'")
    with op.batch_alter_table("alarms") as batch:
        batch.drop_index("ix_alarms_kind")
        batch.drop_constraint(op.f("fk_alarms_first_out_id_alarms"), type_="foreignkey")
        for column in ("first_out_id", "first_out", "suppressed_by", "suppressed_at", "shelve_reason", "shelved_at",
                       "announced_at"):
            batch.drop_column(column)
        batch.create_check_constraint(op.f("ck_alarms_priority"), OLD_PRIORITIES)
