"""The one small interface every plant sits behind: the simulator and the QUANSER card alike.

A control tick is ``sample = plant.sense()`` → compute → ``plant.actuate(tau_u, tau_r)``. ``sense``
returns what the hardware gives: raw encoder counts (10,000 per revolution, X4) and the load-cell
reading converted to newtons by its calibration. ``actuate`` applies the torque commands for the
next period (zero-order hold); on the simulator it also advances the physics by one tick, on the
card the next ``sense`` blocks on the hardware clock. ``zero_outputs`` and ``close`` leave both drive
commands at zero on every path, including exceptions.

A simulated plant also gives its truth (``truth()``: true tension, speeds and radii — what metrics are
measured on and a controller never reads) and its state record (``kernel_state()``), which the fused
tick kernel steps with the same physics kernel as ``actuate``; real hardware returns ``None`` for
both and is driven through ``sense``/``actuate`` only.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from control_core.plant.faults import FaultSpec


@dataclass(slots=True)
class Sample:
    """One tick's measurements.

    Attributes:
        t_s: plant time of the measurement [s].
        counts_u, counts_r: encoder counts since start (X4, 10,000 per rev, unwrapped).
        loadcell_n: load-cell reading after calibration [N].
    """

    t_s: float
    counts_u: int
    counts_r: int
    loadcell_n: float


class Plant(ABC):
    """A plant with torque inputs and count / load-cell outputs at a fixed tick ``dt_s``."""

    dt_s: float
    #: whether ``inject_fault`` works (simulator only; real hardware refuses)
    supports_fault_injection: bool = False

    @abstractmethod
    def sense(self) -> Sample:
        """Measurements at the start of the current tick."""

    @abstractmethod
    def actuate(self, tau_u_n_m: float, tau_r_n_m: float) -> None:
        """Apply the drive torque commands [N·m] until the next tick."""

    @abstractmethod
    def zero_outputs(self) -> None:
        """Drive commands to zero now (safe state)."""

    def truth(self) -> Any:
        """The simulator's truth (``plant.model.Truth``); ``None`` on real hardware."""
        return None

    def kernel_state(self) -> Any:
        """The plant's ``PLANT_DTYPE`` record array for the fused tick kernel; ``None`` on real hardware."""
        return None

    def refill_noise(self) -> None:  # noqa: B027 — a no-op for plants without a kernel state
        """Draw the next noise block into ``kernel_state()`` (after the kernel used the last one up)."""

    def change_roll(self, roll: str, radius_m: float) -> None:  # noqa: B027 — real rolls are changed by hand
        """A roll change (doff or new supply roll) of ``roll`` with its measured radius [m]: on the
        simulator the roll is replaced; on real hardware the operator has changed it."""

    def inject_fault(self, spec: FaultSpec) -> None:
        """Schedule a fault (simulator only)."""
        from control_core.errors import InterlockError

        raise InterlockError(f"fault injection is not possible on {type(self).__name__}: it is real hardware")

    def close(self) -> None:
        """Release the plant; outputs are left at zero."""
        self.zero_outputs()

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
