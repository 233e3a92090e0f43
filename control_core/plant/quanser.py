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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from control_core.errors import ConfigError, PlantIOError
from control_core.params import (
    CONTROL_DT_S,
    ENCODER_COUNTS_PER_REV,
    LOADCELL_MAX_N,
    SPEED_LIMIT_RAD_S,
    TORQUE_LIMIT_N_M,
)
from control_core.plant.base import Plant, Sample

SDK_MISSING_MESSAGE = (
    "the Quanser HIL SDK (the `quanser` Python package) is not installed: it comes with Quanser's "
    "installer (HIL SDK or QUARC), not from PyPI. Install it on the machine wired to the card, or run "
    "on the simulated plant (--plant sim)."
)
#: samples for ``task_start`` when the SDK predates ``HIL.INFINITE`` (24.8 days at 1 kHz)
FALLBACK_TASK_SAMPLES = 2**31 - 1


class HilCard(Protocol):
    """The part of ``quanser.hardware.HIL`` the adapter uses (same names and argument order)."""

    def open(self, card_type: str, card_identifier: str) -> None: ...
    def close(self) -> None: ...
    def set_encoder_quadrature_mode(self, channels: Any, num_channels: int, modes: Any) -> None: ...
    def set_encoder_counts(self, channels: Any, num_channels: int, counts: Any) -> None: ...
    def set_analog_output_ranges(self, channels: Any, num_channels: int, minima: Any,
                                 maxima: Any) -> None: ...
    def write_analog(self, channels: Any, num_channels: int, buffer: Any) -> None: ...
    def watchdog_set_analog_expiration_state(self, channels: Any, num_channels: int,
                                             voltages: Any) -> None: ...
    def watchdog_start(self, timeout: float) -> None: ...
    def watchdog_reload(self) -> bool: ...
    def watchdog_is_expired(self) -> bool: ...
    def watchdog_clear(self) -> None: ...
    def watchdog_stop(self) -> None: ...
    def task_create_reader(self, samples_in_buffer: int, analog_channels: Any, num_analog_channels: int,
                           encoder_channels: Any, num_encoder_channels: int, digital_channels: Any,
                           num_digital_channels: int, other_channels: Any,
                           num_other_channels: int) -> Any: ...
    def task_start(self, task: Any, clock: int, frequency: float, num_samples: int) -> None: ...
    def task_read(self, task: Any, num_samples: int, analog_buffer: Any, encoder_buffer: Any,
                  digital_buffer: Any, other_buffer: Any) -> int: ...
    def task_stop(self, task: Any) -> None: ...
    def task_delete(self, task: Any) -> None: ...


@dataclass(frozen=True)
class HilSdk:
    """What the adapter takes from ``quanser.hardware`` (a fake in tests).

    Attributes
    ----------
    card_factory : callable
        Makes an unopened card object (``HIL``).
    error_type : type
        The SDK's exception (``HILError``: ``error_code``, ``get_error_message()``).
    quadrature_x4 : int
        ``EncoderQuadratureMode.X4`` (4).
    infinite_samples : int
        ``HIL.INFINITE``: the ``task_start`` sample count that runs until ``task_stop``.
    """

    card_factory: Callable[[], HilCard]
    error_type: type[Exception]
    quadrature_x4: int = 4
    infinite_samples: int = FALLBACK_TASK_SAMPLES


def load_quanser_sdk() -> HilSdk:
    """Import ``quanser.hardware`` now (never at module import).

    Returns
    -------
    HilSdk
        ``HIL``, ``HILError``, ``EncoderQuadratureMode.X4`` and ``HIL.INFINITE`` of the installed SDK.

    Raises
    ------
    PlantIOError
        The SDK is not installed (``SDK_MISSING_MESSAGE``) or its native library cannot be loaded.
    """
    try:
        from quanser.hardware import HIL, EncoderQuadratureMode, HILError
    except ImportError as exc:
        raise PlantIOError(SDK_MISSING_MESSAGE) from exc
    except OSError as exc:  # the package is there but its native HIL library is not loadable
        raise PlantIOError(
            f"the Quanser HIL SDK is installed but its native library could not be loaded: {exc}") from exc
    return HilSdk(card_factory=HIL, error_type=HILError, quadrature_x4=int(EncoderQuadratureMode.X4),
                  infinite_samples=int(getattr(HIL, "INFINITE", FALLBACK_TASK_SAMPLES)))


# --- pure conversions --------------------------------------------------------------------------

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


