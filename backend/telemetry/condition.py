"""The condition watch: the health indicators computed in the service, off the 1 kHz loop, and the maintenance
alarms on them (docs/MONITOR.md "In the service").

A lossless consumer of the telemetry reader (every record, in order, on its own lane thread). The numbers are
``control_core.condition``'s, written once there: the records of the running line (``state`` RUNNING) go to a
:class:`~control_core.condition.monitor.ConditionMonitor` (the estimators, the roll lines, the GPR residuals'
means and the trends), its snapshot to a :class:`~control_core.condition.alarms.MaintenanceAlarms` (limit and
predicted-within-the-horizon, with their on/off delays in data time), and what that raises or clears goes
through the one alarm manager (``maintenance_<indicator>``, Low, category ``maintenance``: never a trip).

* **Feeding.** Only RUNNING records are fed: idle time would decay the roll lines' and the GPR means' memories
  with nothing to learn from. The records are buffered and fed in pieces of at least ``FEED_RECORDS`` (or
  after ``FEED_MAX_AGE_S``); the monitor gives the same result whatever the sizes. A piece never spans a gap in
  the ticks (a gap restarts the monitor's blocks). The monitor's data time must grow: a new worker (or a new
  service, resuming a saved monitor) starts its ``t_s`` and ``tick`` again, so each piece is shifted to follow
  on from the last one fed (``t_s`` one tick later, ``tick`` leaving a gap of one) — the trend per hour is then
  per hour of the worker's clock, with a service's own downtime left out.
* **Now.** After each piece fed, the snapshot (:meth:`ConditionWatch.current`: the indicators as
  ``Indicator.to_json()`` and when) is what ``GET /api/v1/condition`` answers.
* **History.** Every ``STORE_EVERY_S`` of data time the indicators with a value are stored
  (``backend.historian.condition``); samples older than its ``HISTORY_DAYS`` are pruned every hour.
* **Restart.** With a ``state_path`` the monitor's whole state (``ConditionMonitor.state()``, JSON) is saved
  with each stored sample and on every :meth:`sync` (a flush, the lane's stop), and resumed at start; the
  maintenance alarms of this line still active in the database are adopted, so they clear when their
  indicator is back to normal.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.db.base import utcnow
from backend.historian import condition as history
from backend.platform.alarm_sink import AlarmSink
from backend.telemetry.reader import Batch
from control_core import params as P
from control_core.condition.alarms import PREFIX, AlarmChanges, MaintenanceAlarm, MaintenanceAlarms
from control_core.condition.identify import RUNNING
from control_core.condition.monitor import ConditionMonitor, ConditionSettings, Indicator
from control_core.runtime.telemetry import TELEMETRY_DTYPE, concat_records

log = logging.getLogger(__name__)

FEED_RECORDS: Final = 1000
"""RUNNING records buffered before they are fed (1 s of the line)."""
FEED_MAX_AGE_S: Final = 1.0
"""Buffered records are fed at the latest this long (wall time) after the first of them came."""
STORE_EVERY_S: Final = 60.0
"""Data time between two stored samples of the indicators [s]."""
PRUNE_EVERY_S: Final = 3600.0


@dataclass(frozen=True)
class ConditionNow:
    """What ``GET /api/v1/condition`` answers: the indicators (``Indicator.to_json()``), when they were computed
    (None before the first running record) and the warning horizon."""

    indicators: list[dict[str, Any]]
    at: dt.datetime | None
    horizon_h: float


class ConditionWatch:
    """Fed every record on its lane (module docstring); :meth:`current` read by the API (any thread)."""

    name = "condition"

    def __init__(self, alarms: AlarmSink | None, sessions: sessionmaker[Session] | None, *, line_id: str,
                 nominal: P.PlantParams | None = None, settings: ConditionSettings | None = None,
                 state_path: Path | None = None, standing: Callable[[], Iterable[str]] | None = None,
                 clock: Callable[[], dt.datetime] = utcnow, monotonic: Callable[[], float] = time.monotonic) -> None:
        self.alarms, self.sessions, self.line_id = alarms, sessions, line_id
        self.nominal, self.settings = nominal or P.PlantParams(), settings or ConditionSettings()
        self.state_path, self.standing = state_path, standing
        self.clock, self.monotonic = clock, monotonic
        self.monitor = self._resume()
        self.maintenance = MaintenanceAlarms(horizon_h=self.settings.horizon_h)
        self._adopted = standing is None
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self._buffered_since: float | None = None
        self._t_off, self._tick_off = 0.0, 0
        self._next_store_s = math.nan
        self._next_prune = -math.inf
        self._run_id: int | None = None
        self._dirty = False
        self.stored_samples = self.store_errors = 0
        self._lock = threading.Lock()
        self._rebaseline = threading.Event()
        self._now = ConditionNow([i.to_json() for i in self.monitor.snapshot()], None, self.settings.horizon_h)

    # --- the lane ---------------------------------------------------------------------------------
    def take(self, batch: Batch) -> None:
        if self._rebaseline.is_set():
            self._apply_rebaseline()
        records = batch.records
        if len(records):
            running = records[records["state"] == RUNNING]  # a copy: the batch is every consumer's
            if len(running):
                self._buffer.append(running)
                self._buffered += len(running)
                if self._buffered_since is None:
                    self._buffered_since = self.monotonic()
        if self._buffered >= FEED_RECORDS or (batch.final and self._buffered):
            self._feed()

    def idle(self) -> None:
        if self._rebaseline.is_set():
            self._apply_rebaseline()
        if self._buffered and self._buffered_since is not None \
                and self.monotonic() - self._buffered_since >= FEED_MAX_AGE_S:
            self._feed()
        if self.sessions is not None and self.monotonic() >= self._next_prune:
            self._next_prune = self.monotonic() + PRUNE_EVERY_S
            try:
                with self.sessions() as session:
                    history.prune(session, self.line_id, self.clock())
            except SQLAlchemyError:
                log.exception("condition history: old samples could not be pruned")

    def sync(self) -> bool:
        """Feed what is buffered and save the monitor's state (the indicators are never a durable record of
        their own: a flush does not wait on the database for them)."""
        if self._buffered:
            self._feed()
        if self._dirty:
            self._save()
        return True

    # --- what others read, and ask --------------------------------------------------------------------
    def current(self) -> ConditionNow:
        with self._lock:
            return self._now

    def request_rebaseline(self) -> None:
        """After maintenance (``POST /api/v1/condition/rebaseline``, any thread): the lane, at its next batch or
        idle call, feeds what it holds from before, forgets the baseline (``ConditionMonitor.rebaseline``) and
        clears this line's maintenance alarms; the indicators learn again from the running data that follows."""
        self._rebaseline.set()

    def _apply_rebaseline(self) -> None:
        self._rebaseline.clear()
        if self._buffered:
            self._feed()
        self.monitor.rebaseline()
        kinds = list(self.maintenance.active)
        self.maintenance.active.clear()
        if self.alarms is not None:
            for kind in kinds:
                self.alarms.clear_kind_or_keep(kind)
        with self._lock:
            self._now = ConditionNow([i.to_json() for i in self.monitor.snapshot()], self.clock(),
                                     self.settings.horizon_h)
        self._save()
        log.info("condition monitor: baseline forgotten (after maintenance); cleared %s", ", ".join(kinds) or "none")

    # --- internals ----------------------------------------------------------------------------------
    def _feed(self) -> None:
        records = concat_records(self._buffer)
        self._buffer, self._buffered, self._buffered_since = [], 0, None
        ticks = records["tick"].astype(np.int64)
        cuts = np.flatnonzero(np.diff(ticks) != 1) + 1
        for piece in np.split(records, cuts):
            self._follow_on(piece)
            self.monitor.update(piece)
        self._run_id = int(records["run_id"][-1]) or None
        self._dirty = True
        self.publish(self.monitor.snapshot(), self.monitor.t_s)

    def _follow_on(self, piece: np.ndarray) -> None:
        """Shift ``piece`` (our own copy) so that the monitor's data time and ticks go on growing (docstring)."""
        m = self.monitor
        t0, k0 = float(piece["t_s"][0]), int(piece["tick"][0])
        if m.records and (t0 + self._t_off <= m.t_s or k0 + self._tick_off <= m.last_tick):
            self._t_off = m.t_s + self.settings.dt_s - t0
            self._tick_off = m.last_tick + 2 - k0
        if self._t_off:
            piece["t_s"] += self._t_off
        if self._tick_off:
            piece["tick"] += self._tick_off

    def publish(self, indicators: Sequence[Indicator], t_s: float) -> AlarmChanges:
        """One snapshot at data time ``t_s`` [s]: kept as :meth:`current`, its maintenance alarms raised and
        cleared through the alarm manager, stored every ``STORE_EVERY_S`` of data time."""
        if not self._adopted:
            self._adopt(t_s)
        now = self.clock()
        as_json = [i.to_json() for i in indicators]
        with self._lock:
            self._now = ConditionNow(as_json, now, self.settings.horizon_h)
        changes = self.maintenance.evaluate(indicators, t_s)
        if self.alarms is not None:
            for alarm in changes.raised:
                self.alarms.raise_or_keep(alarm.kind, alarm.message, values=_values(alarm), run_id=self._run_id,
                                          unique=True)
            for kind in changes.cleared:
                self.alarms.clear_kind_or_keep(kind)
        if math.isnan(self._next_store_s) or t_s >= self._next_store_s:
            self._next_store_s = (math.floor(t_s / STORE_EVERY_S) + 1.0) * STORE_EVERY_S
            self._store(now, as_json)
            self._save()
        return changes

    def _adopt(self, t_s: float) -> None:
        """This line's maintenance alarms still active (from before a restart) are the state machine's own."""
        self._adopted = True
        if self.standing is None:
            return
        try:
            kinds = [k for k in self.standing() if k.startswith(PREFIX)]
        except SQLAlchemyError:
            log.exception("condition: the standing maintenance alarms could not be read")
            return
        for kind in kinds:
            self.maintenance.active.setdefault(kind, MaintenanceAlarm(
                kind=kind, indicator=kind[len(PREFIX):], reason="standing", message="", value=math.nan,
                limit=math.nan, eta_h=None, raised_at_s=t_s))

    def _store(self, at: dt.datetime, indicators: list[dict[str, Any]]) -> None:
        if self.sessions is None:
            return
        rows = history.rows(self.line_id, at, indicators)
        if not rows:
            return
        try:
            with self.sessions() as session:
                session.add_all(rows)
                session.commit()
            self.stored_samples += len(rows)
        except SQLAlchemyError:  # the history misses a minute; the indicators and alarms go on
            self.store_errors += 1
            log.exception("condition history: %d samples not stored", len(rows))

    def _resume(self) -> ConditionMonitor:
        path = self.state_path
        if path is not None and path.exists():
            try:
                state = json.loads(path.read_text())
                monitor = ConditionMonitor.from_state(state, TELEMETRY_DTYPE, self.nominal, self.settings)
                log.info("condition monitor resumed from %s (%d records seen)", path, monitor.records)
                return monitor
            except (OSError, ValueError, KeyError, TypeError) as exc:
                log.warning("condition monitor: %s not resumed (%s); it learns again", path, exc)
        return ConditionMonitor(self.nominal, self.settings)

    def _save(self) -> None:
        self._dirty = False
        path = self.state_path
        if path is None:
            return
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(self.monitor.state()))
            os.replace(tmp, path)
        except OSError:
            log.exception("condition monitor: its state could not be saved to %s", path)


def _values(alarm: MaintenanceAlarm) -> dict[str, Any]:
    return {"indicator": alarm.indicator, "reason": alarm.reason, "value": alarm.value, "limit": alarm.limit,
            "eta_h": alarm.eta_h}
