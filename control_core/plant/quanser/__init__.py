"""The QUANSER QPIDe card behind the ``Plant`` interface, through Quanser's HIL Python API.

``quanser`` is not on PyPI (it comes with Quanser's installer), so it is imported lazily by
``load_quanser_sdk`` and every call goes through an injected ``HilSdk``; the tests use a fake card.

Opening (``QuanserPlant.__init__``), in this order::

    open(board_type, board_id)
    set_encoder_quadrature_mode(enc, 2, [X4, X4])      # 2500 ppr × 4 = 10,000 counts/rev
    set_encoder_counts(enc, 2, [0, 0])
    [set_analog_output_ranges(ao, 2, −V, +V)]           # only if analog_output_range_v is set
    write_analog(ao, 2, [0 V, 0 V])
    watchdog_set_analog_expiration_state(ao, 2, [0 V, 0 V])   # refused → no card watchdog
    watchdog_start(watchdog_timeout_s)
    task_create_reader(buffer, ai, 1, enc, 2, None, 0, None, 0)
    task_start(task, clock, sample_rate_hz, INFINITE)

Each tick: ``sense`` blocks in ``task_read`` until the card's clock delivers the next sample (this
paces the loop); ``actuate`` reloads the card watchdog and writes the drive voltages. If the loop
stops for longer than ``watchdog_timeout_s`` the card itself sets both drive inputs to 0 V. If the
card refuses the 0 V expiration state, the watchdog is *not* started (an expiring watchdog with no
expiration state would freeze the outputs at their last value and lock out further writes);
``watchdog_hardware`` is then False and ``watchdog_message`` says so, for the runtime to log at
start-up and rely on its software watchdog alone.

Every exit leaves the drive commands at zero: a failure (or KeyboardInterrupt) inside ``sense`` or
``actuate`` writes 0 V before the exception propagates, and ``close`` (idempotent, also run by the
context manager and by a failed ``__init__``) runs every shutdown step even if earlier ones fail.

HIL calls, buffer types (channels ``uint32``, encoder counts ``int32``, voltages ``float64``) and
return values as in Quanser's ``quanser.hardware.hil`` docstrings and the HIL SDK examples
(``hil_task_read_continuously_example.py``); the QPIDe page of the HIL SDK documentation gives
HARDWARE_CLOCK_0 as the general-purpose 24-bit timebase (HARDWARE_CLOCK_1 is the watchdog counter).

Modules: :mod:`.sdk` (HIL protocol, lazy loader), :mod:`.conversions`, :mod:`.config`,
:mod:`.plant`; everything public is re-exported here.
"""

from control_core.plant.quanser.config import QuanserConfig
from control_core.plant.quanser.conversions import (
    counts_to_rad,
    torque_to_volts,
    two_point_line,
    unwrap_delta,
    volts_to_torque,
)
from control_core.plant.quanser.plant import QuanserPlant
from control_core.plant.quanser.sdk import FALLBACK_TASK_SAMPLES, SDK_MISSING_MESSAGE, HilCard, HilSdk, load_quanser_sdk

__all__ = [
    "FALLBACK_TASK_SAMPLES", "SDK_MISSING_MESSAGE", "HilCard", "HilSdk", "QuanserConfig", "QuanserPlant",
    "counts_to_rad", "load_quanser_sdk", "torque_to_volts", "two_point_line", "unwrap_delta",
    "volts_to_torque",
]
