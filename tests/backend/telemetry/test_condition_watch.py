"""The condition watch (``backend.telemetry.condition``) fed the telemetry of closed-loop sessions of the
production tick (``BatchRun``, 15 % mismatch, 1,400 s): the way the reader hands it over (small and large
batches, a new worker and a service restart at 600 s), against a ``ConditionMonitor`` fed the same records in
one stream and against the simulator's truth; the maintenance alarm of a drive losing torque raised through a
real ``AlarmManager`` on a real database, the history stored once a minute; raise and clear through the alarm
manager from the indicators' snapshots, and a standing alarm of before a restart cleared."""

from __future__ import annotations

import dataclasses
import datetime as dt
import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import db_template
import numpy as np
import pg_server
import pytest
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, sessionmaker

from backend.alarming import AlarmManager
from backend.alarming.queries import active_kinds, record
from backend.db.condition_tables import ConditionSample
from backend.db.migrate import upgrade_head
from backend.db.session import make_engine, make_sessionmaker
from backend.db.tables import Alarm
from backend.platform.events import EventBus
from backend.telemetry.condition import FEED_RECORDS, STORE_EVERY_S, ConditionWatch
from backend.telemetry.reader import Batch
from control_core import params as P
from control_core.batch import random_profile
from control_core.condition import alarms as maintenance
from control_core.condition.monitor import INDICATOR_NAMES, ConditionMonitor, ConditionSettings, Indicator
from control_core.plant.degradation import DegradationKind, DegradationSpec
from control_core.runtime.batch import BatchRun
from control_core.runtime.telemetry import TELEMETRY_DTYPE

DURATION_S = 1400.0
"""Long enough for the drive's indicator, past its limit ≈ 470 s after the loss, to hold it for the on-delay."""
RESTART_TICK = 600_000
BASE = dt.datetime(2026, 12, 1, 6, 0, tzinfo=dt.UTC)
SIZES = (5, 37, 1000, 3000, 5, 5, 211)
"""Batch sizes the records are handed over in, in turn (the reader's 10-ms reads, and backlogs)."""
DRIVE = "maintenance_drive_torque_loss_rewinder"


def _database(tmp: Path, postgres: pg_server.PostgresServer | None) -> Engine:
    url = postgres.new_database(migrated=True) if postgres is not None else \
        f"sqlite:///{db_template.migrated_sqlite(tmp / 'test.db')}"
    engine = make_engine(url)
    upgrade_head(engine)
    return engine


class Fed:
    """What the module's sessions left: the watches, the reference monitor, the database."""

    def __init__(self, sessions: sessionmaker[Session], state_path: Path) -> None:
        self.sessions, self.state_path = sessions, state_path
        self.now = BASE
        self.alarms = AlarmManager(sessions, EventBus(), clock=lambda: self.now)
        self.healthy = ConditionWatch(None, None, line_id="line-1", state_path=state_path)
        self.resumed: ConditionWatch | None = None
        self.drive = ConditionWatch(self.alarms, sessions, line_id="line-1", clock=lambda: self.now)
        self.reference = ConditionMonitor(P.PlantParams())
        self.handed = 0
        self.truth: Any = None

    def hand(self, watch: ConditionWatch, records: np.ndarray, generation: int) -> None:
        lo = 0
        while lo < records.shape[0]:
            n = SIZES[self.handed % len(SIZES)]
            self.handed += 1
            watch.take(Batch(generation, records[lo: lo + n].copy()))
            lo += n
            if self.handed % 50 == 0:
                watch.idle()


