"""The alarm sources' thread: telemetry conditions, the service's health, shelve expiry.

The stream hub's ring reader hands every batch of telemetry records it drains to :meth:`AlarmSources.offer`
(a non-blocking put on a bounded queue: the reader never waits for the database). This thread
evaluates them with :class:`~backend.services.alarming.conditions.ConditionMonitor` against the
limits of each record's run (its recipe snapshot, looked up once per run) and raises or clears the
condition alarms through the :class:`~backend.services.alarming.lifecycle.AlarmManager`.

Once a second it also polls the service's health and ends due shelvings
(:meth:`AlarmManager.expire_shelves`):

* ``recorder_backlog`` — the recorder's ``lag_records`` ≥ ``recorder_backlog_s`` of ticks; clears
  below half of that.
* ``disk_space_low`` — free space where the database lives below ``disk_free_min_mb``; clears above
  110 % of it.
* ``deadline_burst`` — at least ``deadline_burst_misses`` deadline misses (the worker's status block
  counter) within one poll second; clears after five seconds below half of it.

(The worker's and the supervisor's heartbeats are watched by the supervisor itself: a lost worker is
the ``worker_lost`` trip, a lost supervisor the worker's ``supervisor_lost`` trip.)
"""

from __future__ import annotations

import contextlib
import logging
import queue
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Protocol

import numpy as np
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.models import Run
from backend.services.alarming.conditions import ConditionMonitor, ConditionSettings, RunLimits, Transition
from backend.services.alarming.lifecycle import AlarmManager
from control_core.errors import ConfigError
from control_core.recipe import parse_recipe

log = logging.getLogger(__name__)

POLL_S: Final = 1.0
QUEUE_BATCHES: Final = 2000
"""Batches waiting for evaluation (the hub sends one per frame, 25 a second: 80 s of telemetry)."""
DEADLINE_CLEAR_POLLS: Final = 5


class _Stats(Protocol):
    @property
    def lag_records(self) -> int: ...


class _Status(Protocol):
    @property
    def deadline_misses(self) -> int: ...


@dataclass(frozen=True)
class HealthSettings:
    recorder_backlog_s: float = 2.0
    disk_free_min_mb: float = 500.0
    deadline_burst_misses: int = 50


