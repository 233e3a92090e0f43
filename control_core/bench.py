"""``r2r bench``: what the 1 kHz loop costs, measured in one run so the numbers compare as ratios.

* ``tick_us`` — the full worker tick as the worker runs it (``LineTick.step``: the fused kernel —
  sense → set points → estimate → control → three GPR predictions with variance + detector → safety
  gate → the simulated plant → the telemetry record — and the ring write) over ``ticks`` ticks.
* ``monitor_us`` — the stacked predictor kernel alone (mean + variance of all three models) on the
  feature vectors of that run; ``sklearn_monitor_us`` — scikit-learn's ``predict(return_std=True)``
  for the same three models (conditioned on their training subsets: same cost class).
* ``realtime_factor`` — simulated seconds per wall second of the headless tick loop.
* ``lateness_us`` / ``deadline_misses`` — the worker's real-time loop (``runtime.realtime`` set-up,
  the rate keeper at 1 kHz, the full tick with the monitor) for ``realtime_s``, split into
  ``late_wake_misses`` (woken more than a period late) and ``long_tick_misses`` (a tick that took
  longer than a period); ``canary_deadline_misses`` / ``misses_during_canary_stall`` — an empty
  pacing loop on the other CPU and how many of our misses overlap one of its own (a stall of the
  machine); ``cpu_steal_ms`` — what the hypervisor reports it took from this VM (``/proc/stat``).
* ``dataset_s`` / ``train_s`` — generating the 900k-sample healthy dataset and training (``--train``).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control_core.monitor.artifact import MonitorArtifact
from control_core.monitor.predictor import WORK_SIZE, predict_into
from control_core.recipe import builtin_recipe
from control_core.runtime.pacing import RateKeeper, TimingStats
from control_core.runtime.plants import sim_plant_factory
from control_core.runtime.realtime import Canary, coincident, cpu_steal_ms, realtime_section
from control_core.runtime.shm import TelemetryRing
from control_core.runtime.tick import LineTick


def _pct(x: np.ndarray) -> dict[str, float]:
    return {"p50": round(float(np.percentile(x, 50)), 2), "p99": round(float(np.percentile(x, 99)), 2),
            "max": round(float(np.max(x)), 2)}


def _fig9_loop(tick: LineTick) -> None:
    """Restart paper-fig9 whenever it ends so the benchmark runs through every phase of the profile."""
    if tick.state.name == "IDLE":
        tick.start({"recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": tick.run_id + 1,
                    "seed": tick.run_id + 1})


def bench(artifact: MonitorArtifact | None, *, ticks: int = 100_000, monitor_calls: int = 20_000,
          sklearn_calls: int = 500, realtime_s: float = 10.0, train: bool = False,
          progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
    report = progress or (lambda f, m: None)
    out: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                       "processor": _cpu_model()}}
    predictor = artifact.predictor() if artifact is not None else None
    name = f"r2rbench{os.getpid()}"
    ring = TelemetryRing.create(name, 4096)
    try:
        tick = LineTick(sim_plant_factory, predictor=predictor, publish=ring.write)
        features: list[np.ndarray] = []
        times = np.empty(ticks)
        _fig9_loop(tick)
        wall0 = time.perf_counter()
        x = tick.S["mon"]["x"]
        n_in = predictor.n_inputs if predictor is not None else 0
        for k in range(ticks):
            if k % 1000 == 0:
                _fig9_loop(tick)
                x = tick.S["mon"]["x"]
            t0 = time.perf_counter_ns()
            tick.step()
            times[k] = time.perf_counter_ns() - t0
            if predictor is not None and k % 5 == 0 and len(features) < monitor_calls:
                features.append(x[0, :n_in].copy())
            if k % 10_000 == 0:
                report(0.5 * k / ticks, "full tick")
        wall = time.perf_counter() - wall0
    finally:
        ring.close()
    out["ticks"] = ticks
    out["tick_us"] = _pct(times / 1e3)
    out["realtime_factor"] = round(ticks * tick.cfg.dt_s / wall, 2)
    out["monitor"] = {"preset": artifact.features.preset if artifact else None,
                      "inducing_points": [int(m.folded.G.shape[0]) for m in artifact.models] if artifact else None}
    if predictor is not None and artifact is not None:
        X = np.array(features)
        buf, lay = predictor.buffer(), predictor.layout[0]
        work, mean, var = np.zeros(WORK_SIZE), np.zeros(3), np.zeros(3)
        predict_into(buf, lay, X[0], work, mean, var)
        mt = np.empty(len(X))
        for i, xi in enumerate(X):
            t0 = time.perf_counter_ns()
            predict_into(buf, lay, xi, work, mean, var)
            mt[i] = time.perf_counter_ns() - t0
        out["monitor_us"] = _pct(mt / 1e3)
        report(0.6, "scikit-learn predict(return_std=True)")
        from control_core.monitor.train import sklearn_reference

        ref = sklearn_reference(artifact)
        st = np.empty(min(sklearn_calls, len(X)))
        for i in range(len(st)):
            t0 = time.perf_counter_ns()
            ref.predict(X[i])
            st[i] = time.perf_counter_ns() - t0
        out["sklearn_monitor_us"] = _pct(st / 1e3)
        out["monitor_speedup_p50"] = round(out["sklearn_monitor_us"]["p50"] / out["monitor_us"]["p50"], 1)
    report(0.7, "real-time pacing")
    out.update(pacing_run(realtime_s, predictor))
    if train:
        out.update(_train_timing(report))
    report(1.0, "done")
    return out


def pacing_run(seconds: float, predictor: Any, *, fifo: bool = True) -> dict[str, Any]:
    """The worker's real-time loop at 1 kHz (same set-up and tick) on the simulator, into a ring.

    With two or more CPUs it runs pinned to the first while a :class:`Canary` paces an empty loop on the second:
    a miss of ours that overlaps a miss of the canary's is a stall of the whole machine. ``fifo=False``
    declines SCHED_FIFO (the worker's ``--no-fifo``).
    """
    name = f"r2rpace{os.getpid()}"
    ring = TelemetryRing.create(name, 4096)
    allowed = sorted(os.sched_getaffinity(0))
    two = len(allowed) >= 2  # the loop on the first CPU this process may use, the canary on the second
    try:
        tick = LineTick(sim_plant_factory, predictor=predictor, publish=ring.write)
        canary = Canary(seconds + 0.5, allowed[1]) if two else None
        with realtime_section(fifo=fifo, cpu=allowed[0] if two else None) as setup:
            keeper = RateKeeper(1e-3, stats=TimingStats())
            late = np.empty(int(seconds * 1000))
            compute = np.empty(len(late))
            ours: list[tuple[int, int]] = []
            steal0 = cpu_steal_ms()
            for k in range(len(late)):
                if k % 1000 == 0:
                    _fig9_loop(tick)
                before, misses = keeper.wake_ns, keeper.deadline_misses
                late[k] = keeper.wait() * 1e6
                compute[k] = keeper.last_compute_s * 1e6
                if keeper.deadline_misses != misses:
                    ours.append((before, keeper.wake_ns))
                tick.step()
            steal = cpu_steal_ms() - steal0
        theirs = canary.stalls(seconds + 30.0) if canary is not None else []
    finally:
        ring.close()
    out: dict[str, Any] = {
        "lateness_us": _pct(late), "deadline_misses": int(keeper.deadline_misses),
        "max_consecutive_misses": int(keeper.max_consecutive_misses), "realtime_s": seconds,
        "cpu_steal_ms": round(steal, 1), "realtime_setup": setup,
        # a miss is a wake-up more than a period late, or a tick (plus loop) that took longer than one
        "late_wake_misses": int(np.count_nonzero(late > 1000.0)),
        "long_tick_misses": int(np.count_nonzero(compute > 1000.0))}
    if canary is not None:
        out["canary_deadline_misses"] = len(theirs)
        out["misses_during_canary_stall"] = coincident(ours, theirs)
    return out


def _train_timing(report: Callable[[float, str], None]) -> dict[str, Any]:
    import datetime as dt

    from control_core.batch import healthy_dataset
    from control_core.monitor.train import train

    t0 = time.perf_counter()
    ds = healthy_dataset(30, 30.0, seed=0, mismatch=0.1)
    t1 = time.perf_counter()
    train(ds, "rich", created_at=dt.datetime.now(dt.UTC).isoformat(), progress=lambda f, m: report(0.8 + 0.2 * f, m))
    t2 = time.perf_counter()
    return {"dataset_s": round(t1 - t0, 2), "dataset_rows": len(ds["t_s"]), "train_s": round(t2 - t1, 2)}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()
