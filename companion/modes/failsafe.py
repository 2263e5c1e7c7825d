"""What direct mode commands while it has no state (pure): there is no feedback to fly
on, so hold the attitude by giving every motor the same *effective* thrust (no torque,
with ρ̂ compensated) at the last hover lift, then, after `hold_s`, descend on a reduced
lift. Offboard mode has an autopilot underneath and instead stops streaming."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FailsafeConfig:
    link_timeout_s: float = 0.5  # no state for this long → failsafe
    hold_s: float = 2.0  # level hold at hover lift, then descend
    descent_lift: float = 0.92  # fraction of hover lift while descending (≈ 0.8 m/s² down)
    resend_s: float = 0.02  # failsafe commands are sent this often while waiting


def failsafe_thrusts(lift_n: float, rho_hat: list[float], f_max: float, elapsed_s: float,
                     cfg: FailsafeConfig) -> list[float]:  # fmt: skip
    """Motor thrusts (N): equal ρ̂_i f_i summing to the hover lift (or the descent lift)."""
    lift = lift_n * (1.0 if elapsed_s <= cfg.hold_s else cfg.descent_lift)
    rho = [r if math.isfinite(r) and r > 0.05 else 0.05 for r in rho_hat]
    f = [lift / 4.0 / r for r in rho]
    return [min(max(x, 0.0), f_max) for x in f]
