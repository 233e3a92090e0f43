"""Site historian benchmark (not a test): N lines' recorders writing into one PostgreSQL database.

Run from the project root (PostgreSQL's binaries installed, e.g. Debian's ``postgresql``)::

    .venv/bin/python benchmarks/bench_site_historian.py [--lines 1,5,10,20] [--duration 60] [--json]

What each line is: one process, as one ``r2r serve`` per line is on a site — the real
``backend.telemetry.recorder.Recorder`` (``line_id`` ``line-<i>``, its own run) on its own lossless
``backend.telemetry.reader.Lane``, fed as the telemetry reader feeds it: every
``READ_PERIOD_S`` (10 ms) a batch of the records published since the last one, at 1 kHz of wall time.
The records are the paper's Figure 9 run (``paper-fig9``: eleven segments with steps and a reversal,
57,100 ticks, from the simulator with the shipped monitor model), tiled with the ticks running on, so
every line records what a plant's runs look like, not a steady segment.

The database is a throw-away PostgreSQL cluster with its **default durability** (``fsync`` and
``synchronous_commit`` on; unlike the test suite's cluster), one fresh migrated database per step. For
each step of ``--lines`` the N line processes start together and record ``--duration`` seconds; meanwhile
this process times window queries of line 0's run (the whole run so far at 2,000 points, every column,
as ``GET /runs/{id}/telemetry`` reads it: ``backend.historian.history.window``).

Measured per step:

- **lag**: every 0.25 s each line's published records minus its recorder's stored ones, in seconds of
  telemetry (a block of 1,000 ticks is written once its second is complete, or 1.5 s old at the latest,
  so ~1–1.5 s is the design's own floor); p50 / p99 / max over all lines, and at the end of the feed;
  then how long the final flush took.
- **growth**: ``pg_database_size`` after minus before (tables and indexes; the WAL is not in it), per
  line and recorded hour; the block and tier payloads of it.
- **queries** while the lines write: p50 / p95 of the window query's wall time.
- **CPU**: the line processes' user+system CPU over the step (per line, % of one core) and the
  machine's utilisation of all its cores from ``/proc/stat`` (the rest is PostgreSQL and this process).

A step **keeps up** when the lag's p99 and its value at the end of the feed are at most
:data:`LAG_OK_S` (twice the recorder's 1.5 s write deadline) and the final flush ends within
:data:`DRAIN_OK_S`; the ramp stops after the first step that does not.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "helpers"))

LAG_OK_S = 3.0
"""A line whose stored telemetry trails its published telemetry by more than this is falling behind."""
DRAIN_OK_S = 5.0
"""The final flush of a line that kept up ends within this."""
SAMPLE_EVERY_S = 0.25
QUERY_FROM_S = 10.0
"""Window queries start this long into a step (the run has a few blocks by then)."""
RUN_ID_BASE = 1000


def fig9_records() -> np.ndarray:
    """The telemetry records of one paper-fig9 run on the simulator (the shipped monitor model on)."""
    from control_core.monitor.store import resolve_model
    from control_core.recipe import builtin_recipe
    from control_core.runtime.plants import sim_plant_factory
    from control_core.runtime.telemetry import TELEMETRY_DTYPE, LineState
    from control_core.runtime.tick import LineTick, TickSettings

    artifact = resolve_model(None)
    tick = LineTick(sim_plant_factory, predictor=artifact.predictor() if artifact is not None else None,
                    publish=lambda r: None, settings=TickSettings(simulated=True))
    tick.start({"recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": 1})
    parts = []
    while True:
        records, _ = tick.run(5000)
        parts.append(records)
        if tick.state is LineState.IDLE:
            break
    run = np.concatenate(parts)
    run = run[run["run_id"] == 1]
    records = np.empty(len(run), dtype=TELEMETRY_DTYPE)  # what the worker's ring holds, field by field
    for name in TELEMETRY_DTYPE.names or ():
        records[name] = run[name]
    return records


def line_process(url: str, index: int, records_path: str, duration_s: float, start_at_unix_s: float,
                 out: Any) -> None:
    """One line: its recorder on its lane, fed at 1 kHz of wall time for ``duration_s``; puts its figures."""
    from backend.db.session import make_engine, make_sessionmaker
    from backend.telemetry.reader import READ_PERIOD_S, Batch, Lane
    from backend.telemetry.recorder import Recorder
    from control_core.runtime.telemetry import TELEMETRY_DTYPE

    source = np.load(records_path).view(TELEMETRY_DTYPE)  # the ring's aligned dtype (np.load drops the flag)
    engine = make_engine(url)
    recorder = Recorder(make_sessionmaker(engine), line_id=f"line-{index}")
    lane = Lane(recorder)
    lane.start()
    total = int(duration_s * 1000)
    run_id = RUN_ID_BASE + index
    time.sleep(max(0.0, start_at_unix_s - time.time()))
    cpu0 = _cpu_s()
    t0 = time.monotonic()
    published, lags_s, next_sample = 0, [], t0 + SAMPLE_EVERY_S
    while published < total:
        now = time.monotonic()
        due = min(int((now - t0) * 1000), total)
        if due > published:
            ticks = np.arange(published, due)
            part = source[ticks % len(source)]  # fancy indexing: a copy
            part["tick"], part["run_id"], part["t_s"] = ticks, run_id, ticks * 1e-3
            lane.put(Batch(generation=1, records=part, read_at_unix_s=time.time()))
            published = due
        if now >= next_sample:
            lags_s.append((published - recorder.stats().stored_records) / 1000)
            next_sample += SAMPLE_EVERY_S
        time.sleep(READ_PERIOD_S)
    end_lag_s = (published - recorder.stats().stored_records) / 1000
    t_feed_end = time.monotonic()
    marker = lane.marker()
    flushed = marker.done.wait(120.0) and marker.ok
    drain_s = time.monotonic() - t_feed_end
    cpu_s = _cpu_s() - cpu0
    lane.stop()
    stats = recorder.stats()
    engine.dispose()
    out.put({"line": index, "published": published, "stored": stats.stored_records, "flushed": bool(flushed),
             "lags_s": lags_s, "end_lag_s": end_lag_s, "drain_s": drain_s, "cpu_s": cpu_s,
             "wall_s": t_feed_end - t0, "lane_blocked_s": lane.blocked_s, "skipped": stats.skipped_records,
             "dropped": stats.dropped_records, "db_errors": stats.db_errors, "last_write_ms": stats.last_write_ms})


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _machine_busy() -> tuple[int, int]:
    """(busy, total) jiffies of all cores (``/proc/stat``)."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def _query_loop(url: str, run_id: int, start_at: float, stop_at: float, times_ms: list[float]) -> None:
    """From ``start_at`` to ``stop_at`` (monotonic): line 0's run so far at 2,000 points, every column."""
    from backend.db.session import make_engine, make_sessionmaker
    from backend.historian.history import parse_columns, window

    time.sleep(max(0.0, start_at - time.monotonic()))
    engine = make_engine(url)
    sessions = make_sessionmaker(engine)
    columns = parse_columns(None)
    try:
        while time.monotonic() < stop_at:
            t0 = time.perf_counter()
            with sessions() as session:
                window(session, run_id, from_s=0.0, to_s=None, max_points=2000, raw=False, columns=columns)
            times_ms.append((time.perf_counter() - t0) * 1e3)
            time.sleep(0.2)
    finally:
        engine.dispose()


