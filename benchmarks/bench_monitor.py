"""Benchmark: the stacked GPR monitor predictor vs scikit-learn ``predict(return_std=True)``.

Trains (or loads) a monitor, then times one tick's worth of prediction — mean and variance of all
three models — with :class:`StackedPredictor.predict` and with the three exact scikit-learn GPs
rebuilt from the same artifact (same hyperparameters, conditioned on the exact-fit subset). Prints
p50/p99 in µs, the batched cost per session, training time and held-out calibration.

    .venv/bin/python benchmarks/bench_monitor.py                       # 900k synthetic rows, rich
    .venv/bin/python benchmarks/bench_monitor.py --sessions 6 --rows 5000 --preset paper
    .venv/bin/python benchmarks/bench_monitor.py --artifact monitor.npz # time a trained file

The synthetic data (:func:`control_core.monitor.dataset.synthetic_dataset`) has the real column
set and size but is not physics: training time and predict cost are representative, the metrics
only say that the pipeline is calibrated on data of this kind.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np

from control_core.monitor.artifact import MonitorArtifact, load
from control_core.monitor.dataset import synthetic_dataset
from control_core.monitor.train import TrainConfig, sklearn_reference, train


def _percentiles(samples_ns: np.ndarray) -> dict[str, float]:
    us = samples_ns / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(us.mean())}


def _time(call: Callable[[np.ndarray], object], xs: np.ndarray, repeat: int) -> np.ndarray:
    out = np.empty(repeat, dtype=np.int64)
    for i in range(repeat):
        x = xs[i % xs.shape[0]]
        t0 = time.perf_counter_ns()
        call(x)
        out[i] = time.perf_counter_ns() - t0
    return out


def _sample_inputs(art: MonitorArtifact, n: int, rng: np.random.Generator) -> np.ndarray:
    names = art.features.input_names
    mu, sd = np.zeros(len(names)), np.ones(len(names))
    for m in art.models:
        for k, name in enumerate(m.folded.inputs):
            mu[names.index(name)], sd[names.index(name)] = m.x_mean[k], m.x_scale[k]
    return mu + sd * rng.normal(size=(n, len(names)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--artifact", help="time an existing monitor file instead of training")
    ap.add_argument("--save", help="write the trained monitor here")
    ap.add_argument("--preset", default="rich", choices=("paper", "rich"))
    ap.add_argument("--sessions", type=int, default=30)
    ap.add_argument("--rows", type=int, default=30_000, help="rows per session (1 kHz)")
    ap.add_argument("--repeat", type=int, default=20_000)
    ap.add_argument("--sk-repeat", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    result: dict[str, object] = {}
    if args.artifact:
        art = load(args.artifact)
    else:
        ds = synthetic_dataset(args.sessions, args.rows, np.random.default_rng(0))
        last = [-1.0]

        def progress(f: float, msg: str) -> None:
            if f - last[0] >= 0.05 or f == 1.0:
                last[0] = f
                print(f"\r[{'#' * int(40 * f):<40}] {100 * f:5.1f}% {msg:<60}", end="", file=sys.stderr, flush=True)

        t0 = time.perf_counter()
        art = train(ds, args.preset, TrainConfig(), created_at=datetime.now(UTC).isoformat(),
                    progress=progress).artifact
        print(file=sys.stderr)
        result["train_wall_s"] = time.perf_counter() - t0
        result["rows"] = int(ds["session"].size)
        if args.save:
            art.save(args.save)
    result["preset"] = art.features.preset
    result["training_time_s"] = art.training_time_s
    result["models"] = {m.name: {"n_inducing": int(m.Z.shape[0]), "n_subset": m.info.get("n_subset"),
                                 "fit_s": m.info.get("fit_s"), "posterior_s": m.info.get("posterior_s"),
                                 "rmse": m.metrics.get("rmse"), "nlpd": m.metrics.get("nlpd"),
                                 "coverage": m.metrics.get("coverage")} for m in art.models}

    rng = np.random.default_rng(1)
    xs = _sample_inputs(art, 1000, rng)
    pred = art.predictor()
    for x in xs[:200]:
        pred.predict(x)  # warm up
    result["stacked_predict"] = _percentiles(_time(pred.predict, xs, args.repeat))
    for S in (1, 64, 1024):
        Xb = _sample_inputs(art, S, rng)
        pred.predict_rows(Xb)

        def batch(_x: np.ndarray, Xb: np.ndarray = Xb) -> object:
            return pred.predict_rows(Xb)

        ns = _time(batch, xs, max(50, args.repeat // max(S // 8, 1)))
        result[f"batch_{S}_per_session_us"] = float(np.median(ns)) / 1e3 / S
    try:
        ref = sklearn_reference(art)
    except Exception as exc:  # the file may lack the subsets (keep_subset=False)
        result["sklearn_predict"] = f"unavailable: {exc}"
    else:
        for x in xs[:10]:
            ref.predict(x)
        result["sklearn_predict_3_models"] = _percentiles(_time(ref.predict, xs, args.sk_repeat))
        result["sklearn_subset_rows"] = int(ref.models[0].X_train_.shape[0])
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
        sp, sk = result["stacked_predict"], result.get("sklearn_predict_3_models")
        if isinstance(sk, dict) and isinstance(sp, dict):
            print(f"speed-up (p50): {sk['p50_us'] / sp['p50_us']:.0f}×")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
