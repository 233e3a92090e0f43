"""Migrations on a real SQLite file: empty → head, idempotent, in step with the models."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pg_server
import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Engine, inspect, text
from sqlalchemy.exc import IntegrityError

from backend.db.base import utcnow
from backend.db.migrate import alembic_config, current_revision, head_revision, upgrade_head
from backend.db.models import AuditEntry, Base, ImmutableRowError, Recipe, RecipeVersion
from backend.db.session import make_engine, make_sessionmaker

REPO = Path(__file__).resolve().parents[2]
TABLES = {"users", "api_keys", "recipes", "recipe_versions", "runs", "telemetry_blocks", "alarms", "audit",
          "models", "jobs", "model_evaluations", "machine_settings", "alarm_suppressions", "telemetry_tiers",
          "idempotency_keys", "rolls", "alembic_version"}


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    engine = make_engine(db_url)
    yield engine
    engine.dispose()


def test_upgrade_on_empty_file_creates_every_table_and_is_idempotent(engine: Engine) -> None:
    assert current_revision(engine) is None
    upgrade_head(engine)
    assert set(inspect(engine).get_table_names()) == TABLES
    head = head_revision()
    assert current_revision(engine) == head and head is not None
    upgrade_head(engine)  # second start: nothing to do, nothing fails
    assert current_revision(engine) == head


def test_models_and_migrations_agree(engine: Engine) -> None:
    upgrade_head(engine)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
    assert diff == []


def test_constraints_are_named(engine: Engine) -> None:
    upgrade_head(engine)
    insp = inspect(engine)
    assert insp.get_pk_constraint("runs")["name"] == "pk_runs"
    assert {fk["name"] for fk in insp.get_foreign_keys("runs")} == {"fk_runs_recipe_version_id_recipe_versions"}
    assert {c["name"] for c in insp.get_check_constraints("runs")} == {"ck_runs_state"}
    assert {u["name"] for u in insp.get_unique_constraints("recipe_versions")} == {
        "uq_recipe_versions_recipe_id_version"}


@pytest.mark.skipif(pg_server.wanted(), reason="SQLite's pragmas")
def test_sqlite_pragmas(engine: Engine) -> None:
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 5000


def test_foreign_keys_enforced(engine: Engine) -> None:
    upgrade_head(engine)
    with engine.begin() as conn, pytest.raises(IntegrityError, match=r"(?i)foreign key"):
        conn.execute(text("INSERT INTO recipe_versions (recipe_id, version, body, created_at, created_by, used)"
                          " VALUES (999, 1, '{}', '2026-01-01', 'x', FALSE)"))


def test_audit_is_append_only_in_the_database_and_the_orm(engine: Engine) -> None:
    upgrade_head(engine)
    sessions = make_sessionmaker(engine)
    with sessions() as s:
        s.add(AuditEntry(actor_kind="anonymous", method="POST", path="/x", result="ok", status_code=200))
        s.commit()
    with engine.begin() as conn, pytest.raises(IntegrityError, match="append-only"):
        conn.execute(text("UPDATE audit SET path = '/y'"))
    with engine.begin() as conn, pytest.raises(IntegrityError, match="append-only"):
        conn.execute(text("DELETE FROM audit"))
    with sessions() as s:
        entry = s.query(AuditEntry).one()
        entry.path = "/z"
        with pytest.raises(ImmutableRowError):
            s.commit()


def test_used_recipe_version_is_immutable(engine: Engine) -> None:
    upgrade_head(engine)
    sessions = make_sessionmaker(engine)
    with sessions() as s:
        row = Recipe(name="r", created_by="t", created_at=utcnow(), updated_at=utcnow())
        v = RecipeVersion(recipe=row, version=1, body={"a": 1}, created_by="t")
        s.add_all([row, v])
        s.commit()
        v.body = {"a": 2}  # not used yet: allowed
        v.used = True
        s.commit()
        v.body = {"a": 3}
        with pytest.raises(ImmutableRowError, match="used by a run"):
            s.commit()
        s.rollback()
        s.delete(v)
        with pytest.raises(ImmutableRowError):
            s.commit()


def test_alembic_command_line_uses_alembic_ini(db_url: str) -> None:
    env = {**os.environ, "R2R_DB_URL": db_url}
    proc = subprocess.run([sys.executable, "-m", "alembic", "-c", str(REPO / "alembic.ini"), "upgrade", "head"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    engine = make_engine(env["R2R_DB_URL"])
    try:
        assert current_revision(engine) == head_revision()
    finally:
        engine.dispose()


def _upgrade(engine: Engine, revision: str) -> None:
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def test_0004_renames_completed_jobs_and_keeps_recorded_telemetry(engine: Engine) -> None:
    _upgrade(engine, "0001")
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO jobs (kind, state, progress, created_at) VALUES ('train', 'completed', 1, "
                          "'2026-01-01')"))
        conn.execute(text("INSERT INTO models (name, version, kind, active, created_at) VALUES ('m', 1, 'gpr', true, "
                          "'2026-01-01')"))
        conn.execute(text("INSERT INTO runs (recipe_name, recipe_version, recipe_snapshot, state, plant, started_at) "
                          "VALUES ('r', 1, '{}', 'completed', 'sim', '2026-01-01')"))
        conn.execute(text("INSERT INTO telemetry_blocks (run_id, first_tick, n, t0_s, codec, columns, data) "
                          "VALUES (1, 0, 1, 0.0, 'c', '[]', :data)"), {"data": b"\x00"})
    _upgrade(engine, "head")
    with engine.connect() as conn:
        assert conn.execute(text("SELECT state FROM jobs")).scalar_one() == "succeeded"
        assert conn.execute(text("SELECT stage, source FROM models")).one() == ("active", "trained")
        assert conn.execute(text("SELECT count(*) FROM telemetry_blocks")).scalar_one() == 1  # runs not recreated
        assert conn.execute(text("SELECT model_id FROM runs")).scalar_one() is None
    with engine.begin() as conn, pytest.raises(IntegrityError, match=r"(?i)check"):
        conn.execute(text("UPDATE jobs SET state = 'completed'"))
    with engine.begin() as conn, pytest.raises(IntegrityError, match=r"(?i)check"):
        conn.execute(text("UPDATE models SET stage = 'champion'"))


def test_0006_moves_critical_alarms_to_urgent_and_back(engine: Engine) -> None:
    """The alarm-lifecycle migration keeps existing alarms: ``critical`` → ``urgent``, ``announced_at``
    = ``raised_at``, not first-out; its downgrade restores ``critical``."""
    _upgrade(engine, "0001")
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO alarms (kind, message, priority, active, acknowledged, raised_at, suppressed) "
                          "VALUES ('worker_lost', 'lost', 'critical', true, false, '2026-01-01 10:00:00', false)"))
    _upgrade(engine, "0006")
    with engine.connect() as conn:
        priority, announced_at, first_out, first_out_id = conn.execute(
            text("SELECT priority, announced_at, first_out, first_out_id FROM alarms")).one()
        # SQLite returns the text as stored, PostgreSQL a datetime; both are that instant
        assert (priority, str(announced_at)[:19], bool(first_out), first_out_id) == (
            "urgent", "2026-01-01 10:00:00", False, None)
    with engine.begin() as conn, pytest.raises(IntegrityError, match=r"(?i)check"):
        conn.execute(text("UPDATE alarms SET priority = 'critical'"))
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "0006-1")
    with engine.connect() as conn:
        assert conn.execute(text("SELECT priority FROM alarms")).scalar() == "critical"
    upgrade_head(engine)
    assert current_revision(engine) == head_revision()
