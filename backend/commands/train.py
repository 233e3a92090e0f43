"""``r2r train``: healthy dataset (batched simulator, or a file) → three GPR models → one artifact."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path
from typing import Any

from control_core.batch import healthy_dataset
from control_core.monitor.dataset import load_dataset, save_dataset
from control_core.monitor.train import TrainConfig, train


def add_parser(sub: Any) -> None:
    p = sub.add_parser("train", help="generate the healthy dataset and train the GPR fault monitor",
                       description="Generate the paper's healthy dataset (30 sessions x 30 s at 1 kHz = 900,000 "
                       "samples) with the batched simulator, or read one, and train the three GPR models.")
    p.add_argument("--preset", choices=["rich", "paper"], default="rich")
    p.add_argument("--sessions", type=int, default=30)
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="seconds per session")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mismatch", type=float, default=0.1)
    p.add_argument("--dataset", default=None, metavar="NPZ", help="train on this dataset file instead")
    p.add_argument("--save-dataset", default=None, metavar="NPZ", help="also write the generated dataset")
    p.add_argument("--subset", type=int, default=None, help="rows for the exact hyperparameter fit")
    p.add_argument("--inducing", type=int, default=None, help="inducing points of the sparse posterior")
    p.add_argument("--out", default=None, metavar="NPZ", help="artifact path (default data/models/monitor-P.npz)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


class _Bar:
    """A progress bar on stderr when it is a terminal, else one line per stage."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last = ""

    def __call__(self, fraction: float, message: str) -> None:
        if self.tty:
            n = int(30 * fraction)
            sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {fraction:5.1%} {message[:60]:60}")
            sys.stderr.flush()
        elif message != self.last:
            sys.stderr.write(f"{fraction:5.1%} {message}\n")
        self.last = message

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")


def run(args: argparse.Namespace) -> int:
    bar = _Bar()
    t0 = time.perf_counter()
    if args.dataset:
        ds = load_dataset(args.dataset)
    else:
        ds = healthy_dataset(args.sessions, args.duration, seed=args.seed, mismatch=args.mismatch,
                             progress=lambda f, m: bar(0.3 * f, m))
        if args.save_dataset:
            save_dataset(args.save_dataset, ds)
    t_data = time.perf_counter() - t0
    kw: dict[str, Any] = {}
    if args.subset:
        kw["subset_size"] = args.subset
    if args.inducing:
        kw["n_inducing"] = args.inducing
    cfg = TrainConfig(seed=args.seed, **kw)
    stamp = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    res = train(ds, args.preset, cfg, created_at=stamp, progress=lambda f, m: bar(0.3 + 0.7 * f, m))
    bar.done()
    out = Path(args.out or Path("data") / "models" / f"monitor-{args.preset}.npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    res.artifact.save(out)
    summary = {"model": str(out), "preset": args.preset, "rows": len(ds["t_s"]),
               "dataset_hash": res.artifact.dataset_hash, "dataset_s": round(t_data, 2),
               "train_s": round(time.perf_counter() - t0 - t_data, 2), "metrics": res.artifact.metrics()}
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        print(f"trained {args.preset} monitor on {summary['rows']} rows in {summary['train_s']} s "
              f"(dataset {summary['dataset_s']} s) -> {out}")
        for name, m in summary["metrics"].items():
            print(f"  {name:8} " + "  ".join(f"{k}={v:.4g}" for k, v in m.items() if isinstance(v, int | float)))
    return 0
