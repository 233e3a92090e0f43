"""Initial schema: users, API keys, recipes + versions, runs, telemetry blocks, alarms, audit,
models, jobs.

The audit table is append-only; on SQLite two triggers refuse UPDATE and DELETE on it, so not even a
bug in the service (or a hand-run SQL statement) can rewrite history.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_REFUSE = "BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END"
AUDIT_TRIGGERS = {
    "audit_no_update": f"BEFORE UPDATE ON audit {_REFUSE}",
    "audit_no_delete": f"BEFORE DELETE ON audit {_REFUSE}",
}


def upgrade() -> None:
    op.create_table('audit',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('at', sa.DateTime(), nullable=False),
        sa.Column('actor', sa.String(length=80), nullable=True),
        sa.Column('actor_kind', sa.String(length=16), nullable=False),
        sa.Column('role', sa.String(length=16), nullable=True),
        sa.Column('client', sa.String(length=64), nullable=True),
        sa.Column('method', sa.String(length=8), nullable=False),
        sa.Column('path', sa.String(length=400), nullable=False),
        sa.Column('action', sa.String(length=64), nullable=True),
        sa.Column('old', sa.JSON(), nullable=True),
        sa.Column('new', sa.JSON(), nullable=True),
        sa.Column('result', sa.String(length=16), nullable=False),
        sa.Column('status_code', sa.Integer(), nullable=False),
        sa.Column('detail', sa.Text(), nullable=True),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_audit'))
    )
    op.create_index('ix_audit_actor', 'audit', ['actor'], unique=False)
    op.create_index('ix_audit_at', 'audit', ['at'], unique=False)
    op.create_table('jobs',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('kind', sa.String(length=32), nullable=False),
        sa.Column('state', sa.String(length=16), nullable=False),
        sa.Column('progress', sa.Float(), nullable=False),
        sa.Column('params', sa.JSON(), nullable=True),
        sa.Column('result', sa.JSON(), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('started_at', sa.DateTime(), nullable=True),
        sa.Column('ended_at', sa.DateTime(), nullable=True),
        sa.Column('created_by', sa.String(length=80), nullable=True),
        sa.CheckConstraint("state IN ('queued', 'running', 'completed', 'failed', 'cancelled')",
            name=op.f('ck_jobs_state')),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_jobs'))
    )
    op.create_table('models',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('name', sa.String(length=80), nullable=False),
        sa.Column('version', sa.Integer(), nullable=False),
        sa.Column('kind', sa.String(length=32), nullable=False),
        sa.Column('active', sa.Boolean(), nullable=False),
        sa.Column('artifact_path', sa.String(length=400), nullable=True),
        sa.Column('metrics', sa.JSON(), nullable=True),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('created_by', sa.String(length=80), nullable=True),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_models')),
        sa.UniqueConstraint('name', 'version', name=op.f('uq_models_name_version'))
    )
    op.create_table('recipes',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('name', sa.String(length=80), nullable=False),
        sa.Column('builtin', sa.Boolean(), nullable=False),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('created_by', sa.String(length=80), nullable=False),
        sa.Column('updated_at', sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_recipes')),
        sa.UniqueConstraint('name', name=op.f('uq_recipes_name'))
    )
    op.create_table('users',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('username', sa.String(length=80), nullable=False),
        sa.Column('password_hash', sa.String(length=255), nullable=False),
        sa.Column('role', sa.String(length=16), nullable=False),
        sa.Column('active', sa.Boolean(), nullable=False),
        sa.Column('token_version', sa.Integer(), nullable=False),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('updated_at', sa.DateTime(), nullable=False),
        sa.Column('last_login_at', sa.DateTime(), nullable=True),
        sa.CheckConstraint("role IN ('viewer', 'operator', 'engineer', 'admin')", name=op.f('ck_users_role')),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_users')),
        sa.UniqueConstraint('username', name=op.f('uq_users_username'))
    )
    op.create_table('api_keys',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('name', sa.String(length=80), nullable=False),
        sa.Column('prefix', sa.String(length=16), nullable=False),
        sa.Column('key_hash', sa.String(length=64), nullable=False),
        sa.Column('role', sa.String(length=16), nullable=False),
        sa.Column('created_by_id', sa.Integer(), nullable=True),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('last_used_at', sa.DateTime(), nullable=True),
        sa.Column('revoked_at', sa.DateTime(), nullable=True),
        sa.CheckConstraint("role IN ('viewer', 'operator', 'engineer', 'admin')",
            name=op.f('ck_api_keys_role')),
        sa.ForeignKeyConstraint(['created_by_id'], ['users.id'],
            name=op.f('fk_api_keys_created_by_id_users'), ondelete='SET NULL'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_api_keys')),
        sa.UniqueConstraint('prefix', name=op.f('uq_api_keys_prefix'))
    )
    op.create_table('recipe_versions',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('recipe_id', sa.Integer(), nullable=False),
        sa.Column('version', sa.Integer(), nullable=False),
        sa.Column('body', sa.JSON(), nullable=False),
        sa.Column('created_at', sa.DateTime(), nullable=False),
        sa.Column('created_by', sa.String(length=80), nullable=False),
        sa.Column('used', sa.Boolean(), nullable=False),
        sa.CheckConstraint('version >= 1', name=op.f('ck_recipe_versions_version')),
        sa.ForeignKeyConstraint(['recipe_id'], ['recipes.id'],
            name=op.f('fk_recipe_versions_recipe_id_recipes'), ondelete='RESTRICT'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_recipe_versions')),
        sa.UniqueConstraint('recipe_id', 'version', name=op.f('uq_recipe_versions_recipe_id_version'))
    )
    op.create_table('runs',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('recipe_version_id', sa.Integer(), nullable=True),
        sa.Column('recipe_name', sa.String(length=80), nullable=False),
        sa.Column('recipe_version', sa.Integer(), nullable=False),
        sa.Column('recipe_snapshot', sa.JSON(), nullable=False),
        sa.Column('state', sa.String(length=16), nullable=False),
        sa.Column('plant', sa.String(length=16), nullable=False),
        sa.Column('started_at', sa.DateTime(), nullable=False),
        sa.Column('ended_at', sa.DateTime(), nullable=True),
        sa.Column('started_by', sa.String(length=80), nullable=True),
        sa.Column('trip_cause', sa.String(length=64), nullable=True),
        sa.Column('trip_detail', sa.JSON(), nullable=True),
        sa.Column('summary', sa.JSON(), nullable=True),
        sa.CheckConstraint("state IN ('running', 'completed', 'stopped', 'tripped', 'aborted')",
            name=op.f('ck_runs_state')),
        sa.ForeignKeyConstraint(['recipe_version_id'], ['recipe_versions.id'],
            name=op.f('fk_runs_recipe_version_id_recipe_versions'), ondelete='RESTRICT'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_runs'))
    )
    op.create_index('ix_runs_started_at', 'runs', ['started_at'], unique=False)
    op.create_table('alarms',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('kind', sa.String(length=64), nullable=False),
        sa.Column('message', sa.Text(), nullable=False),
        sa.Column('priority', sa.String(length=16), nullable=False),
        sa.Column('run_id', sa.Integer(), nullable=True),
        sa.Column('values', sa.JSON(), nullable=True),
        sa.Column('active', sa.Boolean(), nullable=False),
        sa.Column('acknowledged', sa.Boolean(), nullable=False),
        sa.Column('raised_at', sa.DateTime(), nullable=False),
        sa.Column('cleared_at', sa.DateTime(), nullable=True),
        sa.Column('acked_at', sa.DateTime(), nullable=True),
        sa.Column('acked_by', sa.String(length=80), nullable=True),
        sa.Column('ack_comment', sa.Text(), nullable=True),
        sa.Column('shelved_until', sa.DateTime(), nullable=True),
        sa.Column('shelved_by', sa.String(length=80), nullable=True),
        sa.Column('suppressed', sa.Boolean(), nullable=False),
        sa.CheckConstraint("priority IN ('low', 'medium', 'high', 'critical')",
            name=op.f('ck_alarms_priority')),
        sa.ForeignKeyConstraint(['run_id'], ['runs.id'],
            name=op.f('fk_alarms_run_id_runs'), ondelete='SET NULL'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_alarms'))
    )
    op.create_index('ix_alarms_active_acknowledged', 'alarms', ['active', 'acknowledged'], unique=False)
    op.create_index('ix_alarms_raised_at', 'alarms', ['raised_at'], unique=False)
    op.create_table('telemetry_blocks',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('run_id', sa.Integer(), nullable=False),
        sa.Column('first_tick', sa.BigInteger(), nullable=False),
        sa.Column('n', sa.Integer(), nullable=False),
        sa.Column('t0_s', sa.Float(), nullable=False),
        sa.Column('codec', sa.String(length=32), nullable=False),
        sa.Column('columns', sa.JSON(), nullable=False),
        sa.Column('data', sa.LargeBinary(), nullable=False),
        sa.CheckConstraint('n > 0', name=op.f('ck_telemetry_blocks_n')),
        sa.ForeignKeyConstraint(['run_id'], ['runs.id'],
            name=op.f('fk_telemetry_blocks_run_id_runs'), ondelete='CASCADE'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_telemetry_blocks')),
        sa.UniqueConstraint('run_id', 'first_tick', name=op.f('uq_telemetry_blocks_run_id_first_tick'))
    )

    if op.get_bind().dialect.name == "sqlite":
        for name, sql in AUDIT_TRIGGERS.items():
            op.execute(f"CREATE TRIGGER {name} {sql}")


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        for name in AUDIT_TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name}")
    op.drop_table('telemetry_blocks')
    op.drop_index('ix_alarms_raised_at', table_name='alarms')
    op.drop_index('ix_alarms_active_acknowledged', table_name='alarms')
    op.drop_table('alarms')
    op.drop_index('ix_runs_started_at', table_name='runs')
    op.drop_table('runs')
    op.drop_table('recipe_versions')
    op.drop_table('api_keys')
    op.drop_table('users')
    op.drop_table('recipes')
    op.drop_table('models')
    op.drop_table('jobs')
    op.drop_index('ix_audit_at', table_name='audit')
    op.drop_index('ix_audit_actor', table_name='audit')
    op.drop_table('audit')
