"""A real ``r2r serve`` process on a real port with a real SQLite file, talked to over HTTP."""

from __future__ import annotations

import shutil
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text
from worker_helpers import Server

from backend.db.session import make_engine, url_kind


@pytest.fixture
def data_dir(tmp_path: Path) -> Iterator[Path]:
    d = tmp_path / "data"
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _worker_spin_us(health: dict[str, Any]) -> str:
    """The ``--spin-us`` the service started its worker with (the worker's command line)."""
    argv = Path(f"/proc/{health['worker']['pid']}/cmdline").read_bytes().decode().split("\0")
    return argv[argv.index("--spin-us") + 1]


def test_serve_over_http_and_restart_aborts_a_run_left_running(data_dir: Path) -> None:
    server = Server(data_dir, migrated=False)  # a first start: the service migrates its database from nothing
    try:
        health = server.wait_ready()  # healthy with a live worker, then logged in as admin
        assert health["worker"]["alive"] is True and health["db"]["url_kind"] == url_kind(server.db_url)
        assert _worker_spin_us(health) == "0"  # R2R_WORKER_SPIN_US (tests/helpers/worker_helpers.py)
        assert f"on http://127.0.0.1:{server.port}/" in server.output()
        assert server.client.get("/api/v1/recipes").status_code == 401
        assert {x["name"] for x in server.get("/api/v1/recipes").json()} == {"paper-fig8", "paper-fig9"}
        r = server.post("/api/v1/line/reset")
        assert r.status_code == 409 and "not tripped" in r.json()["detail"]
        audit = server.get("/api/v1/audit").json()
        assert [e["path"] for e in audit] == ["/api/v1/line/reset", "/api/v1/auth/token"]
        assert server.client.get("/api/v1/openapi.json").json()["info"]["title"] == "R2R Supervisor"
        assert "r2r_http_requests_total" in server.client.get("/metrics").text
    finally:
        assert server.stop() in (0, -signal.SIGTERM), server.output()

    # a run the previous process left behind (as a crash mid-run would)
    engine = make_engine(server.db_url)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO runs (recipe_name, recipe_version, recipe_snapshot, state, plant, started_at) "
                          "VALUES ('paper-fig9', 1, '{}', 'running', 'sim', '2026-01-01 00:00:00')"))
    engine.dispose()
    again = Server(data_dir, env={"R2R_WORKER_SPIN_US": "250"})
    try:
        assert _worker_spin_us(again.wait_ready()) == "250"
        (run,) = again.get("/api/v1/runs").json()
        assert run["state"] == "aborted" and run["trip_cause"] == "service_restart"
        (alarm,) = again.get("/api/v1/alarms").json()
        assert alarm["kind"] == "run_aborted_on_restart"
    finally:
        assert again.stop() in (0, -signal.SIGTERM), again.output()
