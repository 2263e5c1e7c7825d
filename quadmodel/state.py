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

    def __init__(self, t: float, p: Vec3, v: Vec3, q: Quat, omega: Vec3) -> None:
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "omega", omega)


@dataclass(frozen=True, slots=True)
class TargetState:
    """Where the UAV should be: the ground target lifted to the follow height h_d."""

    p: Vec3
    v: Vec3
    a: Vec3

    def __init__(self, p: Vec3, v: Vec3, a: Vec3) -> None:
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "a", a)
