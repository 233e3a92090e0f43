"""``r2r bench``: tick, monitor, pacing and training benchmark (see ``control_core.bench``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from control_core.bench import bench
from control_core.monitor.store import resolve_model
from control_core.runtime.realtime import describe


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmark the 1 kHz tick, the monitor, pacing and training")
    p.add_argument("--ticks", type=int, default=100_000, help="ticks of the full pipeline (≥ 100,000 for the record)")
    p.add_argument("--realtime", type=float, default=10.0, metavar="S", help="seconds of real-time pacing at 1 kHz")
    p.add_argument("--train", action="store_true", help="also time dataset generation and training (~1–2 min)")
    p.add_argument("--preset", choices=["rich", "paper"], default="rich")
    p.add_argument("--monitor-model", default=None, metavar="NPZ")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control_core.errors import ConfigError

    if not 1_000 <= args.ticks <= 10_000_000:
        raise ConfigError(f"--ticks {args.ticks}: must be within 1,000–10,000,000")
    if not 0 <= args.realtime <= 3600:
        raise ConfigError(f"--realtime {args.realtime}: must be within 0–3600 s")
    artifact = resolve_model(args.monitor_model, args.preset)

    def progress(f: float, m: str) -> None:
        if sys.stderr.isatty():
            sys.stderr.write(f"\r{f:5.1%} {m[:60]:60}")
            sys.stderr.flush()

    res = bench(artifact, ticks=args.ticks, realtime_s=args.realtime, train=args.train, progress=progress)
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    if args.json:
        print(json.dumps(res))
        return 0
    t = res["tick_us"]
    print(f"full tick        p50 {t['p50']} µs  p99 {t['p99']} µs  max {t['max']} µs  over {res['ticks']} ticks")
    if "monitor_us" in res:
        print(f"monitor (3 GPR)  p50 {res['monitor_us']['p50']} µs  p99 {res['monitor_us']['p99']} µs;  "
              f"scikit-learn p50 {res['sklearn_monitor_us']['p50']} µs  ({res['monitor_speedup_p50']}x)")
    print(f"headless         {res['realtime_factor']}x real time")
    lt = res["lateness_us"]
    print(f"real-time 1 kHz  lateness p50 {lt['p50']} µs  p99 {lt['p99']} µs  max {lt['max']} µs, "
          f"{res['deadline_misses']} deadline misses in {res['realtime_s']} s")
    print(f"  set-up         {describe(res['realtime_setup'])}; {res['late_wake_misses']} woken late, "
          f"{res['long_tick_misses']} long ticks")
    if "canary_deadline_misses" in res:
        print(f"  machine        an empty pacing loop on another CPU missed {res['canary_deadline_misses']} times; "
              f"{res['misses_during_canary_stall']} of ours fell in one of its stalls")
    if "train_s" in res:
        print(f"dataset          {res['dataset_rows']} rows in {res['dataset_s']} s; training {res['train_s']} s")
    return 0
