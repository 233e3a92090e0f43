"""Headless speed of the real worker process (not a test; a number for docs/BENCHMARKS.md).

Spawns ``python -m control_core.worker --pacing headless``, starts paper-fig9 through the command
channel (monitor on, the shipped model) and reads the worker's tick counter from the status block
over ``--seconds`` of wall time while the run is in its profile. Unlike ``r2r bench``'s in-process
loop this includes everything the worker does per tick: the command poll, the heartbeat, the timing
histograms and a status publish every 50 ticks. Run from the project root::

    .venv/bin/python benchmarks/bench_worker_headless.py [--seconds 0.8] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from control_core.errors import SharedMemoryError
from control_core.recipe import builtin_recipe
from control_core.runtime.shm import CommandChannel, CommandKind, StatusBlock, cleanup, segment_names


def one_run(seconds: float) -> float:
    """Simulated seconds per wall second over ``seconds`` of a running fig9 line."""
    prefix = f"r2rheadless{os.getpid()}{time.monotonic_ns() % 100000}"
    names = segment_names(prefix)
    proc = subprocess.Popen([sys.executable, "-m", "control_core.worker", "--prefix", prefix, "--pacing",
                             "headless", "--supervisor-timeout", "60"])
    status = commands = None
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                status = status or StatusBlock.attach(names.status)
                if status.snapshot().worker_pid == proc.pid:
                    break
            except SharedMemoryError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("the worker did not come up within 60 s")
            time.sleep(0.01)
        commands = CommandChannel.attach(names.commands)
        recipe = builtin_recipe("paper-fig9")
        res = commands.wait_result(commands.send(CommandKind.START, {"recipe": recipe.model_dump(mode="json"),
                                                                     "run_id": 1}), 10.0)
        if not res.ok:
            raise RuntimeError(res.message)
        k0, t0 = status.snapshot().tick, time.monotonic()
        time.sleep(seconds)
        k1, t1 = status.snapshot().tick, time.monotonic()
        if (k1 - k0) * 1e-3 > recipe.duration_s:
            raise RuntimeError("the profile ended inside the window: use fewer --seconds")
        return (k1 - k0) * 1e-3 / (t1 - t0)
    finally:
        for seg in (status, commands):
            if seg is not None:
                seg.close()
        proc.terminate()
        proc.wait(20)
        cleanup(names.all())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=0.8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    factors = [round(one_run(args.seconds), 1) for _ in range(args.repeats)]
    out = {"realtime_factors": factors, "median": statistics.median(factors)}
    print(json.dumps(out) if args.json else f"worker headless: {factors} (median {out['median']}x real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