def _db_sizes(url: str) -> dict[str, int]:
    from sqlalchemy import text

    from backend.db.session import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return {"db_bytes": int(conn.execute(text("SELECT pg_database_size(current_database())")).scalar_one()),
                    "block_payload_bytes": int(conn.execute(text(
                        "SELECT coalesce(sum(length(data)), 0) FROM telemetry_blocks")).scalar_one()),
                    "tier_payload_bytes": int(conn.execute(text(
                        "SELECT coalesce(sum(length(data)), 0) FROM telemetry_tiers")).scalar_one())}
    finally:
        engine.dispose()


def _add_runs(url: str, lines: int) -> None:
    from backend.db.session import make_engine, make_sessionmaker
    from backend.db.tables import Run

    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            session.add_all([Run(id=RUN_ID_BASE + i, line_id=f"line-{i}", recipe_name="paper-fig9", recipe_version=1,
                                 recipe_snapshot={}, state="running") for i in range(lines)])
            session.commit()
    finally:
        engine.dispose()


def pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


def step(server: Any, lines: int, duration_s: float, records_path: str) -> dict[str, Any]:
    """One step of the ramp: ``lines`` recorders into a fresh database for ``duration_s``."""
    import threading

    url = server.new_database(migrated=True)
    _add_runs(url, lines)
    before = _db_sizes(url)
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    start_at = time.time() + 3.0 + 0.3 * lines  # every process imported and connected by then
    procs = [ctx.Process(target=line_process, args=(url, i, records_path, duration_s, start_at, out))
             for i in range(lines)]
    for p in procs:
        p.start()
    time.sleep(max(0.0, start_at - time.time()))
    busy0 = _machine_busy()
    query_ms: list[float] = []
    mono_start = time.monotonic()
    q = threading.Thread(target=_query_loop, args=(url, RUN_ID_BASE, mono_start + QUERY_FROM_S,
                                                   mono_start + duration_s, query_ms))
    q.start()
    results = [out.get(timeout=duration_s + 300) for _ in procs]
    busy1 = _machine_busy()
    q.join()
    for p in procs:
        p.join(30)
    after = _db_sizes(url)
    lags = [x for r in results for x in r["lags_s"]]
    hours = duration_s / 3600
    growth = after["db_bytes"] - before["db_bytes"]
    cpu_line_pct = [100 * r["cpu_s"] / r["wall_s"] for r in results]
    machine_pct = 100 * (busy1[0] - busy0[0]) / max(busy1[1] - busy0[1], 1) * (os.cpu_count() or 1)
    lag_p99, end_lag = pct(lags, 99), max(r["end_lag_s"] for r in results)
    drain = max(r["drain_s"] for r in results)
    lost = sum(r["published"] - r["stored"] for r in results)
    keeps_up = (lag_p99 is not None and lag_p99 <= LAG_OK_S and end_lag <= LAG_OK_S and drain <= DRAIN_OK_S
                and all(r["flushed"] for r in results) and lost == 0)
    return {
        "lines": lines, "duration_s": duration_s, "keeps_up": keeps_up,
        "lag_s": {"p50": pct(lags, 50), "p99": lag_p99, "max": round(max(lags), 2) if lags else None,
                  "end_of_feed_max": round(end_lag, 2)},
        "final_flush_s_max": round(drain, 2),
        "records": {"published": sum(r["published"] for r in results), "not_stored": lost,
                    "skipped": sum(r["skipped"] for r in results), "dropped": sum(r["dropped"] for r in results),
                    "db_errors": sum(r["db_errors"] for r in results)},
        "lane_blocked_s_max": round(max(r["lane_blocked_s"] for r in results), 3),
        "last_write_ms_max": round(max(r["last_write_ms"] for r in results), 1),
        "growth": {"db_bytes": growth, "mb_per_line_hour": round(growth / lines / hours / 1e6, 1),
                   "block_payload_mb_per_line_hour": round(
                       (after["block_payload_bytes"] - before["block_payload_bytes"]) / lines / hours / 1e6, 1),
                   "tier_payload_mb_per_line_hour": round(
                       (after["tier_payload_bytes"] - before["tier_payload_bytes"]) / lines / hours / 1e6, 2)},
        "window_query_ms": {"n": len(query_ms), "p50": pct(query_ms, 50), "p95": pct(query_ms, 95)},
        "cpu": {"per_line_pct_of_a_core": pct(cpu_line_pct, 50), "lines_total_pct": round(sum(cpu_line_pct), 1),
                "machine_pct": round(machine_pct, 1), "cores": os.cpu_count()},
    }


