"""Ramp the live-stream load until the service sheds (not a test; numbers for docs/BENCHMARKS.md and
docs/RELIABILITY.md).

Runs ``benchmarks/load_stream.py`` (its own ``r2r serve``, worker, SQLite file, a run in progress, a
``GET /api/v1/line`` poller at 10 Hz) once per client count, with ``R2R_WS_MAX_CLIENTS`` lifted to
``--ws-limit`` so the stream's own behaviour shows, and one more run at the highest level with the
default limit. For each level: frames/s per client, clients refused or dropped (and why), API p50/p99,
503s, the worker's tick lateness p99 and deadline misses. The first level at which something gives —
a client dropped or refused, a client under 20 frames/s, API p99 over 50 ms, a 503 — is where the
service sheds, and the line says what shed. The 1 kHz loop must never be the one: its deadline misses
and lateness are reported beside every level. Run from the project root::

    .venv/bin/python benchmarks/load_ramp.py [--levels 10,25,50,100,200] [--duration 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def level(clients: int, duration_s: float, env: list[str], extra: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, str(HERE / "load_stream.py"), "--clients", str(clients), "--duration", str(duration_s),
           "--recipe", "paper-fig8", "--json", *extra]
    for item in env:
        cmd += ["--env", item]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 240, check=False, cwd=HERE.parent)
    if not out.stdout.strip().startswith("{"):
        raise RuntimeError(f"load_stream.py at {clients} clients failed: {out.stderr[-2000:]}")
    result: dict[str, Any] = json.loads(out.stdout)
    return result


def shed(r: dict[str, Any]) -> list[str]:
    what = []
    if r["clients_refused_or_dropped"]:
        what.append(f"{r['clients_refused_or_dropped']} stream clients closed ({'; '.join(r['close_reasons'])})")
    if r["frames_per_s"]["min"] < 20.0:
        what.append(f"slowest client {r['frames_per_s']['min']:.1f} frames/s (< 20)")
    if r["api_latency_ms"]["p99"] >= 50.0:
        what.append(f"API p99 {r['api_latency_ms']['p99']:.1f} ms (≥ 50)")
    if r["api_failed_requests"]:
        what.append(f"{r['api_failed_requests']} API requests refused")
    return what


def row(r: dict[str, Any]) -> str:
    f, a, s = r["frames_per_s"], r["api_latency_ms"], r["server"]
    return (f"{r['clients']:>5} | {f['min']:6.1f} {f['median']:6.1f} | {r['clients_refused_or_dropped']:>4} | "
            f"{a['p50']:6.2f} {a['p99']:7.2f} | {r['api_failed_requests']:>4} | {s['cpu_cores']:.2f} | "
            f"{s['worker_lateness_p99_us']} | {s['worker_deadline_misses']} | {'; '.join(shed(r)) or '-'}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--levels", default="10,25,50,100,200")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--ws-limit", type=int, default=1000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    levels = [int(x) for x in args.levels.split(",")]
    results = [level(n, args.duration, [f"R2R_WS_MAX_CLIENTS={args.ws_limit}"], []) for n in levels]
    default_limit = level(levels[-1], args.duration, [], [])
    first = next((r for r in results if shed(r)), None)
    summary = {"levels": results, "with_default_limit": default_limit,
               "sheds_at_clients": first["clients"] if first else None, "what_shed": shed(first) if first else [],
               "worker_deadline_misses": [r["server"]["worker_deadline_misses"] for r in results]}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print("clients | frames/s min median | shed | API p50 p99 [ms] | 503 | cores | worker lateness p99 [µs] | "
          "misses | what gave")
    for r in results:
        print(row(r))
    print(f"default R2R_WS_MAX_CLIENTS: {row(default_limit)}")
    print(f"sheds first at {summary['sheds_at_clients']} clients: {'; '.join(summary['what_shed']) or 'nothing'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
