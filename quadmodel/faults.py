"""Fault schedules ρ_i(t) and disturbance schedules (SPEC §4, §7). Pure functions of t."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from quadmodel.xmath import anyof, both, either, where


@dataclass(slots=True)
class Disturbance:
    """Disturbance inputs held over one step: the paper's D (4, on [ż, φ̇, θ̇, ψ̇]),
    a world force (N) and a body torque (N·m)."""

    D: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __init__(self, D: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                 force: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 torque: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:  # fmt: skip
        self.D = D
        self.force = force
        self.torque = torque


NO_DISTURBANCE: Final = Disturbance()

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
        r0 = r1 = r2 = r3 = 1.0
        for w in self.windows:
            on = both(w.start_s <= t, t < w.end_s)
            rho = w.rho
            r0, r1, r2, r3 = where(on, rho[0], r0), where(on, rho[1], r1), where(on, rho[2], r2), where(on, rho[3], r3)
        return (r0, r1, r2, r3)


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
        for w in self.windows:  # most of a flight is outside every window: nothing to build
            if anyof(both(w.start_s <= t, t < w.end_s)):
                break
        else:
            return NO_DISTURBANCE
        hit = False
        acc = {"paper": [0.0] * 4, "force": [0.0] * 3, "torque": [0.0] * 3}
        for w in self.windows:
            on = both(w.start_s <= t, t < w.end_s)
            if not anyof(on):
                continue
            hit = either(hit, on)
            s = math.sin(w.omega_rad_s * t + w.phase_rad)
            tgt = acc[w.kind]
            for i, ai in enumerate(w.amplitude):
                tgt[i] = where(on, tgt[i] + (ai * s + (w.bias[i] if w.bias else 0.0)), tgt[i])
        if not anyof(hit):
            return NO_DISTURBANCE
        return Disturbance(tuple(acc["paper"]), tuple(acc["force"]), tuple(acc["torque"]))  # type: ignore[arg-type]


def shifted(faults: FaultSchedule, disturbances: DisturbanceSchedule,
            epoch_s: float) -> tuple[FaultSchedule, DisturbanceSchedule]:  # fmt: skip
    """The schedules with mission time t = 0 at simulated time epoch_s (an autopilot
    flies the mission only after its own boot and take-off): windows and sinusoid
    phases move with it, so the vehicle meets the same faults at the same mission time."""
    fw = tuple(FaultWindow(w.start_s + epoch_s, w.end_s + epoch_s, w.rho) for w in faults.windows)
    dw = tuple(DisturbanceWindow(w.kind, w.start_s + epoch_s, w.end_s + epoch_s, w.amplitude, w.omega_rad_s,
                                 w.phase_rad - w.omega_rad_s * epoch_s, w.bias)
               for w in disturbances.windows)  # fmt: skip
    return FaultSchedule(fw), DisturbanceSchedule(dw)