def machine() -> dict[str, Any]:
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), "?")
    pg = subprocess.run(["sh", "-c", "ls /usr/lib/postgresql"], capture_output=True, text=True).stdout.split()
    return {"date": subprocess.run(["date"], capture_output=True, text=True).stdout.strip(), "nproc": os.cpu_count(),
            "cpu": cpu, "python": sys.version.split()[0], "postgresql": pg[-1] if pg else "?",
            "loadavg_1m_at_start": round(os.getloadavg()[0], 2)}


def main() -> int:
    from pg_server import PostgresServer

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lines", default="1,5,10,20", help="the ramp: line counts, comma-separated")
    ap.add_argument("--duration", type=float, default=60.0, help="recorded seconds per step")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    counts = [int(x) for x in a.lines.split(",")]
    info = machine()
    print("simulating paper-fig9 ...", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="bench-site-") as tmp:
        records_path = str(Path(tmp) / "fig9.npy")
        np.save(records_path, fig9_records())
        server = PostgresServer(durable=True)
        steps = []
        try:
            for n in counts:
                print(f"{n} lines for {a.duration:.0f} s ...", file=sys.stderr)
                s = step(server, n, a.duration, records_path)
                steps.append(s)
                print(f"  keeps up: {s['keeps_up']}; lag p99 {s['lag_s']['p99']} s; "
                      f"{s['growth']['mb_per_line_hour']} MB/line/h; query p50 {s['window_query_ms']['p50']} ms; "
                      f"machine {s['cpu']['machine_pct']} %", file=sys.stderr)
                if not s["keeps_up"]:
                    break
        finally:
            server.stop()
    result = {"machine": info, "steps": steps,
              "first_step_behind": next((s["lines"] for s in steps if not s["keeps_up"]), None)}
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        for s in steps:
            print(json.dumps(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
