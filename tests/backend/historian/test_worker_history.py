"""The recorder's block codec and the history queries, on a real SQLite file (no worker process)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy.orm import Session, sessionmaker

from backend.alarming.catalog import trip_alarm_kind
from backend.db.tables import Run
from backend.historian import history, legacy
from backend.historian.blocks import COLUMNS_JSON, decode_block, encode_block
from backend.historian.codec import CODEC
from backend.historian.columns import COLUMNS, error_bound
from backend.telemetry.recorder import BlockWriter, make_blocks
from control_core.runtime.telemetry import TELEMETRY_DTYPE, LineState, empty_records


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
@given(n=st.integers(1, 1500), seed=st.integers(0, 2**31), first=st.integers(0, 2**40))
def test_blocks_round_trip_each_column_within_its_stated_error_bound(n: int, seed: int, first: int) -> None:
    rng = np.random.default_rng(seed)
    r = records(first, n, seed=seed)
    r["tension_true_n"][::7] = np.nan
    r["tension_est_n"][::11] = np.inf
    r["omega_u_rad_s"] = rng.uniform(-1e300, 1e300, n)  # off the grid's range: kept verbatim
    r["tension_meas_n"] = np.floor(rng.normal(1.0, 0.05, n) / error_bound(COLUMNS[2]) / 2 + 0.5) \
        * error_bound(COLUMNS[2]) * 2  # on the ADC grid, as the load cell publishes it
    r["tau_r_n_m"] = rng.uniform(-0.96, 0.96, n)
    r["fault_bits"] = rng.integers(0, 2**32, n, dtype=np.uint32)
    r["lateness_us"] = rng.exponential(30.0, n)
    back = decode_block(CODEC, encode_block(r), n, COLUMNS_JSON)
    for spec in COLUMNS:
        x, y = r[spec.name], back[spec.name]
        assert y.dtype == x.dtype, spec.name
        with np.errstate(invalid="ignore", over="ignore"):
            off_grid = ~(np.abs(x.astype(np.float64) / (spec.quantum or 1.0)) < 2.0**50) if x.dtype.kind == "f" \
                else np.zeros(n, bool)
        assert x[off_grid].tobytes() == y[off_grid].tobytes(), f"{spec.name}: exceptions come back bit for bit"
        if spec.quantum is None or spec.name == "tension_meas_n":
            assert x.tobytes() == y.tobytes(), f"{spec.name} is lossless"
        else:
            err = np.abs(x[~off_grid].astype(np.float64) - y[~off_grid])
            f32 = np.abs(x[~off_grid]).astype(np.float64) * 2.0**-24 if x.dtype == np.float32 else 0.0
            assert np.all(err <= error_bound(spec) * (1 + 1e-9) + f32), spec.name


def test_blocks_of_the_first_codec_are_still_read(sessions: sessionmaker[Session]) -> None:
    from backend.db.tables import TelemetryBlock

    r = records(0, 700)
    cols = [[name, TELEMETRY_DTYPE.fields[name][0].str] for name in TELEMETRY_DTYPE.names]  # type: ignore[index]
    with sessions() as s:
        s.add(TelemetryBlock(run_id=1, first_tick=0, n=700, t0_s=0.0, codec=legacy.CODEC, columns=cols,
                             data=legacy.encode_columns(r)))
        s.commit()
        back = history.load(s, 1, 0, 700, ("tick", "tension_meas_n", "compute_us"), 0)
        w = history.window(s, 1, from_s=0.0, to_s=None, max_points=100, raw=False,
                           columns=history.parse_columns("tension_meas_n"))
    assert back["tension_meas_n"].tobytes() == r["tension_meas_n"].tobytes()
    assert back["compute_us"].tobytes() == r["compute_us"].tobytes()
    assert w.samples == 700 and w.tier == "raw" and w.bucket_samples == 15 and w.points == 2 * 47  # ⌈700 / 49⌉
    assert w.columns["tension_meas_n"].max() == r["tension_meas_n"].max()


def test_blocks_never_span_a_gap_and_hold_at_most_1000_ticks() -> None:
    r = np.concatenate([records(0, 2500), records(2600, 10)])
    blocks = make_blocks(7, r, origin_tick=0)
    assert [(b.first_tick, b.n) for b in blocks] == [(0, 1000), (1000, 1000), (2000, 500), (2600, 10)]
    assert blocks[-1].t0_s == pytest.approx(2.6) and {b.run_id for b in blocks} == {7}


@pytest.fixture
def sessions(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    with sessions() as s:
        s.add(Run(id=1, recipe_name="x", recipe_version=1, recipe_snapshot={}, state="completed"))
        s.commit()
    return sessions


def test_minmax_keeps_every_spike_in_time_order_within_max_points(sessions: sessionmaker[Session]) -> None:
    r = records(500, 12_345)
    r["tension_meas_n"][4302] = 6.25  # a one-sample spike up ... (4096 ADC LSBs: stored exactly)
    r["tension_meas_n"][4320] = -1.5625  # ... and one down in the same bucket, after it
    BlockWriter(sessions).write(make_blocks(1, r, origin_tick=500))
    with sessions() as s:
        w = history.window(s, 1, from_s=0.0, to_s=None, max_points=1000, raw=False,
                           columns=history.parse_columns("tension_meas_n"))
    assert w.samples == 12_345 and w.points <= 1000 and w.bucket_samples == 25
    y, ticks = w.columns["tension_meas_n"], w.columns["tick"]
    i = int(np.argmax(y))
    assert y[i] == 6.25 and y[i + 1] == -1.5625 and i % 2 == 0, "max first: it came first"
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
    """The worker names the kind (isolated fault or runtime cause); the service passes it through."""
    import dataclasses

    from control_core.monitor.detector import Cause, isolate
    from control_core.runtime.shm import StatusSnapshot
    from control_core.runtime.telemetry import LineState
    from control_core.runtime.tick import RuntimeCause
    from control_core.runtime.tick import trip_kind as worker_kind

    for code, kind in ((RuntimeCause.ESTOP, "estop"), (RuntimeCause.SUPERVISOR_LOST, "supervisor_lost"),
                       (RuntimeCause.DEADLINE, "deadline"), (RuntimeCause.PLANT_IO, "plant_io")):
        assert worker_kind(code, "none") == kind
    cases = [(Cause.WEB_BREAK, (-0.9, 0.0, 0.0), 0.01, "yarn_break"),
             (Cause.GPR_TENSION, (-0.9, 0.0, 0.0), 0.02, "yarn_break"),
             (Cause.GPR_TENSION, (0.5, 0.0, 0.0), 1.5, "unwinder_power_loss"),
             (Cause.GPR_OMEGA_U, (0.0, -2.0, 0.0), 1.0, "unwinder_power_loss"),
             (Cause.TORQUE_R, (0.0, 0.0, 2.0), 1.0, "rewinder_power_loss"),
             (Cause.LOADCELL_FROZEN, (0.0, 0.0, 0.0), 1.0, "loadcell_stuck"),
             (Cause.LOADCELL_DRIFT, (0.0, 0.0, 0.0), 1.0, "loadcell_drift"),
             (Cause.ENCODER_STOPPED_U, (0.0, 0.0, 0.0), 1.0, "encoder_loss_unwinder"),
             (Cause.ENCODER_STOPPED_R, (0.0, 0.0, 0.0), 1.0, "encoder_loss_rewinder"),
             (Cause.NONE, (0.0, 0.0, 0.0), 1.0, "monitor_trip")]
    for cause, residuals, y, kind in cases:  # the worker isolates the latched trip, then names its kind
        assert worker_kind(int(cause), isolate(int(cause), *residuals, y, 0.05)) == kind, cause
    blank = {f.name: 0 for f in dataclasses.fields(StatusSnapshot)}
    snap = StatusSnapshot(**{**blank, "state": LineState.TRIPPED, "tripped": True, "cause_text": "",
                             "recipe_id": "", "model_id": "", "fault_kind": "yarn_break"})
    assert trip_alarm_kind(snap.fault_kind) == "yarn_break"
    assert trip_alarm_kind("") == "monitor_trip"  # a worker that named none
    assert trip_alarm_kind("bogus") == "monitor_trip"


def test_a_paper_fig9_run_decodes_within_every_columns_bound() -> None:
    """The whole of paper-fig9 (55 s: ramps, tension steps, the winder's radii and lengths growing) as the
    production tick publishes it, cut into blocks as the recorder cuts them and decoded: every column within
    its stated bound (``error_bound``; on top, the rounding of the float the value is stored back into: float32's
    ``|x|·2⁻²⁴`` for ``compute_us``, float64's ``|x|·2⁻⁵²`` for the rest), every lossless column bit for bit."""
    from control_core.recipe import builtin_recipe
    from control_core.simulate import run_simulation

    r = run_simulation(builtin_recipe("paper-fig9"), seed=5, mismatch=0.1).records
    assert r is not None and len(r) >= 54_000
    r["run_id"] = 9
    blocks = make_blocks(9, r, origin_tick=int(r["tick"][0]))
    back = {spec.name: np.concatenate([decode_block(CODEC, b.data, b.n, COLUMNS_JSON)[spec.name] for b in blocks])
            for spec in COLUMNS}
    assert sum(b.n for b in blocks) == len(r)
    for spec in COLUMNS:
        x, y = r[spec.name], back[spec.name]
        assert y.dtype == x.dtype and len(y) == len(x), spec.name
        if error_bound(spec) == 0.0 or spec.name == "tension_meas_n":  # the load cell's ADC grid: exact
            assert x.tobytes() == y.tobytes(), f"{spec.name} is lossless"
            continue
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(x)
        assert x[~finite].tobytes() == y[~finite].tobytes(), f"{spec.name}: NaN and inf come back as they were"
        err = np.abs(x[finite].astype(np.float64) - y[finite])
        ulp = np.abs(x[finite]).astype(np.float64) * (2.0**-24 if x.dtype == np.float32 else 2.0**-52)
        worst = float(np.max(err - error_bound(spec) - ulp, initial=-1.0))
        assert worst <= 0.0, f"{spec.name}: {worst:.3g} beyond its bound {error_bound(spec):g}"
        if len(set(x[finite][:: max(1, len(x) // 1000)].tolist())) > 1:
            assert np.any(y[finite] != y[finite][0]), f"{spec.name}: a varying column came back constant"
