"""The 1 kHz worker's lateness while a GPR training job runs (not a test; numbers for docs/BENCHMARKS.md).

Starts ``r2r serve`` on a free port with a temporary data dir (real worker, SQLite file, recorder, job
runner), records two short healthy runs, then starts a long run and, after ``--baseline`` seconds of it,
a training job from the two runs through the API (``--effort``, ``--synthetic-sessions`` ×
``--synthetic-seconds``; the defaults are the full-size job: ``r2r train``'s settings on 30 × 30 s of
simulated data plus the recorded runs, and the default fault suite). When the job has ended it stops the
run and reads every tick's ``lateness_us`` (how late the tick woke after its deadline) from the run's
stored telemetry (CSV export), split by the worker's tick counter into the window before the job and the
window while the job ran. Printed: p50 / p99 / p99.9 / max lateness of both windows, their ratio, the
deadline misses counted by the worker in each window, the job's duration and its stages. Run from the
project root::

    .venv/bin/python benchmarks/bench_jobs_lateness.py [--baseline 30] [--effort full|quick] [--json]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "service"))

from worker_helpers import Server, short_recipe, wait_for  # noqa: E402  (the tests' real-server launcher)


def quantiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {}
    return {"n": int(x.size), "p50_us": round(float(np.percentile(x, 50)), 1),
            "p99_us": round(float(np.percentile(x, 99)), 1), "p999_us": round(float(np.percentile(x, 99.9)), 1),
            "max_us": round(float(x.max()), 1), "over_1ms": int(np.sum(x > 1000.0))}


def measure(args: argparse.Namespace, data_dir: Path) -> dict[str, Any]:
    server = Server(data_dir)
    try:
        health = server.wait_ready(120)
        assert server.post("/api/v1/recipes", short_recipe("bench-short", 4.0)).status_code == 201
        assert server.post("/api/v1/recipes", short_recipe("bench-long", 1800.0, 0.1)).status_code == 201
        runs = []
        for _ in range(2):
            rid = server.post("/api/v1/line/start", {"recipe": "bench-short"}).json()["run_id"]
            server.wait_run(rid, "completed", 60)
            runs.append(rid)
        long_run = server.post("/api/v1/line/start", {"recipe": "bench-long"}).json()["run_id"]
        server.wait_line("running", 20)
        time.sleep(args.baseline)
        h0 = server.health()["worker"]
        body: dict[str, Any] = {"kind": "train", "runs": runs, "effort": args.effort, "preset": "rich",
                                "synthetic": {"sessions": args.synthetic_sessions, "seconds": args.synthetic_seconds}}
        if args.quick_suite:
            body["suite"] = {"trials": 1, "healthy_sessions": 0}
        t0 = time.monotonic()
        r = server.post("/api/v1/jobs", body)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        stages: list[tuple[str, float]] = []

        def done() -> dict[str, Any] | None:
            job: dict[str, Any] = server.get(f"/api/v1/jobs/{job_id}").json()
            if job["stage"] and (not stages or stages[-1][0] != job["stage"]):
                stages.append((job["stage"], round(time.monotonic() - t0, 1)))
            return job if job["state"] in ("succeeded", "failed", "cancelled") else None

        job = wait_for("training job", done, 3600, 0.5)
        wall = time.monotonic() - t0
        h1 = server.health()["worker"]
        time.sleep(2.0)
        server.post("/api/v1/line/stop")
        server.wait_run(long_run, "stopped", 120, summary=True)
        text = server.get(f"/api/v1/runs/{long_run}/telemetry.csv", params={"columns": "lateness_us,state"}).text
        rows = list(csv.DictReader(io.StringIO(text)))
        tick = np.array([int(r["tick"]) for r in rows])
        late = np.array([float(r["lateness_us"] or "nan") for r in rows])
        running = np.array([int(r["state"]) == 2 for r in rows])
        first = int(tick[0])
        before = running & (tick >= first + 2000) & (tick < int(h0["tick"]))
        during = running & (tick >= int(h0["tick"])) & (tick <= int(h1["tick"]))
        b, d = quantiles(late[before]), quantiles(late[during])
        ratio = round(d["p99_us"] / b["p99_us"], 2) if b and d and b["p99_us"] else None
        return {"date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "machine": "2 vCPUs, shared VM",
                "realtime": health["worker"].get("realtime"), "job": {"id": job_id, "state": job["state"],
                                                                      "error": job["error"], "wall_s": round(wall, 1),
                                                                      "stages": stages, "params": job["params"]},
                "lateness_before_job": b, "lateness_during_job": d,
                "p99_ratio_during_over_before": ratio,
                "deadline_misses_during_job": int(h1["deadline_misses"]) - int(h0["deadline_misses"]),
                "worker_p99_us_status_block": {"before": h0["lateness_us_p99"], "end": h1["lateness_us_p99"]}}
    finally:
        server.stop()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", type=float, default=30.0, help="seconds of the run before the job starts")
    p.add_argument("--effort", choices=["quick", "full"], default="full")
    p.add_argument("--synthetic-sessions", type=int, default=30)
    p.add_argument("--synthetic-seconds", type=float, default=30.0)
    p.add_argument("--quick-suite", action="store_true", help="one trial per fault kind, no healthy sessions")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    data_dir = Path(tempfile.mkdtemp(prefix="bench-jobs-"))
    try:
        out = measure(args, data_dir / "data")
    finally:
        shutil.rmtree(data_dir, ignore_errors=True)
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
