"""The one internal vehicle state every mode feeds the controller with (world ENU, body FLU, SI)."""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleState:
    t: float  # s
    p: Vec3  # position, m (ENU, z = height above ground)
    v: Vec3  # velocity, m/s (ENU)
    q: Quat  # attitude (w, x, y, z), body FLU → world ENU
    omega: Vec3  # body rates p, q, r (rad/s, FLU)


@dataclass(frozen=True, slots=True)
class TargetState:
    """Where the UAV should be: the ground target lifted to the follow height h_d."""

    p: Vec3
    v: Vec3
    a: Vec3
