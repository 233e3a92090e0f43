"""The line: one interface the line endpoints call, whatever runs the plant.

The control worker (``control_core.runtime``) owns the line state; the backend only reads it and
queues commands. :class:`LineService` is that boundary; ``backend.services.line_worker`` implements it
against the supervised worker. :class:`NoWorkerLineService` is the line with no worker at all (tests,
tools): state ``idle``, and every command refused with 409 ``control worker not running``.

States (documented in docs/API.md): ``idle``, ``starting``, ``running``,
``stopping``, ``tripped`` (latched until reset), ``estopped``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

from control_core.errors import InterlockError
from control_core.plant.faults import FaultKind
from control_core.recipe import Recipe

LineStateName = Literal["idle", "starting", "running", "stopping", "tripped", "estopped"]
WORKER_NOT_RUNNING = "control worker not running"


@dataclass(frozen=True)
class ResolvedRecipe:
    """The recipe version a start command names, as stored; ``order``: the production order the run makes
    (``order_id``, ``lot_id``, ``material``, ``operator``; stored on the run when it is created)."""

    name: str
    version: int
    version_id: int
    recipe: Recipe
    order: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class WorkerHealth:
    alive: bool
    pid: int | None = None
    tick: int | None = None
    lateness_us_p99: float | None = None
    detail: str | None = None
    compute_us_p99: float | None = None
    deadline_misses: int | None = None
    generation: int | None = None
    realtime: str | None = None


@dataclass(frozen=True)
class TripInfo:
    """A latched trip: first-out ``code`` (worker codes; None for supervisor-level trips such as a
    lost worker), stable alarm ``kind``, the ``cause`` in operator words, and when it latched."""

    kind: str
    cause: str
    at: dt.datetime
    code: int | None = None


@dataclass(frozen=True)
class LineSnapshot:
    state: LineStateName
    run_id: int | None
    plant: Literal["sim", "quanser"]
    worker: WorkerHealth
    recipe: str | None = None
    recipe_version: int | None = None
    trip_cause: str | None = None
    setpoints: dict[str, float] = field(default_factory=dict)
    detail: str | None = None
    trip: TripInfo | None = None
    model_id: int | None = None
    """The registered monitor model the worker has loaded (None: none from the registry, or no worker)."""


@dataclass(frozen=True)
class Setpoint:
    tension_n: float | None = None
    line_speed_m_s: float | None = None


class LineService(Protocol):
    """What the API may ask of the line. Commands raise ``InterlockError`` (→ 409) with the reason
    when the line state forbids them, and change nothing in that case."""

    def state(self) -> LineSnapshot: ...

    def worker_health(self) -> WorkerHealth: ...

    def start(self, recipe: ResolvedRecipe, started_by: str) -> int:
        """Start a run of ``recipe``; returns the new run id."""
        ...

    def stop(self, hold: bool | None = None) -> None:
        """A controlled stop (``hold``: end with tension held, else the recipe's ``stop_mode``); on a
        stop held at standstill, release it."""
        ...

    def estop(self) -> None: ...

    def reset(self) -> None: ...

    def thread(self, direction: Literal["forward", "reverse"] = "forward") -> str:
        """Thread: crawl speed, low tension, held by repeats (dead-man); refused while a run is active
        or a trip is latched. Returns the worker's message."""
        ...

    def jog(self, speed_m_s: float, direction: Literal["forward", "reverse"] = "forward") -> str:
        """Jog at ``speed_m_s`` (reduced limits; held by repeats, dead-man), refused as thread is."""
        ...

    def roll_change(self, roll: Literal["unwinder", "rewinder"], radius_m: float) -> str:
        """A doff or a new supply roll while idle; the radius estimate restarts from ``radius_m``."""
        ...

    def set_setpoint(self, setpoint: Setpoint) -> None: ...

    def inject_fault(self, kind: FaultKind) -> None: ...

    def load_model(self, model_id: int, path: Path) -> bool:
        """Have the worker load this (verified) monitor model now; only while the line is idle (else
        InterlockError naming the state). False when no worker runs (the next start loads it)."""
        ...

    def reserve(self, what: str, reason: str) -> None:
        """Interlock the idle line for an engineering job: starts are refused with ``reason`` until
        :meth:`release`. InterlockError (``what`` refused, naming the state) unless the line is idle."""
        ...

    def release(self) -> None: ...


class NoWorkerLineService:
    """The line when no control worker is running: idle, and every command refused."""

    def __init__(self, plant: Literal["sim", "quanser"] = "sim") -> None:
        self.plant = plant
        self.reserved: str | None = None

    def worker_health(self) -> WorkerHealth:
        return WorkerHealth(alive=False, detail=WORKER_NOT_RUNNING)

    def state(self) -> LineSnapshot:
        return LineSnapshot(state="idle", run_id=None, plant=self.plant, worker=self.worker_health(),
                            detail=WORKER_NOT_RUNNING)

    def _refuse(self, what: str) -> InterlockError:
        return InterlockError(f"{what} refused: {WORKER_NOT_RUNNING}")

    def start(self, recipe: ResolvedRecipe, started_by: str) -> int:
        raise self._refuse(f"start of {recipe.name} v{recipe.version}")

    def stop(self, hold: bool | None = None) -> None:
        raise self._refuse("stop")

    def thread(self, direction: Literal["forward", "reverse"] = "forward") -> str:
        raise self._refuse("thread")

    def jog(self, speed_m_s: float, direction: Literal["forward", "reverse"] = "forward") -> str:
        raise self._refuse("jog")

    def roll_change(self, roll: Literal["unwinder", "rewinder"], radius_m: float) -> str:
        raise self._refuse("roll change")

    def estop(self) -> None:
        raise InterlockError(f"e-stop refused: {WORKER_NOT_RUNNING} (no drive is powered by this service)")

    def reset(self) -> None:
        raise self._refuse("reset")

    def set_setpoint(self, setpoint: Setpoint) -> None:
        raise self._refuse("setpoint change")

    def inject_fault(self, kind: FaultKind) -> None:
        if self.plant != "sim":
            raise InterlockError(f"fault injection ({kind.value}) is only possible on the simulated plant")
        raise self._refuse(f"fault injection ({kind.value})")

    def load_model(self, model_id: int, path: Path) -> bool:
        return False

    def reserve(self, what: str, reason: str) -> None:
        if self.reserved is not None:
            raise InterlockError(f"{what} refused: the line is reserved ({self.reserved})")
        self.reserved = reason

    def release(self) -> None:
        self.reserved = None
