"""The winder's line commands on the worker (``WorkerLineService``): thread, jog, roll change, and a
stop that can end with tension held (docs/WINDER.md).

Each is a worker command (``THREAD``, ``JOG``, ``ROLL_CHANGE``, ``STOP {"hold"}``) acknowledged by the
worker's tick; the worker refuses what the line state forbids (a run active, a trip latched, not idle
for a roll change) and the refusal is an ``InterlockError`` (409) that changed nothing. Thread and jog
are held by repeating the command within the machine's dead-man timeout; they are not runs (no run
row, run id 0 in the telemetry).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from control_core.errors import InterlockError
from control_core.runtime.shm import CommandKind
from control_core.runtime.telemetry import LineState

Direction = Literal["forward", "reverse"]
Roll = Literal["unwinder", "rewinder"]


class WinderLineCommands:
    """Mixed into ``WorkerLineService``: it provides ``_lock``, ``_send``, ``_require_worker_state``,
    ``_active`` and ``_trip``."""

    if TYPE_CHECKING:
        _lock: Any
        _active: Any
        _cause: str | None

        def _send(self, what: str, kind: CommandKind, payload: dict[str, Any] | None = None,
                  timeout_s: float = 2.0) -> str: ...

        def _require_worker_state(self, what: str, allowed: tuple[LineState, ...]) -> Any: ...

    def _no_run(self, what: str) -> None:
        if self._active is not None:
            raise InterlockError(f"{what} refused: a run is active (run {self._active.run_id})")

    def thread(self, direction: Direction = "forward") -> str:
        with self._lock:
            self._no_run("thread")
            self._require_worker_state("thread", (LineState.IDLE, LineState.RUNNING))
            return self._send("thread", CommandKind.THREAD, {"direction": direction})

    def jog(self, speed_m_s: float, direction: Direction = "forward") -> str:
        with self._lock:
            self._no_run("jog")
            self._require_worker_state("jog", (LineState.IDLE, LineState.RUNNING))
            return self._send("jog", CommandKind.JOG, {"speed_m_s": speed_m_s, "direction": direction})

    def roll_change(self, roll: Roll, radius_m: float) -> str:
        with self._lock:
            self._no_run("roll change")
            self._require_worker_state("roll change", (LineState.IDLE,))
            return self._send("roll change", CommandKind.ROLL_CHANGE, {"roll": roll, "radius_m": radius_m})

    def stop(self, hold: bool | None = None) -> None:
        with self._lock:
            self._require_worker_state("stop", (LineState.RUNNING, LineState.STOPPING))
            self._send("stop", CommandKind.STOP, {} if hold is None else {"hold": hold})
            self._cause = "stop"
