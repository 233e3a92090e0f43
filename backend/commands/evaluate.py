"""``r2r evaluate``: false trips over hours of healthy operation and detection of every fault kind."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from control_core.evaluate import evaluate
from control_core.monitor.store import resolve_model


def add_parser(sub: Any) -> None:
    p = sub.add_parser("evaluate", help="evaluate fault detection (false trips, delays, isolation)")
    p.add_argument("--healthy-hours", type=float, default=0.5, metavar="H")
    p.add_argument("--trials", type=int, default=20, metavar="N", help="trials per fault kind")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mismatch", type=float, default=0.1)
    p.add_argument("--preset", choices=["rich", "paper"], default="rich", help="shipped model to use")
    p.add_argument("--monitor-model", default=None, metavar="NPZ", help="trained monitor file")
    p.add_argument("--detector", choices=["gpr", "pca", "threshold"], default="gpr")
    p.add_argument("--no-rules", action="store_true",
                   help="GPR residual tests alone, without the rule-based checks (to see what the models add)")
    p.add_argument("--tension-min", type=float, default=0.1, metavar="N",
                   help="lowest tension set point of the random profiles [N] (default the load cell's 0.1 N)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control_core.errors import ConfigError

    if not 0 <= args.healthy_hours <= 100:
        raise ConfigError(f"--healthy-hours {args.healthy_hours}: must be within 0–100 h")
    if not 1 <= args.trials <= 1000:
        raise ConfigError(f"--trials {args.trials}: must be within 1–1000")
    if not 0.1 <= args.tension_min <= 1.6:
        raise ConfigError(f"--tension-min {args.tension_min}: must be within 0.1–1.6 N (load cell minimum to the "
                          "envelope's top)")
    predictor, baseline = None, None
    if args.detector == "gpr":
        artifact = resolve_model(args.monitor_model, args.preset)
        predictor = artifact.predictor() if artifact is not None else None
    elif args.detector == "pca":
        from control_core.batch import healthy_dataset
        from control_core.monitor.baselines import fit_pca

        baseline = fit_pca(healthy_dataset(30, 30.0, seed=args.seed + 7919, mismatch=args.mismatch))

    def progress(f: float, m: str) -> None:
        if sys.stderr.isatty():
            sys.stderr.write(f"\r{f:5.1%} {m[:70]:70}")
            sys.stderr.flush()

    res = evaluate(healthy_hours=args.healthy_hours, trials=args.trials, seed=args.seed, mismatch=args.mismatch,
                   detector=args.detector, predictor=predictor, baseline=baseline, progress=progress,
                   rules=not args.no_rules, tension_min_n=args.tension_min)
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    res["preset"] = args.preset if args.detector == "gpr" else None
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{args.detector}: {res['false_trips']} false trips in {res['healthy_hours']} h "
          f"({res['false_trip_rate_per_hour']:.2f}/h), {res['wall_s']} s")
    for kind, f in res["faults"].items():
        print(f"  {kind:24} detected {f['detected']}/{f['trials']}  median {f['median_delay_ticks']} ticks  "
              f"p95 {f['p95_delay_ticks']}  evidence {f['median_evidence_ticks']}  isolated {f['isolated_correctly']}")
    return 0