@pytest.fixture(scope="module")
def fed(tmp_path_factory: pytest.TempPathFactory, postgres: pg_server.PostgresServer | None) -> Iterator[Fed]:
    """Two sessions of one plan: healthy, and the rewinder's drive losing 15 % of its torque at 700 s. The
    healthy one's watch is stopped at 600 s (its lane's last sync), a new one resumes from the saved state and
    is handed the rest as a new worker would: ``t_s`` and ``tick`` from 0 again."""
    tmp = tmp_path_factory.mktemp("condition")
    engine = _database(tmp, postgres)
    out = Fed(make_sessionmaker(engine), tmp / "condition.json")
    plan = random_profile(np.random.default_rng(21), DURATION_S, seed=4242, tension_min_n=0.1, hold_s=(5.0, 20.0))
    run = BatchRun([plan, plan], duration_s=DURATION_S, mismatch=0.15)
    run.degrade(DegradationSpec(DegradationKind.DRIVE_TORQUE_LOSS_REWINDER, 700.0, 15.0, ramp_s=0.0), [1])

    def chunk(k0: int, recs: np.ndarray, truths: np.ndarray) -> None:
        out.now = BASE + dt.timedelta(seconds=k0 / 1000)
        healthy = np.ascontiguousarray(recs[0])
        ref = healthy.copy()
        ref["tick"][ref["tick"] >= RESTART_TICK] += 1  # the new worker's first tick follows a gap of one
        for part in (ref[ref["tick"] <= RESTART_TICK], ref[ref["tick"] > RESTART_TICK]):  # (seen between updates)
            out.reference.update(part)
        before = healthy[healthy["tick"] < RESTART_TICK]
        after = healthy[healthy["tick"] >= RESTART_TICK]
        if before.shape[0]:
            out.hand(out.healthy, before, 1)
        if after.shape[0]:
            if out.resumed is None:  # the service stops (its lane's last sync) and a new one starts
                out.healthy.take(Batch(1, before[:0], final=True))
                assert out.healthy.sync()
                out.resumed = ConditionWatch(None, None, line_id="line-1", state_path=out.state_path)
                assert out.resumed.monitor.records == RESTART_TICK
            after = after.copy()
            after["tick"] -= RESTART_TICK
            after["t_s"] -= RESTART_TICK / 1000
            out.hand(out.resumed, after, 2)
        out.hand(out.drive, np.ascontiguousarray(recs[1]), 1)

    run.run(chunk)
    for w in (out.resumed, out.drive):
        assert w is not None and w.sync()
    out.truth = run.PL["p"][0]
    yield out
    engine.dispose()


def test_the_watch_computes_what_the_monitor_does_fed_in_one_stream(fed: Fed) -> None:
    """Batches of any size, a new worker and a service restart (saved state) change nothing but the one-tick
    gap: every indicator as the reference monitor's."""
    w = fed.resumed
    assert w is not None and w.monitor.records == fed.reference.records == round(DURATION_S * 1000)
    got = {i["name"]: i for i in w.current().indicators}
    assert list(got) == list(INDICATOR_NAMES)
    for ref in fed.reference.snapshot():
        mine = got[ref.name]
        assert mine["state"] == ref.state and (mine["value"] is None) == (ref.value is None), (mine, ref)
        if ref.value is None:  # BatchRun's sessions run without a GPR predictor: no residual to average
            assert ref.name.startswith("gpr_residual_") and mine["state"] == "learning", ref
            continue
        assert mine["value"] == pytest.approx(ref.value, rel=1e-6, abs=1e-12), (mine, ref)
        assert mine["limit"] == ref.limit
        if ref.trend_per_h is None:  # the indicators with a baseline have < 10 minutes of samples yet
            assert mine["trend_per_h"] is None and ref.name.startswith(("friction", "drive", "loadcell", "ecc")), ref
        else:
            assert mine["trend_per_h"] == pytest.approx(ref.trend_per_h, rel=1e-6, abs=1e-12), (mine, ref)
    assert w.current().at is not None


