"""Online roll-radius estimate (PAPER-NOTES 2.4.1), cross-checked by the speed ratio.

Wound-length integral ``R² = R₀² ∓ c·l`` with ``c = t²/(π·W)`` and ``dl = R·dθ`` gives
``2R·dR = ∓c·R·dθ``, i.e. the radius is *linear in roll angle*::

    R_u = R_u0 − (c/2)·θ_u,      R_r = R_r0 + (c/2)·θ_r           [m]

so integrating the wound length from the encoder angle is exact (no velocity-estimate drift) —
the paper's "from motor revolutions and known material thickness" form of the same integral.

Cross-check: at speed, the surface speeds must agree up to the span strain ε = T/(k_s·L_s)::

    ρ = (R̂_u·ω̂_u) / (R̂_r·ω̂_r) − (1 − ε)  → 0

``ratio_residual`` low-passes ρ (time constant ``tau_s``) while both rolls turn faster than
``min_speed_rad_s``; a value beyond a few per cent means the thickness or an initial radius is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from control_core.ops import Ops


@dataclass(frozen=True)
class RadiusModel:
    radius_u0_m: float
    radius_r0_m: float
    half_c_m: float  # c/2 [m per rad]
    core_m: float
    tau_s: float = 2.0
    min_speed_rad_s: float = 2.0

    def radii(self, theta_u: Any, theta_r: Any, ops: Ops) -> tuple[Any, Any]:
        """``(R̂_u, R̂_r)`` from the encoder angles [m], clamped at the core."""
        return (ops.maximum(self.radius_u0_m - self.half_c_m * theta_u, self.core_m),
                ops.maximum(self.radius_r0_m + self.half_c_m * theta_r, self.core_m))

    def ratio_step(self, residual: Any, r_u: Any, w_u: Any, r_r: Any, w_r: Any, strain: Any,
                   dt_s: float, ops: Ops) -> Any:
        """Low-passed speed-ratio residual (dimensionless)."""
        moving = (ops.fabs(w_u) > self.min_speed_rad_s) * (ops.fabs(w_r) > self.min_speed_rad_s)
        vr = r_r * w_r
        safe_vr = ops.where(moving, vr, 1.0)
        rho = ops.where(moving, (r_u * w_u) / safe_vr - (1.0 - strain), 0.0)
        k = dt_s / (self.tau_s + dt_s)
        return residual + moving * k * (rho - residual)
