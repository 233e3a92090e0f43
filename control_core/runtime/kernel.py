"""The fused tick: one kernel call does a whole tick of one session, and loops of it run many ticks
(``r2r simulate``) or many sessions (the training dataset, ``r2r evaluate``).

Per tick ``k`` (DESIGN.md §1)::

    sense      counts, load cell          (the simulated plant's record, or the sample Python read)
    set points T_sp, v_sp, a_sp            (setpoints.setpoint_at — profile, override or stop ramp)
    estimate → control                     (control.cascade.cascade_step; en = running)
    monitor    GPR + rules → first-out     (monitor.online.monitor_step; only while running)
    transitions RUNNING → STOPPING (profile ended, jog dead-man timed out), STOPPING → IDLE (standstill
               held, unless the stop ends "held"), STOPPING → TRIPPED (a category-1 e-stop at standstill)
    safety gate: not RUNNING/STOPPING ⇒ τ_u = τ_r = 0 (a latched trip, or the end of a stop, zeroes the
               torque on its own tick: a record never shows IDLE or TRIPPED with torque)
    actuate    the simulated plant's step  (plant.model.plant_step), or τ handed back to Python
    publish    the telemetry record of tick k, written here field by field (and the truth record)

The line's *mode* (``line.mode``): 0 a run, 1 thread, 2 jog (docs/WINDER.md). Thread and jog are the
RUNNING/STOPPING states with run id 0, no profile, the operator-override program, the reduced torque
limit, a 2 rad/s tension-correction limit, no disturbance observer, the GPR models and the taut-web
rules off (web break, drift, torque plausibility, wrong way: threading starts from a slack or new
yarn; the encoder and frozen-load-cell rules stay); the dead-man stops them when the command is not
repeated. Leaving the mode (IDLE, :func:`end_mode`) restores the run's settings.

The line state machine's *tick-driven* transitions (a trip, the end of the profile, the end of a
stop) are here so that one session and a batch of them take them identically; the *command-driven*
ones (start, stop, e-stop, reset, set points) are :class:`~control_core.runtime.tick.LineTick`'s,
between ticks. State: one ``SESSION`` record (``line``, ``sp``, ``ccfg``/``ctl``, ``dcfg``/``det``,
``mon``), one ``PLANT_DTYPE`` record and the model buffer.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from control_core.control.cascade import CTL_CONFIG, CTL_STATE, cascade_step
from control_core.jit import Record, batch_kernel, kernel
from control_core.monitor.detector import DET_CONFIG, DET_STATE
from control_core.monitor.online import MONITOR, monitor_step
from control_core.plant.model import fill_truth, plant_step, tension_true
from control_core.setpoints import SETPOINTS, setpoint_at

# line-state codes (runtime.telemetry.LineState) as the kernels see them
IDLE, STARTING, RUNNING, STOPPING, TRIPPED = 0, 1, 2, 3, 4
END_NONE, END_COMPLETED, END_STOPPED, END_TRIPPED = 0, 1, 2, 3
END_REASONS = {END_NONE: "", END_COMPLETED: "completed", END_STOPPED: "stopped", END_TRIPPED: "tripped"}
MODE_RUN, MODE_THREAD, MODE_JOG = 0, 1, 2
ESTOP_CODE = 20
"""``runtime.trips.RuntimeCause.ESTOP`` (the kernel latches it at the end of a category-1 e-stop)."""
FLAG_RADIUS_MISMATCH, FLAG_THREAD, FLAG_JOG, FLAG_HELD, FLAG_ESTOP_RAMP = 1, 2, 4, 8, 16
"""Bits of the telemetry's ``winder_flags``: the radius-mismatch alarm condition, thread, jog, a stop
holding tension at standstill, a category-1 e-stop ramping down."""

STOP_HOLD_S = 0.5
"""Time at standstill, tension held, before a stopping line is IDLE."""
REFILL = 256
"""Bit of :func:`step`'s result: the plant's noise block is used up (refill before the next tick)."""

LINE = np.dtype(
    [(n, np.int64) for n in ("state", "tick", "run_id", "run_t0_tick", "trip_code", "trip_tick", "end_code",
                             "simulated", "has_profile", "mode", "deadman_tick", "estop_ramp", "mismatch",
                             "gpr_saved")]
    + [(n, np.float64) for n in ("dt", "duration_s", "post_trip_ticks", "trip_y", "trip_t_ref", "last_t",
                                 "last_v", "last_a", "mismatch_frac", "full_torque", "corr_saved",
                                 "dob_saved")], align=True)
"""The line: state code, tick counter, run id and start tick, the latched trip (first-out code,
tick, load cell and set point then), how the last run ended, whether the plant is simulated (the
kernel steps it) and the profile's duration [s]; the set points of the last tick; the mode (run,
thread, jog), the jog's dead-man tick, a category-1 e-stop ramping, the radius-mismatch latch and its
threshold (fraction), the run's torque limit, tension-correction limit and GPR switch saved while
jogging."""

SESSION = np.dtype([("line", LINE), ("sp", SETPOINTS), ("ccfg", CTL_CONFIG), ("ctl", CTL_STATE),
                    ("dcfg", DET_CONFIG), ("det", DET_STATE), ("mon", MONITOR)], align=True)


@kernel
def begin_stop(line: Record, sp: Record, t0_s: float, end_code: int) -> None:
    """A controlled stop from the last set points, starting at run time ``t0_s``."""
    sp.stop_active, sp.stop_t0_s, sp.stop_tension_n, sp.stop_v0_m_s = 1.0, t0_s, line.last_t, line.last_v
    line.end_code = end_code
    line.state = STOPPING


@kernel
def end_mode(line: Record, ccfg: Record, dcfg: Record) -> None:
    """Leave thread/jog: the run's torque and correction limits, GPR and taut-web switches back, mode 0."""
    ccfg.torque_lim = line.full_torque
    ccfg.corr_lim = line.corr_saved
    ccfg.omega_dob = line.dob_saved
    dcfg.gpr = line.gpr_saved
    dcfg.taut = 1.0
    line.mode = MODE_RUN