# --- configuration ----------------------------------------------------------------------------

@dataclass(frozen=True)
class QuanserConfig:
    """Machine settings of the QPIDe card and its wiring (SI units; volts at the card's terminals).

    Validated on construction: a bad value raises ``ConfigError`` naming the field, value and limit.

    Attributes
    ----------
    board_type, board_id : str
        HIL card type and identifier ("qpid_e", "0").
    encoder_channel_u, encoder_channel_r : int
        Encoder inputs of the unwinder and the rewinder.
    analog_out_channel_u, analog_out_channel_r : int
        Analog outputs wired to the two torque-mode drives.
    loadcell_channel : int
        Analog input of the load-cell amplifier.
    sample_rate_hz : float
        Hardware-clocked sample rate [Hz]; ``dt_s = 1/sample_rate_hz``.
    clock : int
        HIL clock of the reader task (0 = HARDWARE_CLOCK_0; on the QPIDe clock 1 is the watchdog).
    task_buffer_samples : int
        Reader task buffer [samples]; a loop this many samples late gets a buffer-overflow error.
    volts_per_n_m_u, volts_per_n_m_r : float
        Drive torque-mode calibration ``V = k·τ`` [V/(N·m)]; ±10 V ↔ ±0.96 N·m gives 10.4167.
    drive_sign_u, drive_sign_r : int
        +1 or −1, so that a positive torque drives the line forward.
    encoder_sign_u, encoder_sign_r : int
        +1 or −1, so that forward motion counts up.
    loadcell_v1, loadcell_n1, loadcell_v2, loadcell_n2 : float
        Two-point calibration: amplifier output [V] at two known loads [N]; ``N = a·V + b``.
    output_limit_v : float
        Clamp of the drive command voltages [V] (≤ 10 V, the card's range).
    analog_output_range_v : float or None
        If set, the outputs are programmed to ±this range at open [V]; else the card default.
    watchdog_timeout_s : float
        Card watchdog timeout [s]: both outputs go to 0 V when not reloaded within it.
    counts_per_rev : int
        Encoder counts per revolution in X4 (2500 ppr × 4).
    encoder_counter_bits : int
        Width of the card's encoder counters (24 on the QPIDe).
    """

    board_type: str = "qpid_e"
    board_id: str = "0"
    encoder_channel_u: int = 0
    encoder_channel_r: int = 1
    analog_out_channel_u: int = 0
    analog_out_channel_r: int = 1
    loadcell_channel: int = 0
    sample_rate_hz: float = 1.0 / CONTROL_DT_S
    clock: int = 0
    task_buffer_samples: int = 100
    volts_per_n_m_u: float = 10.0 / TORQUE_LIMIT_N_M
    volts_per_n_m_r: float = 10.0 / TORQUE_LIMIT_N_M
    drive_sign_u: int = 1
    drive_sign_r: int = 1
    encoder_sign_u: int = 1
    encoder_sign_r: int = 1
    loadcell_v1: float = 0.0
    loadcell_n1: float = 0.0
    loadcell_v2: float = 10.0
    loadcell_n2: float = LOADCELL_MAX_N
    output_limit_v: float = 10.0
    analog_output_range_v: float | None = None
    watchdog_timeout_s: float = 0.1
    counts_per_rev: int = ENCODER_COUNTS_PER_REV
    encoder_counter_bits: int = 24

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ConfigError:
            return ConfigError(f"{name}: {getattr(self, name)!r} is outside the allowed range {allowed}")

        def real(name: str) -> float:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise bad(name, "(a finite number)")
            return float(v)

        for name in ("board_type", "board_id"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise bad(name, "(a non-empty string)")
        for name in ("encoder_channel_u", "encoder_channel_r", "analog_out_channel_u",
                     "analog_out_channel_r", "loadcell_channel", "clock"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 64:
                raise bad(name, "0 ≤ channel < 64 (an integer)")
        if self.encoder_channel_u == self.encoder_channel_r:
            raise bad("encoder_channel_r", f"≠ encoder_channel_u = {self.encoder_channel_u}")
        if self.analog_out_channel_u == self.analog_out_channel_r:
            raise bad("analog_out_channel_r", f"≠ analog_out_channel_u = {self.analog_out_channel_u}")
        if not 1.0 <= real("sample_rate_hz") <= 10_000.0:
            raise bad("sample_rate_hz", "1 ≤ sample_rate_hz ≤ 10000 Hz")
        if not isinstance(self.task_buffer_samples, int) or not 1 <= self.task_buffer_samples <= 1_000_000:
            raise bad("task_buffer_samples", "1 ≤ task_buffer_samples ≤ 1000000 (an integer)")
        for name in ("volts_per_n_m_u", "volts_per_n_m_r"):
            if not 0.0 < real(name) <= 1000.0:
                raise bad(name, "0 < k ≤ 1000 V/(N·m)")
        for name in ("drive_sign_u", "drive_sign_r", "encoder_sign_u", "encoder_sign_r"):
            if getattr(self, name) not in (-1, 1) or isinstance(getattr(self, name), bool):
                raise bad(name, "{−1, +1}")
        for name in ("loadcell_v1", "loadcell_n1", "loadcell_v2", "loadcell_n2"):
            real(name)
        if abs(self.loadcell_v2 - self.loadcell_v1) < 0.1:
            raise bad("loadcell_v2", f"|loadcell_v2 − loadcell_v1| ≥ 0.1 V, loadcell_v1 = {self.loadcell_v1}")
        if not 0.0 < real("output_limit_v") <= 10.0:
            raise bad("output_limit_v", "0 < output_limit_v ≤ 10 V")
        if self.analog_output_range_v is not None and not (
                self.output_limit_v <= real("analog_output_range_v") <= 10.0):
            raise bad("analog_output_range_v", f"output_limit_v = {self.output_limit_v} ≤ range ≤ 10 V")
        min_timeout_s = 10.0 / self.sample_rate_hz
        if not min_timeout_s <= real("watchdog_timeout_s") <= 1.0:
            raise bad("watchdog_timeout_s", f"{min_timeout_s:g} s (10 samples) ≤ watchdog_timeout_s ≤ 1 s")
        if not isinstance(self.counts_per_rev, int) or not 1 <= self.counts_per_rev <= 10_000_000:
            raise bad("counts_per_rev", "1 ≤ counts_per_rev ≤ 10000000 (an integer)")
        if self.encoder_counter_bits not in (16, 24, 32):
            raise bad("encoder_counter_bits", "{16, 24, 32}")
        max_counts_per_sample = SPEED_LIMIT_RAD_S / (2 * math.pi) * self.counts_per_rev / self.sample_rate_hz
        if max_counts_per_sample >= 1 << (self.encoder_counter_bits - 2):
            raise bad("encoder_counter_bits",
                      f"2^(bits−2) > {max_counts_per_sample:.0f} counts per sample at full speed")

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate_hz

    @property
    def loadcell_gain_n_per_v(self) -> float:
        """``a`` of the load-cell line ``N = a·V + b`` [N/V]."""
        return two_point_line(self.loadcell_v1, self.loadcell_n1, self.loadcell_v2, self.loadcell_n2)[0]

    @property
    def loadcell_offset_n(self) -> float:
        """``b`` of the load-cell line ``N = a·V + b`` [N]."""
        return two_point_line(self.loadcell_v1, self.loadcell_n1, self.loadcell_v2, self.loadcell_n2)[1]


def _describe(exc: BaseException) -> str:
    """``HILError`` text: its message and code when the SDK can give them, else ``repr``."""
    code = getattr(exc, "error_code", None)
    getter = getattr(exc, "get_error_message", None)
    try:
        message = str(getter()) if callable(getter) else str(exc) or type(exc).__name__
    except Exception:  # the SDK could not look the message up
        message = str(exc) or type(exc).__name__
    return f"{message} (HIL error {code})" if code is not None else f"{type(exc).__name__}: {message}"


# --- the plant --------------------------------------------------------------------------------

class QuanserPlant(Plant):
    """The line on a QPIDe card: open, armed and sampling from construction until ``close``.

    The first ``sense`` must follow construction within ``watchdog_timeout_s``, and the loop must then
    call ``actuate`` (or ``zero_outputs``) every sample: both reload the card watchdog.

    Parameters
    ----------
    config : QuanserConfig, optional
        Machine settings (defaults: the QPIDe of DESIGN.md at 1 kHz).
    sdk : HilSdk, optional
        The HIL API; ``load_quanser_sdk()`` when omitted, a fake in tests.

    Attributes
    ----------
    config : QuanserConfig
        The machine settings.
    dt_s : float
        Sample period of the card's clock [s].
    watchdog_hardware : bool
        True when the card watchdog is armed with 0 V expiration states on both drive outputs.
    watchdog_message : str
        One line for the start-up log: whether the card watchdog is armed, and if not, why.

    Raises
    ------
    PlantIOError
        The SDK is missing, or a HIL call failed while opening (the card is then closed again).
    """

    supports_fault_injection = False

    def __init__(self, config: QuanserConfig | None = None, *, sdk: HilSdk | None = None) -> None:
        self.config = cfg = config if config is not None else QuanserConfig()
        self.dt_s = cfg.dt_s
        self.watchdog_hardware = False
        self.watchdog_message = "card watchdog not armed: the card was not opened"
        self._name = f"{cfg.board_type} #{cfg.board_id}"
        self._closed = False
        self._card: HilCard | None = None
        self._card_open = False
        self._task: Any = None
        self._task_started = False
        self._watchdog_running = False
        self._sdk = sdk if sdk is not None else load_quanser_sdk()
        self._hil_error: type[Exception] = self._sdk.error_type
        # channel lists and buffers in the C types of the HIL API, allocated once
        self._enc_ch = np.array([cfg.encoder_channel_u, cfg.encoder_channel_r], dtype=np.uint32)
        self._ao_ch = np.array([cfg.analog_out_channel_u, cfg.analog_out_channel_r], dtype=np.uint32)
        self._ai_ch = np.array([cfg.loadcell_channel], dtype=np.uint32)
        self._ai_buf = np.zeros(1, dtype=np.float64)
        self._enc_buf = np.zeros(2, dtype=np.int32)
        self._ao_buf = np.zeros(2, dtype=np.float64)
        self._zero_v = np.zeros(2, dtype=np.float64)  # never written to: the safe command
        # encoder unwrapping: last raw reading and the running count, per axis
        self._raw_u = self._raw_r = 0
        self._count_u = self._count_r = 0
        self._n_samples = 0
        self._lc_a, self._lc_b = cfg.loadcell_gain_n_per_v, cfg.loadcell_offset_n
        try:
            self._open()
        except BaseException as exc:
            try:
                self.close()
            except BaseException as close_exc:
                exc.add_note(f"closing after the failed open also failed: {close_exc}")
            raise

    # --- life cycle ---------------------------------------------------------------------------

    def _hil(self, step: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except self._hil_error as exc:
            raise PlantIOError(f"{self._name}: {step} failed: {_describe(exc)}") from exc

    def _open(self) -> None:
        cfg, sdk = self.config, self._sdk
        card = self._card = sdk.card_factory()
        self._hil("open", card.open, cfg.board_type, cfg.board_id)
        self._card_open = True
        self._hil("set_encoder_quadrature_mode", card.set_encoder_quadrature_mode, self._enc_ch, 2,
                  np.full(2, sdk.quadrature_x4, dtype=np.int32))
        self._hil("set_encoder_counts", card.set_encoder_counts, self._enc_ch, 2, np.zeros(2, dtype=np.int32))
        if cfg.analog_output_range_v is not None:
            r = float(cfg.analog_output_range_v)
            self._hil("set_analog_output_ranges", card.set_analog_output_ranges, self._ao_ch, 2,
                      np.full(2, -r, dtype=np.float64), np.full(2, r, dtype=np.float64))
        self._hil("write_analog", card.write_analog, self._ao_ch, 2, self._zero_v)
        self._arm_watchdog(card)
        self._task = self._hil("task_create_reader", card.task_create_reader, cfg.task_buffer_samples,
                               self._ai_ch, 1, self._enc_ch, 2, None, 0, None, 0)
        self._hil("task_start", card.task_start, self._task, cfg.clock, float(cfg.sample_rate_hz),
                  sdk.infinite_samples)
        self._task_started = True

    def _arm_watchdog(self, card: HilCard) -> None:
        """Arm the card watchdog with 0 V on both drive outputs, or record why it is not armed."""
        cfg = self.config
        try:
            card.watchdog_set_analog_expiration_state(self._ao_ch, 2, self._zero_v)
        except self._hil_error as exc:
            self.watchdog_message = (
                f"card watchdog NOT armed: {self._name} refused the 0 V analog expiration state "
                f"({_describe(exc)}); relying on the software watchdog alone")
            return
        try:
            card.watchdog_start(float(cfg.watchdog_timeout_s))
        except self._hil_error as exc:
            self.watchdog_message = (f"card watchdog NOT armed: {self._name} refused watchdog_start "
                                     f"({_describe(exc)}); relying on the software watchdog alone")
            return
        self._watchdog_running = self.watchdog_hardware = True
        self.watchdog_message = (f"card watchdog armed: {self._name} sets both drive outputs to 0 V if "
                                 f"not reloaded within {cfg.watchdog_timeout_s:g} s")

    def close(self) -> None:
        """Zero both outputs, stop the watchdog, stop and delete the task, close the card.

        Idempotent. Every step runs even when an earlier one fails or is interrupted; failures are
        raised afterwards as one ``PlantIOError`` (a KeyboardInterrupt is re-raised as itself). If
        0 V cannot be written, the card watchdog is left running so it still zeroes the outputs.
        """
        if self._closed:
            return
        self._closed = True
        card, zeroed = self._card, [False]
        steps = self._shutdown_steps(card, zeroed) if card is not None and self._card_open else []
        failures: list[tuple[str, BaseException]] = []
        _run_all(steps, failures)
        self._card, self._task, self._card_open, self._task_started = None, None, False, False
        if not failures:
            return
        text = "; ".join(f"{name}: {_describe(exc)}" for name, exc in failures)
        if not zeroed[0]:
            text += ("; the drive outputs may NOT be at 0 V (card watchdog left armed: check the drives)"
                     if self._watchdog_running else "; the drive outputs may NOT be at 0 V: check the drives")
        interrupt = next((exc for _, exc in failures if not isinstance(exc, Exception)), None)
        if interrupt is not None:
            interrupt.add_note(f"{self._name}: interrupted while closing: {text}")
            raise interrupt
        raise PlantIOError(f"{self._name}: closing failed: {text}") from failures[0][1]

    def _shutdown_steps(self, card: HilCard, zeroed: list[bool]) -> list[tuple[str, Callable[[], object]]]:
        """The steps of ``close`` in order; ``zero`` sets ``zeroed[0]`` when 0 V was written."""
        task = self._task

        def zero() -> None:
            self._write_zero_at_close(card)
            zeroed[0] = True

        def stop_watchdog() -> None:
            if zeroed[0]:  # otherwise leave it running: on expiry the card sets the outputs to 0 V
                card.watchdog_stop()
                self._watchdog_running = False

        steps: list[tuple[str, Callable[[], object]]] = [("write_analog 0 V", zero)]
        if self._watchdog_running:
            steps.append(("watchdog_stop", stop_watchdog))
        if self._task_started:
            steps.append(("task_stop", lambda: card.task_stop(task)))
        if task is not None:
            steps.append(("task_delete", lambda: card.task_delete(task)))
        steps.append(("close", card.close))
        return steps

    def _write_zero_at_close(self, card: HilCard) -> None:
        try:
            card.write_analog(self._ao_ch, 2, self._zero_v)
        except self._hil_error:
            if not (self._watchdog_running and self._watchdog_has_expired(card)):
                raise
            # an expired card watchdog already holds both outputs at their 0 V expiration state

    @staticmethod
    def _watchdog_has_expired(card: HilCard) -> bool:
        try:
            return bool(card.watchdog_is_expired())
        except Exception:
            return False

    def __enter__(self) -> QuanserPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        in_flight = exc[1] if len(exc) > 1 and isinstance(exc[1], BaseException) else None
        try:
            self.close()
        except PlantIOError as close_exc:
            if in_flight is None:
                raise
            in_flight.add_note(f"and then close() failed: {close_exc}")

    # --- the tick -----------------------------------------------------------------------------

    def sense(self) -> Sample:
        """Wait for the card's next sample and return it (encoder counts unwrapped, load cell in N).

        ``counts = sign·Σ unwrap_delta(raw_k, raw_{k−1})`` from zero at open; ``loadcell_n = a·V + b``;
        ``t_s = k·dt_s`` for the k-th sample (k = 0 first).
        """
        card = self._card
        if card is None or self._closed:
            raise PlantIOError(f"{self._name} is closed")
        try:
            if card.task_read(self._task, 1, self._ai_buf, self._enc_buf, None, None) < 1:
                raise PlantIOError(f"{self._name}: task_read returned no sample: the reader task has stopped")
        except self._hil_error as exc:
            err = PlantIOError(f"{self._name}: task_read failed: {_describe(exc)}")
            self._zero_after_failure(err)
            raise err from exc
        except BaseException as exc:
            self._zero_after_failure(exc)
            raise
        cfg = self.config
        raw_u, raw_r = int(self._enc_buf[0]), int(self._enc_buf[1])
        self._count_u += unwrap_delta(raw_u, self._raw_u, cfg.encoder_counter_bits)
        self._count_r += unwrap_delta(raw_r, self._raw_r, cfg.encoder_counter_bits)
        self._raw_u, self._raw_r = raw_u, raw_r
        t_s = self._n_samples * self.dt_s
        self._n_samples += 1
        return Sample(t_s=t_s, counts_u=cfg.encoder_sign_u * self._count_u,
                      counts_r=cfg.encoder_sign_r * self._count_r,
                      loadcell_n=self._lc_a * float(self._ai_buf[0]) + self._lc_b)

    def actuate(self, tau_u_n_m: float, tau_r_n_m: float) -> None:
        """Reload the card watchdog, then write ``V = clamp(sign·k·τ, ±output_limit_v)`` per drive.

        A non-finite torque, an expired card watchdog or a HIL error writes 0 V and raises.
        """
        card = self._card
        if card is None or self._closed:
            raise PlantIOError(f"{self._name} is closed")
        cfg = self.config
        step = "watchdog_reload"
        try:
            if not (math.isfinite(tau_u_n_m) and math.isfinite(tau_r_n_m)):
                raise PlantIOError(f"{self._name}: refused a non-finite torque command "
                                   f"(tau_u_n_m={tau_u_n_m}, tau_r_n_m={tau_r_n_m})")
            buf = self._ao_buf
            buf[0] = torque_to_volts(tau_u_n_m, cfg.volts_per_n_m_u, cfg.drive_sign_u, cfg.output_limit_v)
            buf[1] = torque_to_volts(tau_r_n_m, cfg.volts_per_n_m_r, cfg.drive_sign_r, cfg.output_limit_v)
            if self._watchdog_running and not card.watchdog_reload():
                raise PlantIOError(self._expired_text())
            step = "write_analog"
            card.write_analog(self._ao_ch, 2, buf)
        except self._hil_error as exc:
            err = PlantIOError(f"{self._name}: {step} failed: {_describe(exc)}")
            self._zero_after_failure(err)
            raise err from exc
        except BaseException as exc:
            self._zero_after_failure(exc)
            raise

    def zero_outputs(self) -> None:
        """Write 0 V to both drives now (reloading the card watchdog); a no-op once closed."""
        card = self._card
        if card is None or self._closed:
            return
        step = "watchdog_reload"
        try:
            if self._watchdog_running and not card.watchdog_reload():
                raise PlantIOError(self._expired_text())
            step = "write_analog"
            card.write_analog(self._ao_ch, 2, self._zero_v)
        except self._hil_error as exc:
            raise PlantIOError(f"{self._name}: zero_outputs: {step} failed: {_describe(exc)}") from exc

    def _zero_after_failure(self, exc: BaseException) -> None:
        """Best-effort 0 V after a failed tick; a failure to do so is noted on ``exc``."""
        card = self._card
        if card is None or not self._card_open:
            return
        try:
            card.write_analog(self._ao_ch, 2, self._zero_v)
        except Exception as zero_exc:
            exc.add_note(f"{self._name}: the drive outputs could not be set to 0 V afterwards: "
                         f"{_describe(zero_exc)}")

    def _expired_text(self) -> str:
        return (f"{self._name}: the card watchdog has expired (no reload within "
                f"{self.config.watchdog_timeout_s:g} s): the card holds both drive outputs at 0 V and "
                "refuses writes until clear_watchdog()")

    # --- watchdog state -------------------------------------------------------------------------

    @property
    def watchdog_expired(self) -> bool:
        """Whether the card watchdog has expired (always False when it is not armed)."""
        card = self._card
        if card is None or not self._watchdog_running:
            return False
        return bool(self._hil("watchdog_is_expired", card.watchdog_is_expired))

    def clear_watchdog(self) -> None:
        """Leave the expired state (``watchdog_clear``) and write 0 V at once, e.g. on a line reset."""
        card = self._card
        if card is None or self._closed:
            raise PlantIOError(f"{self._name} is closed")
        self._hil("watchdog_clear", card.watchdog_clear)
        self._hil("write_analog", card.write_analog, self._ao_ch, 2, self._zero_v)


def _run_all(steps: list[tuple[str, Callable[[], object]]],
             failures: list[tuple[str, BaseException]]) -> None:
    """Run every step, each in the ``finally`` of the one before, collecting what each raised."""
    if not steps:
        return
    (name, fn), rest = steps[0], steps[1:]
    try:
        try:
            fn()
        except BaseException as exc:
            failures.append((name, exc))
    finally:
        _run_all(rest, failures)
