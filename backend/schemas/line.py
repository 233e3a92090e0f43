from __future__ import annotations

import datetime as dt
from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from backend.schemas.common import Public, Strict
from control_core import params as P
from control_core.plant.faults import FaultKind


class LineStateName(StrEnum):
    """The line's state (docs/API.md): one enum in the OpenAPI document."""

    IDLE = "idle"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    TRIPPED = "tripped"
    ESTOPPED = "estopped"


class WorkerStatus(Public):
    alive: bool
    pid: int | None
    tick: int | None
    lateness_us_p99: float | None
    detail: str | None = None
    compute_us_p99: float | None = None
    deadline_misses: int | None = None
    generation: int | None = Field(None, description="bumped at every worker (re)start")
    realtime: str | None = Field(None, description="how the worker's loop is scheduled, e.g. 'SCHED_FIFO 50, "
                                 "GC frozen', or why real-time priority was refused")


class TripStatus(Public):
    kind: str = Field(description="stable alarm kind of the first-out cause, e.g. yarn_break, worker_lost")
    cause: str = Field(description="the first-out cause in operator words")
    at: dt.datetime
    code: int | None = Field(None, description="the worker's first-out code (None: a supervisor-level trip)")


class LineStatus(Public):
    state: LineStateName
    run_id: int | None
    plant: Literal["sim", "quanser"]
    recipe: str | None
    recipe_version: int | None
    trip_cause: str | None
    setpoints: dict[str, float]
    worker: WorkerStatus
    detail: str | None
    trip: TripStatus | None = None
    model_id: int | None = Field(None, description="the monitor model the worker has loaded (GET /api/v1/models/{id})")


ORDER_TEXT = r"^[^\x00-\x1f\x7f]+$"
"""Order fields: printable text (no control characters)."""


class OrderFields(Strict):
    """The production order a run makes (ISA-95 flavoured; all optional), stored on the run and filterable
    (``GET /runs?order_id=…&lot_id=…``)."""

    order_id: str | None = Field(None, min_length=1, max_length=64, pattern=ORDER_TEXT,
                                 description="the MES production (work) order")
    lot_id: str | None = Field(None, min_length=1, max_length=64, pattern=ORDER_TEXT,
                               description="the lot / batch the produced material belongs to")
    material: str | None = Field(None, min_length=1, max_length=64, pattern=ORDER_TEXT,
                                 description="the material or article code produced")
    operator: str | None = Field(None, min_length=1, max_length=80, pattern=ORDER_TEXT,
                                 description="the operator the MES names (the run's `started_by` is the "
                                 "authenticated caller)")


class StartRequest(OrderFields):
    recipe: str = Field(min_length=1, max_length=80, description="recipe name")
    version: int | None = Field(None, ge=1, le=2**31 - 1, description="recipe version; default the latest")


class StartAccepted(Public):
    run_id: int


class SetpointRequest(Strict):
    tension_n: float | None = Field(None, ge=P.LOADCELL_MIN_N, le=P.LOADCELL_MAX_N,
                                    description="tension set point [N]; also within the recipe's limits")
    line_speed_m_s: float | None = Field(None, ge=-5.0, le=5.0, description="line speed [m/s]")

    @model_validator(mode="after")
    def _something(self) -> SetpointRequest:
        if self.tension_n is None and self.line_speed_m_s is None:
            raise ValueError("give tension_n and/or line_speed_m_s")
        return self


class FaultRequest(Strict):
    kind: FaultKind = Field(description="fault to inject on the simulated plant")


class CommandAccepted(Public):
    accepted: bool = True
    state: LineStateName = Field(description="the line state right after the command was queued")


class LineValuesOut(Public):
    """``GET /line/values``: the line's current tags in one call (``backend.services.line_values``)."""

    state: LineStateName
    run_id: int | None = Field(description="the active run (None: no run)")
    recipe: str | None = Field(description="the active run's recipe name")
    recipe_version: int | None = Field(description="the active run's recipe version")
    trip_cause: str | None = Field(description="stable kind of a latched trip (None: not tripped)")
    model_id: str | None = Field(description="the fault monitor model the worker runs")
    tension_est_n: float | None = Field(description="estimated (Kalman-filtered) tension [N]: what the tension "
                                        "loop controls")
    tension_meas_n: float | None = Field(description="measured load-cell tension [N]")
    tension_ref_n: float | None = Field(description="tension set point being tracked now [N] (ramps included)")
    line_speed_ref_m_s: float | None = Field(description="line speed set point being tracked now [m/s]")
    omega_u_rad_s: float | None = Field(description="unwinder speed [rad/s]")
    omega_r_rad_s: float | None = Field(description="rewinder speed [rad/s]")
    omega_u_ref_rad_s: float | None = Field(description="unwinder speed reference [rad/s]")
    omega_r_ref_rad_s: float | None = Field(description="rewinder speed reference [rad/s]")
    radius_u_m: float | None = Field(description="unwinder roll radius (estimate) [m]")
    radius_r_m: float | None = Field(description="rewinder roll radius (estimate) [m]")
    tau_u_n_m: float | None = Field(description="unwinder torque command [N·m]")
    tau_r_n_m: float | None = Field(description="rewinder torque command [N·m]")
    radius_r_ratio_m: float | None = Field(None, description="rewinder radius from the speed ratio, the cross-check "
                                           "of radius_r_m [m] (docs/WINDER.md)")
    wound_length_m: float | None = Field(None, description="length wound onto the rewinder since the run's start "
                                         "or the roll change [m]")
    tick: int | None = Field(description="the worker's tick of these values")
    t_s: float | None = Field(description="run time of that tick [s since the run's first recorded tick], as in "
                              "run telemetry (None: no run, or its first block not stored yet)")
    worker_t_s: float | None = Field(None, description="the worker's clock at that tick [s since the worker "
                                     "started]")
    fault_bits: int | None = Field(description="the fault monitor's bit set at that tick")
    source_timestamp: dt.datetime | None = Field(description="when the service read the tick from the worker "
                                                 "(UTC; at most 1 ms after the tick)")
    live: bool = Field(description="false when the values are not current (no worker, or older than 0.5 s)")
    age_s: float | None = Field(description="age of the values when this response was built [s]")
