"""The real worker process on the virtual rig (``--plant quanser --sdk virtual``): what it reports, a
commissioning test over the command channel, and what the card does once the worker is killed."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from test_worker_process import _attach, _spawn

from control_core.plant import safety
from control_core.plant.quanser import mirrored_outputs
from control_core.plant.quanser.commissioning import JogResult
from control_core.recipe import builtin_recipe
from control_core.runtime.shm import CommandKind, cleanup, segment_names
from control_core.runtime.telemetry import LineState
from control_core.runtime.trips import RuntimeCause


def _wait(what: str, fn, deadline_s: float, beat=None):  # type: ignore[no-untyped-def]
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if beat is not None:
            beat()
        value = fn()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"{what}: not within {deadline_s} s")


def test_killing_the_worker_lets_the_card_watchdog_drop_the_drive_enables(tmp_path: Path) -> None:
    prefix = f"r2rvr{os.getpid()}"
    card_file = tmp_path / "card.npy"
    # the card watchdog at its longest (1 s): this loop runs unprivileged on a shared machine, where a stall of
    # the default 0.1 s is possible and would trip the line (tests/control_core/runtime/test_safety_io.py)
    proc = _spawn(prefix, "--plant", "quanser", "--sdk", "virtual", "--supervisor-timeout", "5", "--no-fifo",
                  "--quanser-config", json.dumps({"watchdog_timeout_s": 1.0}),
                  "--virtual-rig", json.dumps({"state_path": str(card_file)}))
    status, commands, ring = _attach(prefix)
    killed = False
    try:
        snap = _wait("the worker ready", lambda: (x := status.snapshot()).worker_pid == proc.pid and x, 60)
        assert "virtual card" in snap.plant_detail and snap.plant_detail.startswith("qpid_e #0")
        assert snap.io_present == safety.ALL_BITS
        assert safety.safety_summary(snap.io_present, snap.io_state) == {
            "estop_input": "closed", "drives_enabled": False, "missing": []}
        # a commissioning test over the command channel: acknowledged with its result when it is done
        res = commands.wait_result(commands.send(CommandKind.COMMISSION, {
            "test": "jog", "axis": "rewinder", "torque_n_m": 0.05, "pulse_s": 0.1, "coast_s": 0.3}), 15)
        assert res.ok, res.message
        jog = JogResult.from_json(json.loads(res.message))
        assert jog.axis == "rewinder" and jog.moved_counts > 20
        res = commands.wait_result(commands.send(CommandKind.START, {
            "recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": 3}), 15)
        assert res.ok, res.message

        def enabled() -> bool:
            seen = mirrored_outputs(card_file)
            return not seen["expired"] and seen["digital"].get(8) == 1 and seen["digital"].get(9) == 1

        _wait("the drives enabled while running", enabled, 10, status.beat_supervisor)
        assert status.snapshot().state is LineState.RUNNING
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        killed = True
        seen = _wait("the card watchdog expired", lambda: (s := mirrored_outputs(card_file))["expired"] and s, 5)
        # what the adapter configured at open, and what the card therefore drives now: enables off, lamp on
        assert seen["expiration"] == {8: 0, 9: 0, 10: 1, 11: 0}
        assert seen["digital"] == {8: 0, 9: 0, 10: 1, 11: 0}
    finally:
        for seg in (status, commands, ring):
            seg.close()
        if not killed:
            proc.send_signal(signal.SIGTERM)
            proc.wait(20)
        cleanup(segment_names(prefix).all())


def test_a_worker_stalled_past_the_card_watchdog_trips_the_line_and_stays_up(tmp_path: Path) -> None:
    prefix = f"r2rvs{os.getpid()}"
    proc = _spawn(prefix, "--plant", "quanser", "--sdk", "virtual", "--supervisor-timeout", "5", "--no-fifo",
                  "--quanser-config", json.dumps({"watchdog_timeout_s": 1.0}))  # as above: only our stall trips
    status, commands, ring = _attach(prefix)
    try:
        _wait("the worker ready", lambda: status.snapshot().worker_pid == proc.pid, 60)
        res = commands.wait_result(commands.send(CommandKind.START, {
            "recipe": builtin_recipe("paper-fig9").model_dump(mode="json"), "run_id": 4}), 15)
        assert res.ok, res.message
        _wait("the line running", lambda: status.snapshot().state is LineState.RUNNING, 10, status.beat_supervisor)
        os.kill(proc.pid, signal.SIGSTOP)  # a stall of 1.5 s, half as long again as the card watchdog's 1 s
        time.sleep(1.5)
        os.kill(proc.pid, signal.SIGCONT)
        snap = _wait("the line tripped", lambda: (x := status.snapshot()).tripped and x, 10, status.beat_supervisor)
        assert snap.first_out_code == int(RuntimeCause.PLANT_IO), snap.cause_text
        # the stop lands anywhere in the tick: the expiry is seen by the reload (the adapter's "the card watchdog
        # has expired") or, stopped between the reload and the write, by the card's write (HIL error -2)
        assert "watchdog has expired" in snap.cause_text, snap.cause_text
        assert proc.poll() is None  # the worker stays up, the trip latched, the outputs safe
        assert safety.safety_summary(snap.io_present, snap.io_state)["drives_enabled"] is False
        res = commands.wait_result(commands.send(CommandKind.RESET, {}), 10)
        assert res.ok, res.message
        assert status.snapshot().state is LineState.IDLE and proc.poll() is None
    finally:
        for seg in (status, commands, ring):
            seg.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(20)
        cleanup(segment_names(prefix).all())
