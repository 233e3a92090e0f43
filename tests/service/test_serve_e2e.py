"""A real ``r2r serve`` process on a real port with a real SQLite file, talked to over HTTP."""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from worker_helpers import free_port, r2r_command

REPO = Path(__file__).resolve().parents[2]
ADMIN_PW = "e2e-admin-password"


class Server:
    def __init__(self, data_dir: Path) -> None:
        self.data_dir, self.port = data_dir, free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.db = data_dir / "r2r.db"
        env = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")}
        env.update(R2R_DATA_DIR=str(data_dir), R2R_ADMIN_PASSWORD=ADMIN_PW)
        self.log = (data_dir.parent / f"serve-{self.port}.log").open("w")
        self.proc = subprocess.Popen([*r2r_command(), "serve", "--port", str(self.port), "--db",
                                      f"sqlite:///{self.db}"], cwd=REPO, env=env, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def wait_healthy(self, deadline_s: float = 30.0) -> httpx.Response:
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"r2r serve exited with {self.proc.returncode}: {self.output()}")
            try:
                r = httpx.get(self.base + "/api/v1/health", timeout=1.0)
                if r.status_code == 200:
                    return r
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"r2r serve not healthy within {deadline_s} s: {self.output()}")

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return Path(self.log.name).read_text()[-2000:]

    def stop(self) -> int:
        """SIGTERM, as systemd or docker would; uvicorn shuts down cleanly, then re-raises the signal."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        self.log.close()
        return self.proc.returncode


@pytest.fixture
def data_dir(tmp_path: Path) -> Iterator[Path]:
    d = tmp_path / "data"
    yield d
    shutil.rmtree(d, ignore_errors=True)


def test_serve_over_http_and_restart_aborts_a_run_left_running(data_dir: Path) -> None:
    server = Server(data_dir)
    try:
        health = server.wait_healthy().json()
        assert health["worker"]["alive"] is True and health["db"]["url_kind"] == "sqlite"
        assert f"on http://127.0.0.1:{server.port}/" in server.output()
        with httpx.Client(base_url=server.base, timeout=10.0) as c:
            assert c.get("/api/v1/recipes").status_code == 401
            tok = c.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PW})
            assert tok.status_code == 200
            h = {"Authorization": f"Bearer {tok.json()['access_token']}"}
            assert {x["name"] for x in c.get("/api/v1/recipes", headers=h).json()} == {"paper-fig8", "paper-fig9"}
            r = c.post("/api/v1/line/reset", headers=h)
            assert r.status_code == 409 and "not tripped" in r.json()["detail"]
            audit = c.get("/api/v1/audit", headers=h).json()
            assert [e["path"] for e in audit] == ["/api/v1/line/reset", "/api/v1/auth/token"]
            assert c.get("/api/v1/openapi.json").json()["info"]["title"] == "R2R Supervisor"
            assert "r2r_http_requests_total" in c.get("/metrics").text
    finally:
        assert server.stop() in (0, -signal.SIGTERM), server.output()

    # a run the previous process left behind (as a crash mid-run would)
    with sqlite3.connect(server.db) as conn:
        conn.execute("INSERT INTO runs (recipe_name, recipe_version, recipe_snapshot, state, plant, started_at) "
                     "VALUES ('paper-fig9', 1, '{}', 'running', 'sim', '2026-01-01 00:00:00')")
    conn.close()
    again = Server(data_dir)
    try:
        again.wait_healthy()
        with httpx.Client(base_url=again.base, timeout=10.0) as c:
            tok = c.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PW}).json()
            h = {"Authorization": f"Bearer {tok['access_token']}"}
            (run,) = c.get("/api/v1/runs", headers=h).json()
            assert run["state"] == "aborted" and run["trip_cause"] == "service_restart"
            (alarm,) = c.get("/api/v1/alarms", headers=h).json()
            assert alarm["kind"] == "run_aborted_on_restart"
    finally:
        assert again.stop() in (0, -signal.SIGTERM), again.output()
