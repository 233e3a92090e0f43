"""The line, backed by the supervised control worker (``LineService`` of ``backend.services.line``).

Commands become worker commands (``START``/``STOP``/``ESTOP``/``RESET``/``SETPOINT``/``INJECT_FAULT``, and
the winder's ``THREAD``/``JOG``/``ROLL_CHANGE``: ``backend.services.line_winder``)
and wait for the worker's acknowledgement; a refusal is an ``InterlockError`` (409) with the worker's
reason and changes nothing — a refused start deletes the run row it had created and gives the recipe
version back its previous ``used`` flag.

Run bookkeeping follows the worker's status, as the supervisor reports its changes (on the
supervisor's dispatcher thread, never a request thread):

* running → idle: the run ends ``completed`` (the profile ran out) or ``stopped`` (a stop command);
* → tripped: the run ends ``tripped`` with the first-out cause; an alarm of a stable kind per cause
  (``backend.services.alarming.catalog``) is raised with the worker's cause text, the values at the
  trip tick and the monitor's evidence (``alarming.evidence``);
* worker lost: the line is ``tripped`` (a supervisor-level latch), alarm ``worker_lost``, the run ends
  ``aborted``; its telemetry up to the death is kept (the recorder drains the dead worker's ring).

Each ended run gets summary metrics computed from its recorded data (``history.summarize_run``) and its
``production`` block from the worker's counters (``backend.services.production``).
Every line state change is published as a ``state`` event, every run start and end as a ``run``
event (``backend.services.line_events``); alarms go through the alarm manager, which publishes them.
``reset`` clears a latched trip once every alarm raised for it is acknowledged: it sends ``RESET`` to
the worker, or, after a lost worker, starts a fresh one.

Monitor model and nominal model at start (``model_for``, ``nominal_for``, given by the app): the model
for the recipe (its ``monitor.model``, else the registry's active one; file verified) is sent as
``LOAD_MODEL`` when the worker has another one loaded, before ``START``; the run records its id
(``model_id``). The machine settings' nominal model, if one was adopted, goes in the START payload as
``"nominal"``. An engineering job may :meth:`reserve` the idle line; starts are refused until it ends.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.base import utcnow
from backend.db.models import DEFAULT_LINE_ID, Alarm, RecipeVersion, Run
from backend.services import history, production, runs
from backend.services.alarming import AlarmManager
from backend.services.alarming.catalog import trip_alarm_kind
from backend.services.alarming.evidence import trip_evidence
from backend.services.events import EventBus
from backend.services.line import (
    LineSnapshot,
    LineStateName,
    ResolvedRecipe,
    Setpoint,
    TripInfo,
    WorkerHealth,
)
from backend.services.line_events import run_event_data, state_cause, state_event_data
from backend.services.line_models import ModelChoice, ensure_loaded, loaded_model_id
from backend.services.line_winder import WinderLineCommands
from backend.services.recorder import Recorder
from backend.services.supervisor import StatusChanged, Supervisor, SupervisorEvent, WorkerLost, WorkerUnavailableError
from control_core.errors import InterlockError
from control_core.plant.faults import FaultKind
from control_core.recipe import Recipe
from control_core.runtime.shm import CommandKind, StatusSnapshot
from control_core.runtime.telemetry import LineState

log = logging.getLogger(__name__)

STATE_NAMES: Final[dict[LineState, LineStateName]] = {
    LineState.IDLE: "idle", LineState.STARTING: "starting", LineState.RUNNING: "running",
    LineState.STOPPING: "stopping", LineState.TRIPPED: "tripped", LineState.FAULTED_WORKER: "tripped"}
_RUN_STATES: Final = (LineState.STARTING, LineState.RUNNING, LineState.STOPPING)
_TRIP_STATES: Final = (LineState.TRIPPED, LineState.FAULTED_WORKER)

TRIP_VALUES: Final = ("t_s", "tension_meas_n", "tension_ref_n", "tension_est_n", "omega_u_rad_s", "omega_r_rad_s",
                      "line_speed_ref_m_s", "radius_u_m", "radius_r_m")
"""The signals at the trip tick a trip alarm's ``values`` carry (beside the monitor ``evidence``)."""
START_TIMEOUT_S: Final = 2.0
FLUSH_TIMEOUT_S: Final = 3.0


