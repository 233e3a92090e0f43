"""The recorder's block codec and the history queries, on a real SQLite file (no worker process)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy.orm import Session, sessionmaker

from backend.db.migrate import upgrade_head
from backend.db.models import Run
from backend.db.session import make_engine, make_sessionmaker
from backend.services import history
from backend.services.line_worker import trip_kind
from backend.services.recorder import BlockWriter, decode_columns, encode_columns, make_blocks
from control_core.runtime.telemetry import TELEMETRY_DTYPE, LineState, empty_records
from control_core.runtime.tick import cause_text


def records(first_tick: int, n: int, run_id: int = 1, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = empty_records(n)
    r["tick"] = np.arange(first_tick, first_tick + n)
    r["t_s"] = r["tick"] * 1e-3
    r["tension_meas_n"] = 1.0 + 0.01 * rng.standard_normal(n)
    r["tension_ref_n"] = 1.0
    r["tension_true_n"] = 1.0 + 0.001 * rng.standard_normal(n)
    r["compute_us"] = rng.uniform(30, 80, n).astype(np.float32)
    r["state"] = int(LineState.RUNNING)
    r["run_id"] = run_id
    return r


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 1500), seed=st.integers(0, 2**31))
def test_blocks_round_trip_every_column_bit_for_bit(n: int, seed: int) -> None:
    r = records(10_000, n, seed=seed)
    r["tension_true_n"][::7] = np.nan
    r["omega_u_rad_s"] = np.random.default_rng(seed).uniform(-1e300, 1e300, n)
    cols = [[name, TELEMETRY_DTYPE.fields[name][0].str] for name in TELEMETRY_DTYPE.names]  # type: ignore[index]
    back = decode_columns(encode_columns(r), n, cols)
    for name in TELEMETRY_DTYPE.names or ():
        assert back[name].dtype == r[name].dtype
        assert back[name].tobytes() == np.ascontiguousarray(r[name]).tobytes(), name


def test_blocks_never_span_a_gap_and_hold_at_most_1000_ticks() -> None:
    r = np.concatenate([records(0, 2500), records(2600, 10)])
    blocks = make_blocks(7, r, origin_tick=0)
    assert [(b.first_tick, b.n) for b in blocks] == [(0, 1000), (1000, 1000), (2000, 500), (2600, 10)]
    assert blocks[-1].t0_s == pytest.approx(2.6) and {b.run_id for b in blocks} == {7}


@pytest.fixture
def sessions(tmp_path: Path) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(f"sqlite:///{tmp_path / 'h.db'}")
    upgrade_head(engine)
    factory = make_sessionmaker(engine)
    with factory() as s:
        s.add(Run(id=1, recipe_name="x", recipe_version=1, recipe_snapshot={}, state="completed"))
        s.commit()
    yield factory
    engine.dispose()


def test_minmax_keeps_every_spike_in_time_order_within_max_points(sessions: sessionmaker[Session]) -> None:
    r = records(500, 12_345)
    r["tension_meas_n"][4302] = 9.0  # a one-sample spike up ...
    r["tension_meas_n"][4320] = -3.0  # ... and one down in the same bucket, after it
    BlockWriter(sessions).write(make_blocks(1, r, origin_tick=500))
    with sessions() as s:
        w = history.window(s, 1, from_s=0.0, to_s=None, max_points=1000, raw=False,
                           columns=history.parse_columns("tension_meas_n"))
    assert w.samples == 12_345 and w.points <= 1000 and w.bucket_samples == 25
    y, ticks = w.columns["tension_meas_n"], w.columns["tick"]
    i = int(np.argmax(y))
    assert y[i] == 9.0 and y[i + 1] == -3.0 and i % 2 == 0, "max first: it came first"
    assert ticks[i] == 500 + 4300 and ticks[i + 1] == ticks[i] + 24, "bucket's first and last tick"
    assert ticks[-1] == 500 + 12_344 and w.columns["t_s"][-1] == pytest.approx(12.344)


def test_raw_windows_are_capped_and_name_the_limit(sessions: sessionmaker[Session]) -> None:
    n = history.RAW_MAX_SAMPLES + 1
    BlockWriter(sessions).write(make_blocks(1, records(0, n), origin_tick=0))
    with sessions() as s:
        cols = history.parse_columns("state")
        with pytest.raises(history.WindowError) as err:
            history.window(s, 1, from_s=0.0, to_s=None, max_points=2000, raw=True, columns=cols)
        assert err.value.field == "to_s" and f"at most {history.RAW_MAX_SAMPLES}" in err.value.message
        ok = history.window(s, 1, from_s=0.001, to_s=None, max_points=2000, raw=True, columns=cols)
        assert ok.samples == history.RAW_MAX_SAMPLES and ok.columns["tick"][0] == 1
        summary = history.summarize_run(s, 1)
    assert summary["records_stored"] == n and summary["gaps"] == 0
    assert summary["tension_error_rms_n"] == pytest.approx(0.01, rel=0.05)


def test_every_trip_cause_has_a_stable_alarm_kind() -> None:
    from control_core.monitor.detector import Cause
    from control_core.runtime.tick import RuntimeCause

    assert trip_kind(RuntimeCause.ESTOP, cause_text(RuntimeCause.ESTOP)) == "estop"
    assert trip_kind(RuntimeCause.SUPERVISOR_LOST, "") == "supervisor_lost"
    assert trip_kind(Cause.WEB_BREAK, "Yarn break detected: tension 0.02 N, expected 1.00 N") == "yarn_break"
    assert trip_kind(Cause.GPR_OMEGA_U, "Unwinder drive power loss suspected (omega_u residual out of band)") \
        == "unwinder_power_loss"
    assert trip_kind(Cause.LOADCELL_FROZEN, "") == "loadcell_stuck"
    assert trip_kind(Cause.GPR_TENSION, "Fault monitor tripped on tension") == "monitor_trip"
