"""Real-time pacing of the worker's loop: the tick against an empty loop, with and without load.

Not a test; numbers for docs/BENCHMARKS.md. Each case is ``control_core.bench.pacing_run``: the
worker's 1 kHz loop (the full compiled tick on the simulator, into a telemetry ring, the worker's
real-time set-up) for ``--seconds``, pinned to CPU 0, while a canary (the same rate keeper with no
tick, at SCHED_FIFO) paces on CPU 1; a miss of the loop that overlaps a miss of the canary is a stall
of the machine.

Cases: SCHED_FIFO (the worker's default) and normal priority (``--no-fifo``), each alone and with
``--hogs`` CPU-bound processes running (what a busy service or a test run does to the loop). Run
from the project root::

    .venv/bin/python benchmarks/bench_pacing.py [--seconds 30] [--hogs 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from typing import Any

from control_core.bench import pacing_run
from control_core.monitor.store import resolve_model


def _hog(until: float) -> None:
    x = 0
    while time.monotonic() < until:
        x += 1


def run_case(seconds: float, fifo: bool, hogs: int) -> dict[str, Any]:
    artifact = resolve_model(None, "rich")
    procs = [mp.Process(target=_hog, args=(time.monotonic() + seconds + 5.0,)) for _ in range(hogs)]
    for p in procs:
        p.start()
    try:
        out = pacing_run(seconds, artifact.predictor() if artifact is not None else None, fifo=fifo)
    finally:
        for p in procs:
            p.terminate()
            p.join()
    return {"scheduler": out["realtime_setup"]["scheduler"], "hogs": hogs, **out}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--hogs", type=int, default=2, help="CPU-bound competitor processes in the loaded cases")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if len(os.sched_getaffinity(0)) < 2:
        print("needs two usable CPUs (the loop on one, the canary on another)", file=sys.stderr)
        return 2
    rows = [run_case(args.seconds, fifo, hogs) for hogs in (0, args.hogs) for fifo in (True, False)]
    if args.json:
        print(json.dumps(rows))
        return 0
    for r in rows:
        lat = r["lateness_us"]
        print(f"{r['scheduler'][:10]:10s} hogs={r['hogs']}  misses {r['deadline_misses']:4d} "
              f"(max {r['max_consecutive_misses']} in a row; {r['misses_during_canary_stall']} during a canary "
              f"stall; canary {r['canary_deadline_misses']})  lateness p50 {lat['p50']} p99 {lat['p99']} "
              f"max {lat['max']} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
