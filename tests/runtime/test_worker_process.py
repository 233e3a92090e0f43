"""The real worker process: start → run → fault → trip over shared memory; SIGKILL leaves nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from control_core.recipe import builtin_recipe
from control_core.runtime.shm import CommandChannel, CommandKind, RingReader, StatusBlock, cleanup, segment_names
from control_core.runtime.telemetry import LineState

ROOT = Path(__file__).resolve().parents[2]


def _spawn(prefix: str, *extra: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "control_core.worker", "--prefix", prefix, *extra], env=env)


def _attach(prefix: str, deadline_s: float = 30.0) -> tuple[StatusBlock, CommandChannel, RingReader]:
    names = segment_names(prefix)
    end = time.monotonic() + deadline_s
    while True:
        try:
            return (StatusBlock.attach(names.status), CommandChannel.attach(names.commands),
                    RingReader.attach(names.ring, start="latest"))
        except Exception:
            if time.monotonic() > end:
                raise
            time.sleep(0.02)


def test_worker_runs_a_recipe_and_trips_on_a_yarn_break() -> None:
    prefix = f"r2rtw{os.getpid()}"
    proc = _spawn(prefix, "--supervisor-timeout", "5")
    status, commands, ring = _attach(prefix)
    try:
        r = builtin_recipe("paper-fig8").model_dump(mode="json")
        res = commands.wait_result(commands.send(CommandKind.START, {"recipe": r, "run_id": 9}), 10)
        assert res.ok, res.message
        chunks = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            status.beat_supervisor()
            recs, skipped = ring.read_new()
            assert skipped == 0
            chunks.append(recs)
            time.sleep(0.01)
        res = commands.wait_result(commands.send(CommandKind.INJECT_FAULT, {"kind": "yarn_break"}), 10)
        assert res.ok
        end = time.monotonic() + 5.0
        while status.snapshot().state is not LineState.TRIPPED and time.monotonic() < end:
            status.beat_supervisor()
            chunks.append(ring.read_new()[0])
            time.sleep(0.01)
        snap = status.snapshot()
        assert snap.state is LineState.TRIPPED and snap.tripped
        assert snap.cause_text.startswith("Yarn break detected")
        a = np.concatenate(chunks)
        assert np.all(np.diff(a["tick"]) == 1)  # no record lost, none out of order
        assert 9 in set(a["run_id"])
        res = commands.wait_result(commands.send(CommandKind.START, {"recipe": r, "run_id": 10}), 10)
        assert not res.ok and "reset" in res.message
    finally:
        for seg in (status, commands, ring):
            seg.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    assert not any(n.startswith(prefix) for n in os.listdir("/dev/shm"))


def test_sigkilled_worker_leaves_no_segment_after_cleanup() -> None:
    prefix = f"r2rtk{os.getpid()}"
    proc = _spawn(prefix)
    status, commands, ring = _attach(prefix)
    for seg in (status, commands, ring):
        seg.close()
    proc.kill()
    proc.wait(10)
    names = segment_names(prefix)
    # the dead worker's resource tracker may unlink some of them first; cleanup takes what is left
    cleanup(names.all())
    assert not any(n.startswith(prefix) for n in os.listdir("/dev/shm"))


def test_failed_start_up_leaves_no_segment_and_names_the_problem(tmp_path: Path) -> None:
    from control_core.errors import R2RError
    from control_core.runtime.worker import Worker, build_parser

    prefix = f"r2rbad{os.getpid()}"
    missing = tmp_path / "missing.npz"
    with pytest.raises(R2RError, match="does not exist"):
        Worker(build_parser().parse_args(["--prefix", prefix, "--model", str(missing)]))
    assert not any(n.startswith(prefix) for n in os.listdir("/dev/shm"))
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--prefix", prefix, "--spin-us", "5000"])
