"""Backup while a run records, restore refused while the service runs, and the restore gives the same
runs, telemetry and audit; files in the data dir are private. Real ``r2r serve``, real SQLite files."""

from __future__ import annotations

import datetime as dt
import os
import sqlite3
import stat
import subprocess
import time
from pathlib import Path
from typing import Any

import pg_server
import pytest
from worker_helpers import REPO, Server, r2r_command, short_recipe, wait_for

from backend.platform.datadir import DataDirBusyError, DataDirLock

pytestmark = [pytest.mark.timeout(240),
              pytest.mark.skipif(pg_server.wanted(), reason="SQLite's backup API; PostgreSQL sites use pg_dump")]
RUN_S = 15.0
"""The recorded run's length: the backup and the refused restore (~5 s on two loaded cores) happen while it runs."""
TABLES = {"runs": "id", "telemetry_blocks": "id", "telemetry_tiers": "id", "audit": "id", "users": "id",
          "recipe_versions": "id"}


def r2r(*args: str, data_dir: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")} | {"R2R_DATA_DIR": str(data_dir)}
    return subprocess.run([*r2r_command(), *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)


def dump(db: Path) -> dict[str, list[tuple[Any, ...]]]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        return {t: conn.execute(f"SELECT * FROM {t} ORDER BY {key}").fetchall() for t, key in TABLES.items()}


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_a_backup_taken_during_a_run_restores_to_the_same_data(tmp_path: Path) -> None:
    live, restored, backup = tmp_path / "live", tmp_path / "restored", tmp_path / "backup.db"
    srv = Server(live)
    try:
        srv.wait_ready()
        assert srv.post("/api/v1/recipes", short_recipe("backup-run", RUN_S)).status_code == 201
        run_id = srv.post("/api/v1/line/start", {"recipe": "backup-run"}).json()["run_id"]
        wait_for("2 s of the run stored", lambda: (srv.health()["recorder"]["stored_records"] or 0) >= 2000, 30)
        took = r2r("backup", str(backup), data_dir=live)
        assert took.returncode == 0, took.stderr
        assert srv.run(run_id)["state"] == "running", "the backup was taken while the run recorded"
        refused = r2r("restore", str(backup), data_dir=live)
        assert refused.returncode == 2 and "in use by r2r serve (pid" in refused.stderr, refused.stderr
        with pytest.raises(DataDirBusyError, match="in use by r2r serve"):
            DataDirLock(live).acquire()
        srv.wait_run(run_id, "completed", 60)
        time.sleep(1.5)  # idle after the run, recorded too
        health = srv.health()
        # the window from 10 s before the run: its 200 pairs of points 0.2 s apart, so the run has points of its own
        # (a point is labelled with the last bucket it merges: the default hour is 19 s a pair, and a 15 s run could
        # lie in one pair that ends idle)
        started = dt.datetime.fromisoformat(srv.run(run_id)["started_at"].replace("Z", "+00:00"))
        hist = srv.get("/api/v1/history", params={"columns": "tension_meas_n,state", "max_points": 400,
                                                  "from": (started - dt.timedelta(seconds=10)).isoformat()})
    finally:
        srv.stop()
    assert health["recorder"]["skipped_records"] == 0 and health["recorder"]["db_errors"] == 0
    assert hist.status_code == 200, hist.text
    h = hist.json()
    (marked,) = [r for r in h["runs"] if r["run_id"] == run_id]
    assert marked["state"] == "completed" and marked["to_ms"] - marked["from_ms"] >= RUN_S * 1000
    points = list(zip(h["columns"]["time_ms"], h["columns"]["run_id"], h["columns"]["state"], strict=True))
    assert {p[1] for p in points} == {0, run_id}, "idle time and the run, on one time axis"
    assert all(p[2] == 0 for p in points if p[0] > marked["to_ms"]), "idle after the run"
    assert h["points"] <= 400 and h["tier"] in ("100ms", "1s")
    assert mode(backup) == 0o600 and mode(live) == 0o700
    for name in ("r2r.db", "r2r.db-wal", "r2r.db-shm", "secret_key", "r2r.lock"):
        if (live / name).exists():
            assert mode(live / name) == 0o600, name

    snapshot, final = dump(backup), dump(live / "r2r.db")
    assert [r[0] for r in snapshot["runs"]] == [run_id] and snapshot["telemetry_blocks"]
    assert set(snapshot["telemetry_blocks"]) <= set(final["telemetry_blocks"]), "every backed-up block as recorded"
    assert snapshot["audit"] == final["audit"][:len(snapshot["audit"])], "the audit log up to the backup"

    done = r2r("restore", str(backup), data_dir=restored)
    assert done.returncode == 0, done.stderr
    assert dump(restored / "r2r.db") == snapshot, "runs, telemetry, tiers, audit, users: identical"
    assert mode(restored) == 0o700 and mode(restored / "r2r.db") == 0o600

    srv = Server(restored)
    try:
        database = srv.wait_ready()["database"]
        assert database["tiers"]["raw"]["rows"] == len(snapshot["telemetry_blocks"]) and database["total_bytes"] > 0
        assert database["tiers"]["100ms"]["rows"] > 0 and database["url_kind"] == "sqlite"
        run = srv.run(run_id)
        assert run["state"] == "aborted" and run["trip_cause"] == "service_restart", "cut off by the backup"
        stored = run["summary"] or {}
        back = srv.get(f"/api/v1/runs/{run_id}/telemetry", params={"resolution": "raw", "columns": "tension_meas_n"})
        assert back.status_code == 200
        n = int(back.headers["X-Samples"])
        assert n == sum(b[3] for b in snapshot["telemetry_blocks"]) and n >= 2000, stored
    finally:
        srv.stop()
    srv = Server(live)  # the original, for the same window
    try:
        srv.wait_ready()
        t_end = back.json()["t_s"][-1]
        orig = srv.get(f"/api/v1/runs/{run_id}/telemetry", params={"resolution": "raw", "columns": "tension_meas_n",
                                                                    "to_s": t_end})
        assert orig.json() == back.json(), "the restored service serves the same samples"
    finally:
        srv.stop()


def test_restore_refuses_what_is_not_a_backup(tmp_path: Path) -> None:
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a database" * 100)
    out = r2r("restore", str(junk), data_dir=tmp_path / "d")
    assert out.returncode == 2 and "is not an R2R database backup" in out.stderr
    out = r2r("backup", str(tmp_path / "b.db"), data_dir=tmp_path / "empty")
    assert out.returncode == 2 and "no database at" in out.stderr
    assert not (tmp_path / "b.db").exists()
    started = time.monotonic()
    out = r2r("backup", "x.dump", "--db", "postgresql+psycopg://u@localhost/r2r", data_dir=tmp_path / "d")
    assert out.returncode == 2 and "pg_dump" in out.stderr and time.monotonic() - started < 60