def test_the_healthy_line_is_estimated_as_the_simulator_built_it(fed: Fed) -> None:
    """As control_core's truth test: B̂ per axis within 2 % of the true B, the load-cell gain within 0.5 % of 1;
    no indicator past its limit nor half-way to it, no maintenance alarm."""
    w = fed.resumed
    assert w is not None
    p = fed.truth
    est = w.monitor.estimates()
    for axis, x in (("unwinder", "u"), ("rewinder", "r")):
        assert est[axis]["b_n_m_s"] == pytest.approx(float(p[f"b_{x}"]), rel=0.02)
        assert est[axis]["loadcell_gain"] == pytest.approx(1.0, rel=0.005)
    shown = [i for i in w.current().indicators if not i["name"].startswith("gpr_residual_")]
    # (a young trend may already say "warning": the alarm also needs the value at least half-way to its limit)
    assert all(i["state"] in ("ok", "warning") for i in shown), shown
    assert all(abs(i["value"]) < maintenance.PREDICT_MIN_SHARE * i["limit"] for i in shown), shown
    assert not w.maintenance.active


def test_a_drive_losing_torque_raises_its_maintenance_alarm_through_the_alarm_manager(fed: Fed) -> None:
    with fed.sessions() as s:
        rows = list(s.scalars(select(Alarm).where(Alarm.kind.startswith("maintenance_"))))
        assert [a.kind for a in rows] == [DRIVE], [a.message for a in rows]
        alarm = record(rows[0])
        raised_s = (rows[0].raised_at - BASE).total_seconds()
    assert alarm["priority"] == "low" and alarm["category"] == "maintenance" and alarm["active"]
    assert alarm["line_id"] == "line-1" and alarm["run_id"] is None  # BatchRun's sessions have no run id
    assert alarm["values"]["indicator"] == "drive_torque_loss_rewinder" and alarm["values"]["reason"] == "limit"
    assert alarm["values"]["value"] >= alarm["values"]["limit"] == 10.0
    text = maintenance.guidance("drive_torque_loss_rewinder")
    assert {k: alarm["guidance"][k] for k in text} == text
    # raised after 700 s + the indicator's climb + the 60-s on-delay of data time, on the watch's clock
    assert 760.0 - 5.0 <= raised_s <= DURATION_S
    ind = {i["name"]: i for i in fed.drive.current().indicators}["drive_torque_loss_rewinder"]
    assert ind["state"] == "alarm" and 12.0 < ind["value"] < 16.0


def test_the_history_is_stored_once_a_minute_per_indicator(fed: Fed) -> None:
    with fed.sessions() as s:
        rows = list(s.scalars(select(ConditionSample).where(ConditionSample.name == "drive_torque_loss_rewinder")
                              .order_by(ConditionSample.at)))
        names = set(s.scalars(select(ConditionSample.name).distinct()))
    assert names == {n for n in INDICATOR_NAMES if not n.startswith("gpr_residual_")}  # (no predictor: no value)
    # every STORE_EVERY_S of data time, stamped by the watch's clock (here: the simulator's 4-s chunks)
    steps = [(b.at - a.at).total_seconds() for a, b in itertools.pairwise(rows)]
    assert all(abs(x - STORE_EVERY_S) <= 5.0 for x in steps), steps
    assert len(rows) == pytest.approx(((rows[-1].at - rows[0].at).total_seconds()) / STORE_EVERY_S + 1, abs=1)
    # the baseline comes after ≥ 600 s of valid blocks: the samples start then, and run to the end
    assert 600 <= (rows[0].at - BASE).total_seconds() <= 1000 and (rows[-1].at - BASE).total_seconds() >= 1140
    assert rows[-1].state == "alarm" and rows[-1].value > rows[-1].limit == 10.0 and rows[0].state == "ok"
    assert all(r.line_id == "line-1" for r in rows)


def test_only_running_records_are_fed(fed: Fed) -> None:
    w = ConditionWatch(None, None, line_id="line-1")
    idle = np.zeros(2 * FEED_RECORDS, dtype=TELEMETRY_DTYPE)
    idle["tick"] = np.arange(idle.shape[0])
    w.take(Batch(1, idle, final=True))
    assert w.monitor.records == 0 and w.current().at is None


# --- raise and clear through the alarm manager, from snapshots of the indicators -----------------------------
def _snapshot(value: float | None, **over: Any) -> list[Indicator]:
    """Every indicator ok at 0 but ``friction_rewinder`` at ``value`` (limit 30 %)."""
    limits = ConditionSettings().limits
    out = []
    for name in INDICATOR_NAMES:
        v = value if name == "friction_rewinder" else 0.0
        out.append(Indicator(name, v, "%", limits[name], None, None, "ok", None))
    return [dataclasses.replace(i, **over) if i.name == "friction_rewinder" else i for i in out]


