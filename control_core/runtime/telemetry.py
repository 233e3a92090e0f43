"""The telemetry record the worker publishes once per tick, and the line-state codes.

One record is one tick of the control loop, as a numpy structured dtype (``TELEMETRY_DTYPE``) so that
the shared-memory ring (``control_core.runtime.shm``) can copy it as a fixed-size block of bytes and
the backend can turn a batch of records into columns without a per-record Python loop.

Layout (``align=True``, native byte order, 224 bytes per record):

* ``tick`` — int64, the tick counter of the worker (0, 1, 2, ...; strictly increasing).
* 20 float64 signals in SI units (the unit is in the name); ``tension_true_n`` is the simulator's true
  tension and NaN on hardware.
* ``state`` — int32, a :class:`LineState` code; ``fault_bits`` — uint32, the monitor's fault bit set.
* ``compute_us`` — float32, the compute time of this tick [µs]; ``lateness_us`` — float64, how late
  the tick woke after its deadline [µs] (0 when unpaced).
* ``run_id`` — int64, the run this tick belongs to (0 when no run is active), so a recorder can
  group records by run without racing the command channel.
* appended by the winder functions (docs/WINDER.md): ``radius_r_ratio_m`` — float64, the rewinder
  radius from the speed ratio ``R̂_u·ω_u/(ω_r·(1 ∓ ε))`` (filtered, clamped to [core, full]) beside the
  wound-length estimate ``radius_r_m``; ``wound_length_m`` — float64, the length wound onto the
  rewinder since the run's start (or the roll change) [m]; ``winder_flags`` — uint32, bits of
  ``runtime.kernel.FLAG_*`` (radius mismatch, thread, jog, stop held, category-1 e-stop ramping).

The dtype is a public contract (the backend stores these columns): change it only additively, by
appending fields, and the ring's dtype fingerprint makes a reader built against a different layout
refuse to attach instead of misreading bytes.
"""

from __future__ import annotations

import enum
import zlib
from collections.abc import Sequence
from typing import Final

import numpy as np


class LineState(enum.IntEnum):
    """Line-state code carried in every telemetry record and in the status block."""

    IDLE = 0
    """No run active; torque commands are zero; a start command is accepted."""
    STARTING = 1
    """A run was started: tension is being built up and the speed profile ramps from rest."""
    RUNNING = 2
    """The recipe's tension and speed profile is being tracked."""
    STOPPING = 3
    """A controlled stop: speed ramps down with tension held, then the line returns to IDLE."""
    TRIPPED = 4
    """The safety gate latched a trip (monitor, interlock, e-stop, watchdog): zero torque until reset."""
    FAULTED_WORKER = 5
    """The worker itself failed (exception in the tick, deadline misses, lost supervisor); zero torque."""


FLOAT64_FIELDS: Final[tuple[str, ...]] = (
    "t_s",
    "tension_meas_n",
    "tension_est_n",
    "tension_ref_n",
    "tension_true_n",
    "omega_u_rad_s",
    "omega_r_rad_s",
    "omega_u_ref_rad_s",
    "omega_r_ref_rad_s",
    "tau_u_n_m",
    "tau_r_n_m",
    "radius_u_m",
    "radius_r_m",
    "line_speed_ref_m_s",
    "residual_tension_n",
    "residual_omega_u_rad_s",
    "residual_omega_r_rad_s",
    "threshold_tension_n",
    "threshold_omega_u_rad_s",
    "threshold_omega_r_rad_s",
)

TELEMETRY_DTYPE: Final[np.dtype[np.void]] = np.dtype(
    [("tick", np.int64)]
    + [(name, np.float64) for name in FLOAT64_FIELDS]
    + [
        ("state", np.int32),
        ("fault_bits", np.uint32),
        ("compute_us", np.float32),
        ("lateness_us", np.float64),
        ("run_id", np.int64),
        ("radius_r_ratio_m", np.float64),
        ("wound_length_m", np.float64),
        ("winder_flags", np.uint32),
    ],
    align=True,
)
"""One tick of telemetry; see the module docstring for the layout."""

FIELDS: Final[tuple[str, ...]] = (*FLOAT64_FIELDS, "compute_us", "lateness_us")
"""The floating-point columns of a record, in layout order (the backend's signal columns)."""

INTEGER_FIELDS: Final[tuple[str, ...]] = ("tick", "state", "fault_bits", "run_id")
"""The integer columns of a record."""

WINDER_FIELDS: Final[tuple[str, ...]] = ("radius_r_ratio_m", "wound_length_m", "winder_flags")
"""The winder's columns, appended after ``run_id`` (not frame signals: ``GET /line`` shows them)."""


def dtype_fingerprint(dtype: np.dtype[np.void]) -> int:
    """A 32-bit fingerprint of a structured dtype (names, formats, offsets, item size).

    Stored in the ring header so that a reader refuses a ring written with another record layout.
    """
    fields = dtype.fields
    if fields is None:
        raise TypeError("dtype_fingerprint needs a structured dtype")
    parts = [f"{name}:{fields[name][0].str}:{fields[name][1]}" for name in dtype.names or ()]
    parts.append(f"itemsize={dtype.itemsize}")
    return zlib.crc32(";".join(parts).encode("ascii"))


def empty_records(n: int) -> np.ndarray:
    """``n`` zeroed telemetry records (``tension_true_n`` set to NaN, state IDLE)."""
    records = np.zeros(n, dtype=TELEMETRY_DTYPE)
    records["tension_true_n"] = np.nan
    return records


def concat_records(chunks: Sequence[np.ndarray]) -> np.ndarray:
    """Telemetry record arrays (``TELEMETRY_DTYPE``, or any one structured dtype) joined in order, as one new
    array.

    Equal to ``np.concatenate(chunks)``, without its per-field dtype promotion of structured arrays (tens of
    microseconds a chunk, the recorder's main cost when it joins hundreds of small reads): the records are
    joined as opaque ``V<itemsize>`` items and viewed back. Chunks of different dtypes are left to
    ``np.concatenate``."""
    if not chunks:
        return np.zeros(0, TELEMETRY_DTYPE)
    if len(chunks) == 1:
        return np.ascontiguousarray(chunks[0])
    dtype = chunks[0].dtype
    if any(c.dtype != dtype for c in chunks):
        return np.concatenate(chunks)
    void = np.dtype((np.void, dtype.itemsize))
    return np.concatenate([np.ascontiguousarray(c).view(void) for c in chunks]).view(dtype)