class AlarmSources:
    """See the module docstring. ``start()``/``stop()`` own the thread; :meth:`offer` from any thread."""

    def __init__(self, manager: AlarmManager, sessions: sessionmaker[Session], *,
                 conditions: ConditionSettings | None = None, health: HealthSettings | None = None,
                 data_dir: Path | None = None, recorder_stats: Callable[[], _Stats | None] | None = None,
                 worker_status: Callable[[], tuple[int, _Status | None]] | None = None) -> None:
        self.manager = manager
        self.sessions = sessions
        self.monitor = ConditionMonitor(conditions)
        self.health = health or HealthSettings()
        self.data_dir = data_dir
        self.recorder_stats = recorder_stats
        self.worker_status = worker_status
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(QUEUE_BATCHES)
        self._limits: dict[int, RunLimits | None] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._misses: tuple[int, int] | None = None  # (generation, deadline_misses) at the last poll
        self._quiet_polls = 0
        self.records_evaluated = 0
        self.batches_dropped = 0
        self.last_tick: int | None = None

    # --- feeding (any thread) ---------------------------------------------------------------------
    def offer(self, records: np.ndarray) -> None:
        """Queue a batch for evaluation without waiting; a full queue drops it (counted, logged)."""
        if len(records) == 0:
            return
        try:
            self._queue.put_nowait(records)
        except queue.Full:
            self.batches_dropped += 1
            if self.batches_dropped in (1, 10, 100) or self.batches_dropped % 1000 == 0:
                log.warning("alarm sources: %d telemetry batches dropped (evaluation behind)", self.batches_dropped)

    # --- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="r2r-alarm-sources", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait(None)  # wake the thread
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait until every batch offered so far has been evaluated (tests, shutdown)."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        return self._queue.unfinished_tasks == 0

    # --- the thread ---------------------------------------------------------------------------------
    def _run(self) -> None:
        next_poll = time.monotonic()
        while not self._stop.is_set():
            try:
                batch = self._queue.get(timeout=max(0.0, next_poll - time.monotonic()))
            except queue.Empty:
                batch = None
            else:
                try:
                    if batch is not None:
                        self.evaluate(batch)
                except Exception:  # one bad batch must not end alarm evaluation
                    log.exception("alarm sources: evaluating a telemetry batch failed")
                finally:
                    self._queue.task_done()
            if time.monotonic() >= next_poll:
                next_poll = time.monotonic() + POLL_S
                try:
                    self.poll()
                except Exception:
                    log.exception("alarm sources: health poll failed")

    def evaluate(self, records: np.ndarray) -> list[Transition]:
        """Run the condition sources on ``records`` and apply what changed (on this thread)."""
        transitions = self.monitor.feed(records, self._limits_of)
        self.records_evaluated += len(records)
        self.last_tick = int(records["tick"][-1])
        for t in transitions:
            if t.raised:
                self.manager.raise_alarm(t.kind, t.message, values=t.values, run_id=t.run_id, unique=True)
            else:
                self.manager.clear_kind(t.kind)
        return transitions

    def _limits_of(self, run_id: int) -> RunLimits | None:
        if run_id not in self._limits:
            self._limits[run_id] = self._load_limits(run_id)
            while len(self._limits) > 64:
                self._limits.pop(next(iter(self._limits)))
        return self._limits[run_id]

    def _load_limits(self, run_id: int) -> RunLimits | None:
        try:
            with self.sessions() as session:
                run = session.get(Run, run_id)
                snapshot = run.recipe_snapshot if run is not None else None
        except SQLAlchemyError as exc:
            log.warning("alarm sources: no limits for run %d (%s)", run_id, exc)
            return None
        if snapshot is None:
            return None
        try:
            return RunLimits.of(parse_recipe(snapshot))
        except ConfigError as exc:
            log.warning("alarm sources: run %d's recipe snapshot is not a valid recipe (%s)", run_id, exc)
            return None

    # --- once a second ----------------------------------------------------------------------------
    def poll(self) -> None:
        self.manager.expire_shelves()
        self._poll_recorder()
        self._poll_disk()
        self._poll_deadlines()

    def _poll_recorder(self) -> None:
        stats = self.recorder_stats() if self.recorder_stats is not None else None
        if stats is None:
            return
        limit = round(self.health.recorder_backlog_s / 1e-3)
        lag = int(stats.lag_records)
        if lag >= limit:
            self.manager.raise_alarm(
                "recorder_backlog", f"Telemetry recorder is {lag / 1e3:.1f} s behind the control worker "
                f"(limit {self.health.recorder_backlog_s:g} s); samples are lost if it falls a whole ring behind",
                values={"lag_records": lag, "limit_records": limit}, unique=True)
        elif lag < limit // 2:
            self.manager.clear_kind("recorder_backlog")

    def _poll_disk(self) -> None:
        if self.data_dir is None:
            return
        try:
            free_mb = shutil.disk_usage(self.data_dir).free / 1e6
        except OSError as exc:
            log.warning("alarm sources: cannot read free disk space of %s: %s", self.data_dir, exc)
            return
        need = self.health.disk_free_min_mb
        if free_mb < need:
            self.manager.raise_alarm(
                "disk_space_low", f"Disk space low: {free_mb:.0f} MB free where the database lives "
                f"({self.data_dir}), minimum {need:g} MB", values={"free_mb": round(free_mb, 1), "min_mb": need},
                unique=True)
        elif free_mb > 1.1 * need:
            self.manager.clear_kind("disk_space_low")

    def _poll_deadlines(self) -> None:
        if self.worker_status is None:
            return
        generation, status = self.worker_status()
        if status is None:
            self._misses = None
            return
        now = (generation, int(status.deadline_misses))
        before, self._misses = self._misses, now
        if before is None or before[0] != generation:
            return
        burst, misses = self.health.deadline_burst_misses, now[1] - before[1]
        if misses >= burst:
            self._quiet_polls = 0
            self.manager.raise_alarm(
                "deadline_burst", f"Control loop missed {misses} deadlines in the last second "
                f"(limit {burst}); the line trips if they run on", values={"misses": misses, "limit": burst},
                unique=True)
        elif misses < burst / 2:
            self._quiet_polls += 1
            if self._quiet_polls >= DEADLINE_CLEAR_POLLS:
                self.manager.clear_kind("deadline_burst")
