"""Pure conversions of the adapter: counter unwrap, counts → rad, torque ↔ volts, two-point lines."""

from __future__ import annotations

import math

from control_core.params import (
    ENCODER_COUNTS_PER_REV,
)


def unwrap_delta(raw: int, prev_raw: int, counter_bits: int) -> int:
    """Signed change of a ``counter_bits``-wide hardware counter between two readings.

    ``Δ = ((raw − prev + 2^(b−1)) mod 2^b) − 2^(b−1)``: exact while the true change per reading is
    below half the counter range (2^23 counts for 24 bits, against 500 counts/ms at 3000 rpm). Only
    the low ``b`` bits of the readings matter, so sign-extended and unsigned views give the same Δ.

    Parameters
    ----------
    raw, prev_raw : int
        This and the previous counter reading [counts].
    counter_bits : int
        Width of the hardware counter (24 on the QPIDe, 32 for a full int32).

    Returns
    -------
    int
        The change in counts, in ``[−2^(b−1), 2^(b−1))``; summed, a running count with no wrap.
    """
    half = 1 << (counter_bits - 1)
    return (raw - prev_raw + half) % (1 << counter_bits) - half


def counts_to_rad(counts: int, counts_per_rev: int = ENCODER_COUNTS_PER_REV) -> float:
    """Roll angle ``θ = 2π·counts / counts_per_rev`` [rad] from encoder counts (10,000/rev in X4)."""
    return 2.0 * math.pi * counts / counts_per_rev


def torque_to_volts(tau_n_m: float, volts_per_n_m: float, sign: int, limit_v: float) -> float:
    """Drive command voltage for a torque: ``V = clamp(sign·k·τ, −V_lim, +V_lim)``.

    Parameters
    ----------
    tau_n_m : float
        Torque command [N·m].
    volts_per_n_m : float
        Drive torque-mode calibration ``k`` [V/(N·m)] (±10 V ↔ ±0.96 N·m: 10.4167).
    sign : int
        +1 or −1: wiring sign of the axis.
    limit_v : float
        Output clamp ``V_lim`` [V].

    Returns
    -------
    float
        Command voltage [V].
    """
    v = sign * volts_per_n_m * tau_n_m
    return limit_v if v > limit_v else -limit_v if v < -limit_v else v


def volts_to_torque(v: float, volts_per_n_m: float, sign: int) -> float:
    """Torque the drive makes from a command voltage, ``τ = sign·V/k`` [N·m] (inverse of the above)."""
    return sign * v / volts_per_n_m


def two_point_line(v1: float, n1: float, v2: float, n2: float) -> tuple[float, float]:
    """Two-point calibration: ``(a, b)`` of ``N = a·V + b`` through (V₁, N₁), (V₂, N₂) [N/V, N]."""
    a = (n2 - n1) / (v2 - v1)
    return a, n1 - a * v1