@kernel
def latch_trip(line: Record, code: int, tick: int, y_n: float, t_ref_n: float) -> None:
    """Latch a trip (first-out ``code`` at ``tick``); a trip already latched stays as it is."""
    if line.state == TRIPPED:
        return
    line.estop_ramp = 0
    line.trip_code, line.trip_tick, line.trip_y, line.trip_t_ref = code, tick, y_n, t_ref_n
    line.end_code = END_TRIPPED
    line.state = TRIPPED


@kernel
def tick_once(s: Record, pl: Record, buf: np.ndarray, rec: Record, truth: Record, counts_u: float,
              counts_r: float, loadcell_n: float, lateness_us: float, compute_us: float) -> bool:
    """One tick of one session (module docstring); returns whether the plant needs fresh noise.

    ``counts_*``, ``loadcell_n``: the sample Python read from real hardware (ignored when the kernel
    steps a simulated plant, whose last measurement is in ``pl``).
    """
    line, sp, ctl, ccfg = s.line, s.sp, s.ctl, s.ccfg
    k = line.tick
    dt = line.dt
    sim = line.simulated > 0
    if sim:
        counts_u, counts_r, loadcell_n = pl.s.counts_u, pl.s.counts_r, pl.s.loadcell_n
    running = line.state == RUNNING or line.state == STOPPING
    k_run = k - line.run_t0_tick
    t_run = k_run * dt
    if running:
        t_sp, v_sp, a_sp = setpoint_at(sp, t_run, ctl.radius_r)
    else:
        t_sp, v_sp, a_sp = line.last_t, 0.0, 0.0
    cascade_step(ccfg, ctl, counts_u, counts_r, loadcell_n, t_sp, v_sp, a_sp, 1.0 if running else 0.0)
    tau_u, tau_r = ctl.tau_u, ctl.tau_r
    if running:
        tripped = monitor_step(k_run, s.mon, s.det, s.dcfg, buf, loadcell_n, counts_u, counts_r, ctl.meas_u.omega,
                               ctl.meas_r.omega, t_sp, v_sp, ctl.omega_ref_u, ctl.omega_ref_r, tau_u, tau_r,
                               ctl.radius_u, ctl.radius_r, ctl.tension_est, abs(v_sp) * ccfg.inv_len, ctl.rate_est,
                               ccfg.has_rate > 0)
        if tripped > 0.5:
            latch_trip(line, int(s.det.cause), k, loadcell_n, t_sp)
    line.last_t, line.last_v, line.last_a = t_sp, v_sp, a_sp
    if line.state == RUNNING and sp.stop_active < 0.5 and line.mode == MODE_RUN and line.has_profile > 0 \
            and t_run >= line.duration_s:
        begin_stop(line, sp, t_run, END_COMPLETED)
    if line.state == RUNNING and line.mode != MODE_RUN and k >= line.deadman_tick:
        begin_stop(line, sp, t_run, line.end_code)
    if line.state == STOPPING and sp.stop_active > 0.5 and v_sp == 0.0:
        t_stop = t_run - sp.stop_t0_s
        ramp_s = abs(sp.stop_v0_m_s) / sp.stop_decel
        if line.estop_ramp > 0 and t_stop >= ramp_s:
            line.estop_ramp = 0
            latch_trip(line, ESTOP_CODE, k, loadcell_n, t_sp)
        elif sp.hold < 0.5 and t_stop >= ramp_s + STOP_HOLD_S:
            line.state = IDLE
    if line.mode != MODE_RUN and not (line.state == RUNNING or line.state == STOPPING):
        end_mode(line, s.ccfg, s.dcfg)
    # radius cross-check: the speed-ratio residual past the machine's threshold (hysteresis: clears at half)
    rho = abs(ctl.ratio_residual)
    if rho > line.mismatch_frac > 0.0:
        line.mismatch = 1
    elif rho < 0.5 * line.mismatch_frac:
        line.mismatch = 0
    # safety gate: nothing but RUNNING/STOPPING may drive the rolls (the state after this tick's transitions)
    if not (line.state == RUNNING or line.state == STOPPING):
        tau_u = tau_r = 0.0
    refill = False
    if sim:
        refill = plant_step(pl, tau_u, tau_r)
    # --- the telemetry record of this tick (runtime.telemetry.TELEMETRY_DTYPE) ---------------------------
    state = line.state
    in_run = state in (RUNNING, STOPPING) or (state == TRIPPED and k - line.trip_tick < line.post_trip_ticks)
    det = s.det
    rec.tick, rec.t_s = k, k * dt
    rec.tension_meas_n, rec.tension_est_n, rec.tension_ref_n = loadcell_n, ctl.tension_est, t_sp
    rec.tension_true_n = tension_true(pl.s) if sim else np.nan
    rec.omega_u_rad_s, rec.omega_r_rad_s = ctl.meas_u.omega, ctl.meas_r.omega
    rec.omega_u_ref_rad_s, rec.omega_r_ref_rad_s = ctl.omega_ref_u, ctl.omega_ref_r
    rec.tau_u_n_m, rec.tau_r_n_m = tau_u, tau_r
    rec.radius_u_m, rec.radius_r_m, rec.line_speed_ref_m_s = ctl.radius_u, ctl.radius_r, v_sp
    rec.residual_tension_n, rec.residual_omega_u_rad_s, rec.residual_omega_r_rad_s = (
        det.residual[0], det.residual[1], det.residual[2])
    rec.threshold_tension_n, rec.threshold_omega_u_rad_s, rec.threshold_omega_r_rad_s = (
        det.threshold[0], det.threshold[1], det.threshold[2])
    rec.state = state
    rec.fault_bits = (1 << line.trip_code) if 0 < line.trip_code < 32 else 0
    rec.compute_us, rec.lateness_us = compute_us, lateness_us
    rec.run_id = line.run_id if in_run else 0
    rec.radius_r_ratio_m, rec.wound_length_m = ctl.radius_r_ratio, ctl.wound_m
    rec.winder_flags = (FLAG_RADIUS_MISMATCH if line.mismatch > 0 else 0) \
        | (FLAG_THREAD if line.mode == MODE_THREAD else 0) | (FLAG_JOG if line.mode == MODE_JOG else 0) \
        | (FLAG_HELD if state == STOPPING and sp.hold > 0.5 and v_sp == 0.0 else 0) \
        | (FLAG_ESTOP_RAMP if line.estop_ramp > 0 else 0)
    if sim:
        fill_truth(pl.s, truth)
    line.tick = k + 1
    return refill


