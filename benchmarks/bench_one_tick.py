"""The four speed bars of issue 13, measured on a code tree through its command line.

    .venv/bin/python benchmarks/bench_one_tick.py                    # this checkout
    .venv/bin/python benchmarks/bench_one_tick.py --tree /tmp/main   # another checkout (e.g. `git archive main`)

Every number comes from a subprocess that imports the project from ``--tree`` (``PYTHONPATH``), so a
checkout of ``main`` and this branch are measured by the same script with the same interpreter and
libraries — run both in one session and compare the ratios (the machine is shared):

* ``simulate_rtf`` — ``r2r simulate --recipe paper-fig9 --seed 11 --json`` (the GPR monitor and the
  rules in the loop), its own ``realtime_factor``; ``--repeat`` runs, median and range;
* ``tick_us`` — ``r2r bench --ticks N --realtime 0.5 --json``: the worker tick in-process, p50 / p99;
* ``tick_rt_us`` — the same ``LineTick.step`` into a telemetry ring, timed tick by tick under the
  worker's real-time set-up (``runtime.realtime.realtime_section``: frozen GC, SCHED_FIFO, pinned to
  the first allowed CPU) as the worker runs it — one snippet, the same for every checkout;
* ``dataset_s`` — ``control_core.batch.healthy_dataset(30, 30.0)``, the 900,000-sample healthy
  dataset, wall time inside the process (imports and kernel loading excluded);
* ``evaluate_s`` — ``r2r evaluate --healthy-hours H --trials T --json``, its ``wall_s`` and the
  process's wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATASET = ("import time; from control_core.batch import healthy_dataset; healthy_dataset(2, 1.0); "
           "t0 = time.perf_counter(); ds = healthy_dataset(30, 30.0, seed=0, mismatch=0.1); "
           "import json; print(json.dumps({'s': time.perf_counter() - t0, 'rows': len(ds['t_s'])}))")


TICK_RT = """
import json, os, sys, time
import numpy as np
from control_core.monitor.store import resolve_model
from control_core.recipe import builtin_recipe
from control_core.runtime.realtime import realtime_section
from control_core.runtime.shm import TelemetryRing
from control_core.runtime.tick import LineTick
from control_core.runtime.worker import sim_plant_factory
n = int(sys.argv[1])
ring = TelemetryRing.create(f"r2rbt{os.getpid()}", 4096)
try:
    tick = LineTick(sim_plant_factory, predictor=resolve_model(None, "rich").predictor(), publish=ring.write)
    recipe = builtin_recipe("paper-fig9").model_dump(mode="json")
    times = np.empty(n)
    with realtime_section(fifo=True, cpu=min(os.sched_getaffinity(0))) as setup:
        for k in range(n):
            if tick.state.name == "IDLE":
                tick.start({"recipe": recipe, "run_id": tick.run_id + 1, "seed": tick.run_id + 1})
            t0 = time.perf_counter_ns()
            tick.step()
            times[k] = time.perf_counter_ns() - t0
finally:
    ring.close()
us = times / 1e3
print(json.dumps({"p50": round(float(np.percentile(us, 50)), 2), "p99": round(float(np.percentile(us, 99)), 2),
                  "max": round(float(us.max()), 2), "set_up": setup}))
"""


def _run(tree: Path, args: list[str], timeout: float = 1800.0) -> tuple[dict, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=tree, timeout=timeout)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed in {tree}:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1]), wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to measure (default: this one)")
    ap.add_argument("--repeat", type=int, default=5, help="runs of r2r simulate")
    ap.add_argument("--ticks", type=int, default=100_000, help="ticks of r2r bench")
    ap.add_argument("--healthy-hours", type=float, default=0.5)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--skip-evaluate", action="store_true")
    args = ap.parse_args(argv)
    tree = args.tree.resolve()
    cli = ["-m", "backend.cli"]
    out: dict = {"tree": str(tree), "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "cpus": os.cpu_count(),
                 "loadavg_before": os.getloadavg()[0]}
    rtf = [_run(tree, [*cli, "simulate", "--recipe", "paper-fig9", "--seed", "11", "--json"])[0]["realtime_factor"]
           for _ in range(args.repeat)]
    out["simulate_rtf"] = {"median": statistics.median(rtf), "min": min(rtf), "max": max(rtf), "runs": rtf}
    bench, _ = _run(tree, [*cli, "bench", "--ticks", str(args.ticks), "--realtime", "0.5", "--json"])
    out["tick_us"] = bench["tick_us"]
    out["bench_realtime_factor"] = bench["realtime_factor"]
    out["tick_rt_us"], _ = _run(tree, ["-c", TICK_RT, str(args.ticks)])
    ds, _ = _run(tree, ["-c", DATASET])
    out["dataset_s"] = round(ds["s"], 2)
    out["dataset_rows"] = ds["rows"]
    if not args.skip_evaluate:
        ev, wall = _run(tree, [*cli, "evaluate", "--healthy-hours", str(args.healthy_hours), "--trials",
                               str(args.trials), "--json"])
        out["evaluate_s"] = {"wall_s": ev["wall_s"], "process_s": round(wall, 1), "false_trips": ev["false_trips"],
                             "detected": {k: v["detected"] for k, v in ev["faults"].items()}}
    out["loadavg_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
