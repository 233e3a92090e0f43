"""The line on a QPIDe card (``QuanserPlant``); the calls and their order: see the package docstring."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from control_core.errors import PlantIOError
from control_core.plant.base import Plant, Sample
from control_core.plant.quanser.config import QuanserConfig
from control_core.plant.quanser.conversions import torque_to_volts, unwrap_delta
from control_core.plant.quanser.sdk import HilCard, HilSdk, load_quanser_sdk


def _describe(exc: BaseException) -> str:
    """``HILError`` text: its message and code when the SDK can give them, else ``repr``."""
    code = getattr(exc, "error_code", None)
    getter = getattr(exc, "get_error_message", None)
    try:
        message = str(getter()) if callable(getter) else str(exc) or type(exc).__name__
    except Exception:  # the SDK could not look the message up
        message = str(exc) or type(exc).__name__
    return f"{message} (HIL error {code})" if code is not None else f"{type(exc).__name__}: {message}"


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
