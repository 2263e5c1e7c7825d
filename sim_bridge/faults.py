"""Fault schedules ρ_i(t) and disturbance schedules (SPEC §4, §7). Pure functions of t."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_bridge.dynamics import NO_DISTURBANCE, Disturbance

NO_FAULT = (1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class FaultWindow:
    """Motor effectiveness ρ (4 values in [0, 1]) on start_s ≤ t < end_s."""

    start_s: float
    end_s: float
    rho: tuple[float, float, float, float]


@dataclass(frozen=True)
class FaultSchedule:
    windows: tuple[FaultWindow, ...] = ()

    def rho(self, t: float) -> tuple[float, float, float, float]:
        """ρ(t): the last window containing t wins; 1 outside every window."""
        out = NO_FAULT
        for w in self.windows:
            if w.start_s <= t < w.end_s:
                out = w.rho
        return out


@dataclass(frozen=True)
class DisturbanceWindow:
    """A sinusoid A·sin(ω t + φ) + bias on start_s ≤ t < end_s.

    kind "paper": the paper's D on [ż, φ̇, θ̇, ψ̇] (4 values; m/s and rad/s);
    kind "force": world force (3, N); kind "torque": body torque (3, N·m).
    """

    kind: str
    start_s: float
    end_s: float
    amplitude: tuple[float, ...]
    omega_rad_s: float = 1.0
    phase_rad: float = 0.0
    bias: tuple[float, ...] = ()


@dataclass(frozen=True)
class DisturbanceSchedule:
    windows: tuple[DisturbanceWindow, ...] = ()

    def at(self, t: float) -> Disturbance:
        if not self.windows:
            return NO_DISTURBANCE
        hits = [w for w in self.windows if w.start_s <= t < w.end_s]
        if not hits:
            return NO_DISTURBANCE
        if len(hits) == 1 and hits[0].kind == "paper" and not hits[0].bias:  # the paper's case, kept cheap
            w = hits[0]
            sn = math.sin(w.omega_rad_s * t + w.phase_rad)
            a = w.amplitude
            return Disturbance((a[0] * sn, a[1] * sn, a[2] * sn, a[3] * sn))
        acc = {"paper": [0.0] * 4, "force": [0.0] * 3, "torque": [0.0] * 3}
        for wi in hits:
            s = math.sin(wi.omega_rad_s * t + wi.phase_rad)
            tgt = acc[wi.kind]
            for i, ai in enumerate(wi.amplitude):
                tgt[i] += ai * s + (wi.bias[i] if wi.bias else 0.0)
        return Disturbance(tuple(acc["paper"]), tuple(acc["force"]), tuple(acc["torque"]))  # type: ignore[arg-type]
