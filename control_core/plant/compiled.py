"""One simulated session's tick compiled with numba: :func:`integrate_tick` + :func:`measure` of
``control_core.plant.model`` in the same operation order (physics and equations: see there).

``PlantSim`` uses it for a single session on the float path (the worker's simulator, ``r2r simulate``,
sysid); batches keep the numpy code. ``tests/plant/test_plant_compiled.py`` requires the two to
agree bit for bit over runs with every fault kind.

Constants (``C_*``, from ``Resolved`` and ``SensorParams``) go in one ``float64`` vector; the state
goes in and comes out as scalars (the ``State`` object stays the one source of truth).
"""

from __future__ import annotations

import math

import numpy as np

from control_core import params as P
from control_core.jit import kernel
from control_core.ops import FloatOps
from control_core.plant.model import TWO_PI, Resolved, resolve

CONST_NAMES = ("j_core_u", "j_core_r", "material", "core_r4", "b_u", "b_r", "coul_u", "coul_r", "k_s", "inv_len",
               "half_c", "core", "drive_alpha", "lc_gain", "counts_per_rad", "noise_std", "vibration", "hum",
               "hum_hz", "lsb", "full_scale", "torque_lim")
(C_JCU, C_JCR, C_MAT, C_CR4, C_BU, C_BR, C_CU, C_CR, C_KS, C_INVL, C_HALFC, C_CORE, C_ALPHA, C_LCG, C_KCNT,
 C_NOISE, C_VIB, C_HUM, C_HUMHZ, C_LSB, C_FULL, C_TLIM) = range(len(CONST_NAMES))


def plant_constants(c: Resolved, sensor: P.SensorParams) -> np.ndarray:
    """The constants vector of one session (floats in ``c``)."""
    values = (c.j_core_u, c.j_core_r, c.material, c.core_r4, c.b_u, c.b_r, c.coul_u, c.coul_r, c.k_s, c.inv_len,
              c.half_c, c.core, c.drive_alpha, c.lc_gain, sensor.encoder_counts_per_rev / TWO_PI,
              sensor.noise_std_n, sensor.vibration_n, sensor.hum_n, sensor.hum_hz, sensor.adc_lsb_n,
              sensor.adc_full_scale_v * sensor.loadcell_n_per_v, P.TORQUE_LIMIT_N_M)
    return np.array([float(v) for v in values])


@kernel
def plant_tick(c: np.ndarray, n_sub: int, h: float, tau_u_cmd: float, tau_r_cmd: float, power_u: float,
               power_r: float, stick_extra_u: float, stick_extra_r: float, broken: float, tau_u: float,
               tau_r: float, wu: float, wr: float, th_u: float, th_r: float, span: float, ru: float, rr: float,
               enc_lost_u: float, enc_lost_r: float, stuck: float, counts_u: float, counts_r: float,
               loadcell_n: float, noise: float, t_s: float, hum_phase: float, drift_bias_n: float
               ) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float]:
    """Advance one tick and measure; returns ``(τ_u, τ_r, ω_u, ω_r, θ_u, θ_r, s, R_u, R_r, counts_u,
    counts_r, y)``. ``stick_extra_*`` is the holding brake's torque when engaged (else 0)."""
    lim = c[C_TLIM]
    cmd_u = (-lim if tau_u_cmd < -lim else (lim if tau_u_cmd > lim else tau_u_cmd)) * power_u
    cmd_r = (-lim if tau_r_cmd < -lim else (lim if tau_r_cmd > lim else tau_r_cmd)) * power_r
    k_eff = c[C_KS] * (1.0 - broken)
    half_c = c[C_HALFC] * (1.0 - broken)
    stick_u = c[C_CU] + stick_extra_u
    stick_r = c[C_CR] + stick_extra_r
    alpha = c[C_ALPHA]
    jcu, jcr, mat, cr4, b_u, b_r = c[C_JCU], c[C_JCR], c[C_MAT], c[C_CR4], c[C_BU], c[C_BR]
    inv_len, core = c[C_INVL], c[C_CORE]
    for _ in range(n_sub):
        tau_u = tau_u + (cmd_u - tau_u) * alpha
        tau_r = tau_r + (cmd_r - tau_r) * alpha
        tension = 0.0 if span < 0.0 else span
        ru2 = ru * ru
        rr2 = rr * rr
        j_u = jcu + mat * (ru2 * ru2 - cr4)
        j_r = jcr + mat * (rr2 * rr2 - cr4)
        wu = wu + h * (tau_u - b_u * wu + tension * ru) / j_u
        wr = wr + h * (tau_r - b_r * wr - tension * rr) / j_r
        a = abs(wu) - h * stick_u / j_u
        wu = math.copysign(0.0 if a < 0.0 else a, wu)
        a = abs(wr) - h * stick_r / j_r
        wr = math.copysign(0.0 if a < 0.0 else a, wr)
        vu = ru * wu
        vr = rr * wr
        v_take = (0.0 if vr < 0.0 else vr) + (0.0 if -vu < 0.0 else -vu)
        span = span + h * (k_eff * (vr - vu) - v_take * tension * inv_len)
        th_u = th_u + h * wu
        th_r = th_r + h * wr
        a = ru - half_c * h * wu
        ru = core if core > a else a
        a = rr + half_c * h * wr
        rr = core if core > a else a
    span = span * (1.0 - broken)
    # --- measure (model.measure) ----------------------------------------------------------------
    k = c[C_KCNT]
    if not enc_lost_u > 0.5:
        counts_u = float(math.floor(th_u * k))
    if not enc_lost_r > 0.5:
        counts_r = float(math.floor(th_r * k))
    tension = (0.0 if span < 0.0 else span) * (1.0 - broken)
    y = (c[C_LCG] * tension + c[C_NOISE] * noise + c[C_VIB] * (math.sin(th_u) + math.sin(th_r))
         + c[C_HUM] * math.sin(TWO_PI * c[C_HUMHZ] * t_s + hum_phase) + drift_bias_n)
    lsb, full = c[C_LSB], c[C_FULL]
    y = float(math.floor(y / lsb + 0.5)) * lsb
    y = -full if y < -full else (full if y > full else y)
    if not stuck > 0.5:
        loadcell_n = y
    return tau_u, tau_r, wu, wr, th_u, th_r, span, ru, rr, counts_u, counts_r, loadcell_n


def warm_up() -> None:
    """Compile :func:`plant_tick` (or load it from numba's cache) outside any timed loop."""
    if plant_tick.signatures:
        return
    c = plant_constants(resolve([P.PlantParams()], 5e-4, FloatOps), P.SensorParams())
    plant_tick(c, 2, 5e-4, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.05,
               0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