@pytest.fixture
def manager(sessions: sessionmaker[Session]) -> AlarmManager:
    return AlarmManager(sessions, EventBus(), line_id="line-1")


def _active(sessions: sessionmaker[Session], line_id: str = "line-1") -> list[str]:
    with sessions() as s:
        return sorted(s.scalars(select(Alarm.kind).where(Alarm.active.is_(True), Alarm.line_id == line_id)))


def test_raised_past_the_limit_after_the_on_delay_and_cleared_after_the_off_delay(
        sessions: sessionmaker[Session], manager: AlarmManager) -> None:
    w = ConditionWatch(manager, sessions, line_id="line-1")
    on, off = w.maintenance.delay_on_s, w.maintenance.delay_off_s
    for t in np.arange(0.0, on, 1.0):
        assert not w.publish(_snapshot(31.0), float(t)).raised
    assert _active(sessions) == []
    assert [a.kind for a in w.publish(_snapshot(31.0), on).raised] == ["maintenance_friction_rewinder"]
    assert _active(sessions) == ["maintenance_friction_rewinder"]
    w.publish(_snapshot(31.0), on + 1)  # still past: one alarm, not another
    # under the limit but above 0.8 of it: it stays; under 0.8 for the off-delay: cleared
    for t in np.arange(on + 2, on + 2 + off + 10, 1.0):
        w.publish(_snapshot(25.0), float(t))
    assert _active(sessions) == ["maintenance_friction_rewinder"]
    t0 = on + 2 + off + 10
    for t in np.arange(t0, t0 + off, 1.0):
        assert not w.publish(_snapshot(20.0), float(t)).cleared
    assert w.publish(_snapshot(20.0), t0 + off).cleared == ["maintenance_friction_rewinder"]
    assert _active(sessions) == []
    with sessions() as s:
        alarm = s.scalars(select(Alarm)).one()
        assert alarm.priority == "low" and alarm.cleared_at is not None and "past its limit" in alarm.message


def test_a_predicted_limit_raises_and_another_lines_alarms_are_untouched(
        sessions: sessionmaker[Session], manager: AlarmManager) -> None:
    other = AlarmManager(sessions, EventBus(), line_id="line-2")
    other.raise_alarm("maintenance_friction_rewinder", "line-2's own", unique=True)
    w = ConditionWatch(manager, sessions, line_id="line-1")
    predicted = _snapshot(20.0, eta_h=5.0, trend_per_h=2.0, state="warning")
    for t in range(0, 61):
        w.publish(predicted, float(t))
    with sessions() as s:
        mine = s.scalars(select(Alarm).where(Alarm.line_id == "line-1")).one()
    assert mine.kind == "maintenance_friction_rewinder" and "predicted to reach its limit in 5.0 h" in mine.message
    assert mine.values is not None and mine.values["reason"] == "predicted"
    assert _active(sessions, "line-2") == ["maintenance_friction_rewinder"]


def test_a_standing_alarm_from_before_a_restart_is_adopted_and_cleared(
        sessions: sessionmaker[Session], manager: AlarmManager) -> None:
    manager.raise_alarm("maintenance_loadcell_gain", "from the service before", unique=True)
    with sessions() as s:
        assert active_kinds(s, "line-1", maintenance.PREFIX) == ["maintenance_loadcell_gain"]

    def standing() -> list[str]:
        with sessions() as s:
            return active_kinds(s, "line-1", maintenance.PREFIX)

    w = ConditionWatch(manager, sessions, line_id="line-1", standing=standing)
    cleared: list[str] = []
    for t in range(0, 302):
        cleared += w.publish(_snapshot(0.0), float(t)).cleared
    assert cleared == ["maintenance_loadcell_gain"] and _active(sessions) == []
