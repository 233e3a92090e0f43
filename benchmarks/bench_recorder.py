"""Recorder benchmark (not a test): database growth per hour of telemetry, and the time to serve a
10-minute window at 2,000 points through the HTTP API. Run from the project root::

    .venv/bin/python benchmarks/bench_recorder.py [--duration 60] [--repeats 30] [--json]

1. **Growth.** A real ``r2r serve`` (worker at 1 kHz, SQLite file) runs a ``--duration``-second
   one-segment recipe to completion. The database is checkpointed (``wal_checkpoint(TRUNCATE)``)
   before and after; the file growth divided by the recorded seconds, times 3,600, is MB per hour.
2. **Query.** The recorded run's samples are decoded, tiled with shifted ticks to 10 minutes and
   written with the recorder's own ``make_blocks`` + ``BlockWriter`` (same block size as the recorder
   produced) into a fresh, migrated database; a second ``r2r serve`` on it then answers
   ``GET /api/v1/runs/1/telemetry?from_s=0&to_s=600&max_points=2000`` ``--repeats`` times (all
   columns, and two columns); p50/p95 of the wall time of each request, as a client sees it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
PASSWORD = "bench-admin-password"


class Serve:
    """``r2r serve`` on a free port with its own data dir and database file."""

    def __init__(self, data_dir: Path, db: Path) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        env = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")}
        env.update(R2R_DATA_DIR=str(data_dir), R2R_ADMIN_PASSWORD=PASSWORD)
        exe = Path(sys.executable).with_name("r2r")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "backend.cli"]
        self.log = (data_dir.parent / f"serve-{self.port}.log").open("w")
        self.proc = subprocess.Popen([*cmd, "serve", "--port", str(self.port), "--db", f"sqlite:///{db}"], cwd=REPO,
                                     env=env, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=60.0)
        deadline = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"r2r serve did not come up; see {self.log.name}")
            try:
                h = self.http.get("/api/v1/health").json()
                if h["worker"]["alive"]:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        tok = self.http.post("/api/v1/auth/token", data={"username": "admin", "password": PASSWORD}).json()
        self.http.headers["Authorization"] = f"Bearer {tok['access_token']}"

    def stop(self) -> None:
        self.http.close()
        os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.log.close()


def db_bytes(db: Path) -> int:
    """Size of the database after a full checkpoint (WAL folded in and truncated)."""
    with sqlite3.connect(db, timeout=30) as conn:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    wal = db.with_name(db.name + "-wal")
    return db.stat().st_size + (wal.stat().st_size if wal.exists() else 0)


def recipe(duration_s: float) -> dict[str, Any]:
    from control_core.recipe import builtin_recipe

    body = builtin_recipe("paper-fig8").model_dump(mode="json")
    body.update(name="bench-recorder", description=f"{duration_s} s at 1 N, 0.8 m/s (recorder benchmark)")
    body["profile"] = [{"duration_s": duration_s, "tension_n": 1.0, "line_speed_m_s": 0.8, "ramp_s": 2.0,
                        "rewind_taper_pct": 0.0}]
    return body


def growth(work: Path, duration_s: float) -> tuple[dict[str, Any], Path]:
    data_dir, db = work / "growth", work / "growth" / "r2r.db"
    data_dir.mkdir()
    srv = Serve(data_dir, db)
    try:
        assert srv.http.post("/api/v1/recipes", json=recipe(duration_s)).status_code == 201
        before = db_bytes(db)
        run_id = srv.http.post("/api/v1/line/start", json={"recipe": "bench-recorder"}).json()["run_id"]
        lateness = []
        deadline = time.monotonic() + duration_s + 60
        while (run := srv.http.get(f"/api/v1/runs/{run_id}").json())["summary"] is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"run {run_id} did not end: {run}")
            lateness.append(srv.http.get("/api/v1/health").json()["worker"])
            time.sleep(1.0)
        after = db_bytes(db)
        recorder = srv.http.get("/api/v1/health").json()["recorder"]
    finally:
        srv.stop()
    with sqlite3.connect(db) as conn:
        blocks, payload, sizes = conn.execute("SELECT count(*), sum(length(data)), group_concat(n) FROM "
                                              "telemetry_blocks WHERE run_id = ?", (run_id,)).fetchone()
    records = run["summary"]["records_stored"]
    hours = records / 1000 / 3600
    block_n = [int(x) for x in sizes.split(",")]
    live = [w for w in lateness if w.get("alive")]
    return {"run_state": run["state"], "records": records, "gaps": run["summary"]["gaps"], "blocks": blocks,
            "median_block_records": int(np.median(block_n)), "db_growth_bytes": after - before,
            "payload_bytes": payload, "mb_per_hour_db": round((after - before) / hours / 1e6, 1),
            "mb_per_hour_payload": round(payload / hours / 1e6, 1),
            "bytes_per_sample": round((after - before) / records, 1),
            "skipped_records": recorder["skipped_records"], "dropped_records": recorder["dropped_records"],
            "worker_lateness_us_p99_last": live[-1]["lateness_us_p99"] if live else None}, db


def build_10min(source_db: Path, target: Path, block_records: int, minutes: float = 10.0) -> int:
    """10 minutes of the recorded run's samples (tiled, ticks shifted) as run 1 of a fresh database."""
    from backend.db.migrate import upgrade_head
    from backend.db.models import Run
    from backend.db.session import make_engine, make_sessionmaker
    from backend.services.recorder import COLUMNS, BlockWriter, decode_columns, make_blocks
    from control_core.runtime.telemetry import TELEMETRY_DTYPE

    with sqlite3.connect(source_db) as conn:
        rows = conn.execute("SELECT n, columns, data FROM telemetry_blocks ORDER BY run_id, first_tick").fetchall()
    parts = []
    for n, cols, data in rows:
        block = decode_columns(data, n, json.loads(cols))
        rec = np.empty(n, dtype=TELEMETRY_DTYPE)
        for name, _ in COLUMNS:
            rec[name] = block[name]
        parts.append(rec)
    one = np.concatenate(parts)
    need = int(minutes * 60_000)
    reps = -(-need // len(one))
    tiled = np.concatenate([one] * reps)[:need]
    tiled["tick"] = np.arange(need)
    tiled["t_s"] = tiled["tick"] * 1e-3
    tiled["run_id"] = 1
    engine = make_engine(f"sqlite:///{target}")
    upgrade_head(engine)
    sessions = make_sessionmaker(engine)
    with sessions() as s:
        s.add(Run(id=1, recipe_name="bench-recorder", recipe_version=1, recipe_snapshot={}, state="completed"))
        s.commit()
    writer = BlockWriter(sessions)
    t0 = time.perf_counter()
    for start in range(0, need, 60_000):  # as the recorder would: a minute at a time, one transaction each
        writer.write(make_blocks(1, tiled[start:start + 60_000], origin_tick=0, block_records=block_records))
    print(f"  wrote {need} samples in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    engine.dispose()
    return need


def pct(values: list[float], q: float) -> float:
    return round(float(np.percentile(values, q)), 1)


def query(work: Path, source_db: Path, block_records: int, repeats: int) -> dict[str, Any]:
    data_dir = work / "query"
    data_dir.mkdir()
    db = data_dir / "r2r.db"
    samples = build_10min(source_db, db, block_records)
    srv = Serve(data_dir, db)
    out: dict[str, Any] = {"samples": samples, "block_records": block_records}
    try:
        for label, params in (("all_columns", {}), ("two_columns", {"columns": "tension_meas_n,tension_ref_n"})):
            times = []
            for _ in range(repeats + 2):
                t0 = time.perf_counter()
                r = srv.http.get("/api/v1/runs/1/telemetry", params={"from_s": 0, "to_s": 600, "max_points": 2000,
                                                                     **params})
                times.append((time.perf_counter() - t0) * 1e3)
                assert r.status_code == 200 and int(r.headers["X-Samples"]) == samples, r.text[:200]
            times = times[2:]  # first two: cold page cache / import warm-up
            out[label] = {"p50_ms": pct(times, 50), "p95_ms": pct(times, 95), "points": int(r.headers["X-Points"]),
                          "bytes": len(r.content)}
    finally:
        srv.stop()
    return out


def machine() -> dict[str, Any]:
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), "?")
    return {"date": subprocess.run(["date"], capture_output=True, text=True).stdout.strip(), "nproc": os.cpu_count(),
            "cpu": cpu, "python": sys.version.split()[0], "loadavg_1m": round(os.getloadavg()[0], 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="recorded run length [s]")
    ap.add_argument("--repeats", type=int, default=30, help="timed window queries per variant")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-recorder-") as tmp:
        work = Path(tmp)
        print(f"recording a {a.duration:.0f} s run ...", file=sys.stderr)
        grow, db = growth(work, a.duration)
        print("serving a 10-minute window ...", file=sys.stderr)
        q = query(work, db, grow["median_block_records"], a.repeats)
    result = {"machine": machine(), "growth": grow, "query_10min_2000_points": q}
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        m = result["machine"]
        print(f"{m['date']} · {m['nproc']} × {m['cpu']} · Python {m['python']} · load {m['loadavg_1m']}")
        print(f"growth: {grow['mb_per_hour_db']} MB/h of database ({grow['bytes_per_sample']} B/sample, "
              f"{grow['records']} samples, {grow['blocks']} blocks of ~{grow['median_block_records']}; "
              f"payload {grow['mb_per_hour_payload']} MB/h; skipped {grow['skipped_records']})")
        for label in ("all_columns", "two_columns"):
            v = q[label]
            print(f"10-min window @2000 points, {label}: p50 {v['p50_ms']} ms, p95 {v['p95_ms']} ms "
                  f"({v['points']} points, {v['bytes']} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