def trip_kind(snap: StatusSnapshot) -> str:
    """The stable alarm kind of a worker trip: the worker's own ``fault_kind`` (the isolated fault
    kind, or the runtime cause; ``control_core.runtime.tick.trip_kind``)."""
    return trip_alarm_kind(snap.fault_kind)


@dataclass(frozen=True)
class ActiveRun:
    run_id: int
    recipe: str
    version: int
    seen_running: bool = False


@dataclass(frozen=True)
class LatchedTrip:
    info: TripInfo
    alarm_ids: tuple[int, ...]
    worker_lost: bool = False


class WorkerLineService(WinderLineCommands):
    """``LineService`` on a :class:`Supervisor` and a :class:`Recorder` (see the module docstring)."""

    def __init__(self, sessions: sessionmaker[Session], supervisor: Supervisor, recorder: Recorder, *,
                 plant: Literal["sim", "quanser"], line_id: str = DEFAULT_LINE_ID,
                 model_for: Callable[[Recipe | None], ModelChoice | None] | None = None,
                 nominal_for: Callable[[], dict[str, Any] | None] | None = None, alarms: AlarmManager | None = None,
                 events: EventBus | None = None) -> None:
        self.sessions = sessions
        self.line_id = line_id
        self.supervisor = supervisor
        self.recorder = recorder
        self.plant = plant
        self.model_for = model_for
        self.nominal_for = nominal_for
        self._reserved: str | None = None
        self.events = events if events is not None else (alarms.events if alarms is not None else EventBus())
        self.alarms = alarms if alarms is not None else AlarmManager(sessions, self.events)
        self._announced: str | None = None  # the line state the last state event said
        self._cause: str | None = None  # the command whose effect the next state event reports
        self._lock = threading.RLock()  # commands and event handling; state() reads without it
        self._active: ActiveRun | None = None
        self._trip: LatchedTrip | None = None
        self._setpoints: dict[str, float] = {}
        self._seen: tuple[int, LineState] | None = None  # (generation, state) last handled
        self._deferred: list[tuple[str, Callable[[], None]]] = []  # writes the database refused, to retry
        self._deferred_lock = threading.Lock()
        supervisor.subscribe(self._on_event)
        recorder.on_alarm = self._recorder_alarm
        recorder.on_clear = self._recorder_clear

    # --- reading ----------------------------------------------------------------------------------
    def worker_health(self) -> WorkerHealth:
        sup, snap = self.supervisor, self.supervisor.status()
        if snap is None:
            lost = sup.lost
            detail = f"control worker lost (pid {lost.pid}: {lost.reason})" if lost else "control worker not running"
            return WorkerHealth(alive=False, pid=lost.pid if lost else None, detail=detail,
                                generation=sup.generation)
        return WorkerHealth(alive=True, pid=snap.worker_pid, tick=snap.tick,
                            lateness_us_p99=round(snap.lateness_p99_us, 1),
                            compute_us_p99=round(snap.compute_p99_us, 1), deadline_misses=snap.deadline_misses,
                            generation=sup.generation, realtime=snap.realtime or None)

    def state(self) -> LineSnapshot:
        snap, trip, active = self.supervisor.status(), self._trip, self._active
        worker = self.worker_health()
        if trip is not None or snap is None:
            name: LineStateName = "tripped" if trip is not None or self.supervisor.lost else "idle"
        elif active is not None and not active.seen_running and snap.state is LineState.IDLE:
            name = "starting"  # START acknowledged; the next status snapshot will say running
        else:
            name = STATE_NAMES.get(snap.state, "tripped")
        detail = None if snap is not None else worker.detail
        if trip is None and snap is not None and snap.state in _TRIP_STATES:
            detail = "trip being recorded"
        if detail is None and name == "idle" and self._reserved is not None:
            detail = f"reserved: {self._reserved}"
        recipe = (active.recipe, active.version) if active else (None, None)
        return LineSnapshot(state=name, run_id=active.run_id if active else None, plant=self.plant, worker=worker,
                            recipe=recipe[0], recipe_version=recipe[1],
                            trip_cause=trip.info.kind if trip else None, trip=trip.info if trip else None,
                            setpoints=dict(self._setpoints) if active else {}, detail=detail,
                            model_id=loaded_model_id(snap))

    # --- commands ---------------------------------------------------------------------------------
    def _send(self, what: str, kind: CommandKind, payload: dict[str, Any] | None = None,
              timeout_s: float = 2.0) -> str:
        try:
            result = self.supervisor.command(kind, payload, timeout_s)
        except WorkerUnavailableError as exc:
            raise InterlockError(f"{what} refused: {exc}") from exc
        except TimeoutError as exc:
            raise InterlockError(f"{what} refused: {exc}") from exc
        if not result.ok:  # the worker says "<command> refused: <reason>"; keep the reason
            raise InterlockError(f"{what} refused: {result.message.split(' refused: ', 1)[-1]}")
        return result.message

    def _require_worker_state(self, what: str, allowed: tuple[LineState, ...]) -> StatusSnapshot:
        if self._trip is not None:
            raise InterlockError(f"{what} refused: the line is tripped ({self._trip.info.kind}) — "
                                 "acknowledge its alarms and reset first")
        snap = self.supervisor.status()
        if snap is None:
            raise InterlockError(f"{what} refused: {self.worker_health().detail}")
        if snap.state not in allowed:
            raise InterlockError(f"{what} refused: the line is {STATE_NAMES.get(snap.state, 'tripped')}")
        return snap

    def start(self, recipe: ResolvedRecipe, started_by: str) -> int:
        what = f"start of {recipe.name} v{recipe.version}"
        with self._lock:
            self._require_worker_state(what, (LineState.IDLE,))
            if self._active is not None:
                raise InterlockError(f"{what} refused: run {self._active.run_id} is still being closed")
            if self._reserved is not None:
                raise InterlockError(f"{what} refused: the line is reserved ({self._reserved})")
            model = self.model_for(recipe.recipe) if self.model_for is not None else None  # ConflictError: 409
            if model is not None:
                ensure_loaded(self.supervisor, self._send, what, *model)
            with self.sessions() as session:
                version = session.get(RecipeVersion, recipe.version_id)
                was_used = bool(version.used) if version is not None else False
                run = runs.create_run(session, recipe, started_by=started_by, plant=self.plant,
                                      model_id=model[0] if model is not None else None, line_id=self.line_id)
                run_id = run.id
            payload: dict[str, Any] = {"recipe": recipe.recipe.model_dump(mode="json"), "run_id": run_id,
                                       "version": recipe.version}
            nominal = self.nominal_for() if self.nominal_for is not None else None
            if nominal is not None:
                payload["nominal"] = nominal
            try:
                self._send(what, CommandKind.START, payload, START_TIMEOUT_S)
            except InterlockError:
                self._undo_start(run_id, recipe.version_id, was_used)
                raise
            self._active = ActiveRun(run_id, recipe.name, recipe.version)
            first = recipe.recipe.profile[0]
            self._setpoints = {"tension_n": first.tension_n, "line_speed_m_s": first.line_speed_m_s}
            self._cause = "start"
            self._publish_run(run_id, "started")
            self._announce(f"start of {recipe.name} v{recipe.version} by {started_by} (run {run_id})")
            return run_id

    def _undo_start(self, run_id: int, version_id: int, was_used: bool) -> None:
        """A refused start changes nothing: remove the run row, restore the version's ``used`` flag."""
        with self.sessions() as session:
            run = session.get(Run, run_id)
            if run is not None:
                session.delete(run)
            version = session.get(RecipeVersion, version_id)
            if version is not None and not was_used:
                version.used = False
            session.commit()

    # --- the monitor model and the engineering-job interlock -------------------------------------
    def load_model(self, model_id: int, path: Path) -> bool:
        what = f"loading model {model_id}"
        with self._lock:
            if self.supervisor.status() is None and self._trip is None:
                return False  # no worker: the next start loads it
            self._require_worker_state(what, (LineState.IDLE,))
            if self._active is not None:
                raise InterlockError(f"{what} refused: run {self._active.run_id} is still being closed")
            ensure_loaded(self.supervisor, self._send, what, model_id, path)
            return True

    def sync_model(self) -> None:
        """Load the model a recipe without ``monitor.model`` would get (at service start), so that
        ``GET /line`` names it; a problem is logged, the next start reports it."""
        try:
            model = self.model_for(None) if self.model_for is not None else None
            if model is not None:
                self.load_model(*model)
        except Exception as exc:  # an unusable active model: the next start refuses with the reason
            log.warning("monitor model not loaded at start-up: %s", exc)

    def reserve(self, what: str, reason: str) -> None:
        with self._lock:
            if self._reserved is not None:
                raise InterlockError(f"{what} refused: the line is reserved ({self._reserved})")
            if self._trip is not None:
                raise InterlockError(f"{what} refused: the line is tripped ({self._trip.info.kind})")
            if self._active is not None:
                raise InterlockError(f"{what} refused: the line is running (run {self._active.run_id})")
            snap = self.supervisor.status()
            if snap is not None and snap.state is not LineState.IDLE:
                raise InterlockError(f"{what} refused: the line is {STATE_NAMES.get(snap.state, 'tripped')}")
            self._reserved = reason

    def release(self) -> None:
        with self._lock:
            self._reserved = None

    def estop(self) -> None:
        """Always accepted: with no worker running no drive is powered, so the line is already stopped."""
        with self._lock:
            if self.supervisor.status() is None:
                return
            self._send("e-stop", CommandKind.ESTOP)

    def set_setpoint(self, setpoint: Setpoint) -> None:
        with self._lock:
            self._require_worker_state("setpoint change", (LineState.RUNNING,))
            payload = {k: v for k, v in (("tension_n", setpoint.tension_n),
                                         ("line_speed_m_s", setpoint.line_speed_m_s)) if v is not None}
            self._send("setpoint change", CommandKind.SETPOINT, payload)
            self._setpoints.update(payload)

    def inject_fault(self, kind: FaultKind) -> None:
        what = f"fault injection ({kind.value})"
        if self.plant != "sim":
            raise InterlockError(f"{what} refused: only possible on the simulated plant, this line runs "
                                 f"--plant {self.plant}")
        with self._lock:
            self._require_worker_state(what, (*_RUN_STATES, LineState.IDLE))
            self._send(what, CommandKind.INJECT_FAULT, {"kind": kind.value})

    def reset(self) -> None:
        with self._lock:
            snap, trip = self.supervisor.status(), self._trip
            if trip is None:
                if snap is not None and snap.state in _TRIP_STATES:
                    raise InterlockError("reset refused: the trip is still being recorded; try again")
                now = STATE_NAMES.get(snap.state, "idle") if snap is not None else "idle"
                raise InterlockError(f"reset refused: the line is {now}, not tripped")
            with self.sessions() as session:
                pending = session.scalars(select(Alarm).where(Alarm.id.in_(trip.alarm_ids),
                                                              Alarm.acknowledged.is_(False))).all()
                if pending:
                    names = ", ".join(f"{a.id} ({a.kind})" for a in pending)
                    raise InterlockError(f"reset refused: acknowledge alarm{'s' if len(pending) > 1 else ''} "
                                         f"{names} first")
            if trip.worker_lost:
                self.supervisor.restart()  # WorkerStartError is an InterlockError: 409 with the reason
            else:
                self._send("reset", CommandKind.RESET)
            for alarm_id in trip.alarm_ids:
                self.alarms.clear(alarm_id)
            self._trip = None
            self._seen = None
            self._cause = "reset"
            if trip.worker_lost:  # a fresh worker is idle already; a reset one says so in its next status
                self._announce("a new control worker was started")

    # --- events from the supervisor (dispatcher thread) -------------------------------------------
    def _on_event(self, event: SupervisorEvent) -> None:
        if isinstance(event, WorkerLost):
            self._on_worker_lost(event)
        elif isinstance(event, StatusChanged):
            self._on_status(event.generation, event.snapshot)

    def _on_status(self, generation: int, snap: StatusSnapshot) -> None:
        ended: tuple[int, str] | None = None
        idle_run: int | None = None
        with self._lock:
            previous = self._seen
            self._seen = (generation, snap.state)
            active = self._active
            if active is not None and snap.state in _RUN_STATES and not active.seen_running:
                self._active = active = dataclasses.replace(active, seen_running=True)
            if snap.state in _TRIP_STATES:
                if previous is not None and previous[0] == generation and previous[1] in _TRIP_STATES:
                    return
                if self._trip is not None and not self._trip.worker_lost:
                    return  # already latched: nothing new
                ended = self._latch_worker_trip(snap)
            elif snap.state is LineState.IDLE and active is not None and active.seen_running:
                state = "completed" if snap.cause_text == "completed" else "stopped"
                self._active = None
                run_id = idle_run = active.run_id

                def end() -> None:
                    with self.sessions() as session:
                        self._end_run(session, run_id, state)

                self._write_or_defer(f"the end of run {run_id} ({state})", end)
            self._announce(snap.cause_text or None, run_id=ended[0] if ended else idle_run)
        if idle_run is not None:
            ended_run = idle_run
            self._write_or_defer(f"the summary of run {ended_run}", lambda: self._summarize(ended_run))
        if ended is not None:
            self._summarize(ended[0])

    def _write_or_defer(self, what: str, write: Callable[[], None]) -> None:
        """Run a database write of the line's bookkeeping (a run's end, an alarm); when the database
        refuses it (disk full, read-only, locked) keep it and retry after the recorder's next successful
        write, so a full disk never loses a run's end or an alarm. ``write`` must be idempotent."""
        try:
            write()
        except SQLAlchemyError as exc:
            log.error("database write failed (%s): %s kept, retried when the database takes writes again",
                      str(exc).splitlines()[0][:200], what)
            with self._deferred_lock:
                self._deferred.append((what, write))

    def _retry_deferred(self) -> None:
        with self._deferred_lock:
            pending, self._deferred = self._deferred, []
        for what, write in pending:
            self._write_or_defer(what, write)

    def _latch_worker_trip(self, snap: StatusSnapshot) -> tuple[int, str] | None:
        self.recorder.flush(FLUSH_TIMEOUT_S)  # so the trip tick's record is read
        kind = trip_kind(snap)
        cause = snap.cause_text or f"Line tripped (first-out code {snap.first_out_code})"
        info = TripInfo(kind=kind, cause=cause, at=utcnow(), code=snap.first_out_code)
        active, self._active = self._active, None
        record = self.recorder.trip_record()
        run_id = active.run_id if active else None
        values: dict[str, Any] = {"first_out_code": snap.first_out_code}
        if record is not None:
            values |= {"tick": record.tick, **{k: round(record.values[k], 6) for k in TRIP_VALUES}}
            with self.sessions() as session:
                extent = history.extent(session, run_id) if run_id is not None else None
            values["evidence"] = trip_evidence(record.values, tick=record.tick, run_id=run_id,
                                               origin_tick=extent.origin_tick if extent else None,
                                               code=snap.first_out_code)
        alarm = self.alarms.raise_alarm(kind, cause, values=values, run_id=run_id)
        if alarm is None:  # only condition alarms are ever skipped
            raise RuntimeError(f"the {kind} trip alarm was not raised")
        with self.sessions() as session:
            if active is not None:
                self._end_run(session, active.run_id, "tripped", trip_cause=kind,
                              detail={"code": snap.first_out_code, "cause": cause, "values": values,
                                      "alarm_id": alarm.id})
        self._trip = LatchedTrip(info, (alarm.id,))
        log.warning("line tripped: %s (%s)%s", cause, kind, f", run {active.run_id}" if active else "")
        return (active.run_id, "tripped") if active else None

    def _on_worker_lost(self, event: WorkerLost) -> None:
        self.recorder.flush(FLUSH_TIMEOUT_S)  # the recorder drains the dead worker's ring first
        with self._lock:
            active, self._active = self._active, None
            pid = event.pid if event.pid is not None else "?"
            run_part = f", run {active.run_id} aborted" if active else ""
            message = f"Control worker lost (pid {pid}): line stopped{run_part}"
            if event.during_start:
                message = "Control worker could not be started: line stopped"
            values: dict[str, Any] = {"pid": event.pid, "reason": event.reason, "exit_code": event.exit_code,
                                      "generation": event.generation,
                                      "removed_segments": list(event.removed_segments)}
            alarm = self.alarms.raise_alarm("worker_lost", f"{message} ({event.reason})", values=values,
                                            run_id=active.run_id if active else None)
            if alarm is None:
                raise RuntimeError("the worker_lost alarm was not raised")
            with self.sessions() as session:
                if active is not None:
                    self._end_run(session, active.run_id, "aborted", trip_cause="worker_lost",
                                  detail={"code": None, "cause": message, "values": values, "alarm_id": alarm.id})
            previous = self._trip
            info = previous.info if previous is not None else TripInfo(kind="worker_lost", cause=message, at=event.at)
            ids = (previous.alarm_ids if previous is not None else ()) + (alarm.id,)
            self._trip = LatchedTrip(info, ids, worker_lost=True)
            self._seen = None
            self._announce(event.reason, run_id=active.run_id if active else None)
        if active is not None:
            self._summarize(active.run_id)

    # --- runs and alarms --------------------------------------------------------------------------
    @staticmethod
    def _end_run(session: Session, run_id: int, state: str, *, trip_cause: str | None = None,
                 detail: dict[str, Any] | None = None) -> None:
        run = session.get(Run, run_id)
        if run is None or run.state != "running":
            return
        run.state, run.ended_at = state, utcnow()
        if trip_cause is not None:
            run.trip_cause, run.trip_detail = trip_cause, detail
        session.commit()

    def _summarize(self, run_id: int) -> None:
        """Summary metrics from the recorded data (after the recorder has written what it read)."""
        self.recorder.flush(FLUSH_TIMEOUT_S)
        with self.sessions() as session:
            run = session.get(Run, run_id)
            if run is None:
                return
            summary = history.summarize_run(session, run_id)
            summary["end"] = run.state
            summary["trip_cause"] = run.trip_cause
            if run.ended_at is not None and run.started_at is not None:
                summary["wall_duration_s"] = round((run.ended_at - run.started_at).total_seconds(), 3)
            run.summary = summary
            counters = self.recorder.winder.production(run_id, production.grams_per_m(run.recipe_snapshot))
            if counters is not None:
                production.record_run(session, run, counters)  # summary.production and the rolls, one commit
            run.results = production.measure(session, run)  # per-segment results; production from the counter
            session.commit()
        self._publish_run(run_id, "ended")

    def _publish_run(self, run_id: int, action: str) -> None:
        with self.sessions() as session:
            run = session.get(Run, run_id)
            if run is not None:
                self.events.publish("run", run_event_data(run, action))

    def _announce(self, worker_cause: str | None = None, detail: str | None = None, *,
                  run_id: int | None = None) -> None:
        """Publish a ``state`` event if the line state, as ``GET /line`` shows it, has changed since the
        last one (under the lock). ``worker_cause`` is the worker's cause text (``completed`` or
        ``stopped`` for the end of a run); ``run_id`` the run affected when the line has none now."""
        snap, trip = self.state(), self._trip
        if snap.state == self._announced:
            return
        cause = state_cause(snap.state, command=self._cause, worker_cause=worker_cause,
                            trip_kind=trip.info.kind if trip else None)
        if cause == self._cause and snap.state != "starting":
            self._cause = None  # the command has had its effect ("start" lasts until running)
        if trip is not None and snap.state == "tripped":
            detail = detail or trip.info.cause
        previous, self._announced = self._announced, snap.state
        self.events.publish("state", state_event_data(snap, previous=previous, cause=cause, detail=detail,
                                                      run_id=run_id))

    def shutdown(self) -> None:
        """At service shutdown: a run still active is ended ``aborted`` (cause ``service_shutdown``)."""
        with self._lock:
            active, self._active = self._active, None
            if active is None:
                return
            with self.sessions() as session:
                self._end_run(session, active.run_id, "aborted", trip_cause="service_shutdown",
                              detail={"code": None, "cause": "the service was shut down during the run"})
        self._summarize(active.run_id)

    def _recorder_alarm(self, kind: str, message: str, priority: str, values: dict[str, Any]) -> None:
        """The recorder's alarms (its priority is the catalog's); lost samples are an event, raised cleared.
        An alarm the database refuses (it is full, read-only) is kept and raised when it takes writes again."""
        active = self._active
        run_id = active.run_id if active else None
        done: list[bool] = []

        def write() -> None:
            if done:
                return
            self.alarms.raise_alarm(kind, message, values=values, run_id=run_id,
                                    momentary=kind == "recorder_lag", unique=kind != "recorder_lag")
            done.append(True)

        self._write_or_defer(f"alarm {kind}", write)

    def _recorder_clear(self, kind: str) -> None:
        """The recorder wrote again: the writes kept meanwhile first (an alarm raised before it is cleared),
        on a thread of their own — a run's summary waits for the recorder, whose thread calls this."""
        threading.Thread(target=self._clear_after_retry, args=(kind,), name="r2r-db-retry", daemon=True).start()

    def _clear_after_retry(self, kind: str) -> None:
        self._retry_deferred()
        self.alarms.clear_kind(kind)