@kernel
def step(S: np.ndarray, PL: np.ndarray, buf: np.ndarray, rec: np.ndarray, truth: np.ndarray, counts_u: float,
         counts_r: float, loadcell_n: float, lateness_us: float, compute_us: float) -> int:
    """The worker's tick: one :func:`tick_once` on record 0; returns the line state code, plus
    :data:`REFILL` when the plant's noise block is used up."""
    refill = tick_once(S[0], PL[0], buf, rec[0], truth[0], counts_u, counts_r, loadcell_n, lateness_us, compute_us)
    return S[0].line.state + (REFILL if refill else 0)


@kernel
def run(S: np.ndarray, PL: np.ndarray, buf: np.ndarray, recs: np.ndarray, truths: np.ndarray, n: int) -> int:
    """Up to ``n`` unpaced ticks of session 0 into ``recs[:n]``, ``truths[:n]``; returns the ticks done
    (fewer when the plant's noise block ran out: refill and call again)."""
    for i in range(n):
        if tick_once(S[0], PL[0], buf, recs[i], truths[i], 0.0, 0.0, 0.0, 0.0, 0.0):
            return i + 1
    return n


@batch_kernel
def run_sessions(S: np.ndarray, PL: np.ndarray, buf: np.ndarray, recs: np.ndarray, truths: np.ndarray, n: int,
                 keep: bool, done: np.ndarray) -> None:
    """Up to ``n`` ticks of every session (``prange`` over sessions); ``done[i]`` the ticks session ``i``
    ran (fewer when its noise block ran out). With ``keep`` tick ``j`` goes to ``recs[i, j]`` and
    ``truths[i, j]``, else every tick overwrites ``[i, 0]``."""
    for i in prange(S.shape[0]):
        done[i] = n
        for j in range(n):
            col = j if keep else 0
            if tick_once(S[i], PL[i], buf, recs[i, col], truths[i, col], 0.0, 0.0, 0.0, 0.0, 0.0):
                done[i] = j + 1
                break
