"""What crosses the MAVLink wire between the simulator and the companion, in both
directions, as plain values: the single state and command path that the in-process
runner and the UDP link share, so that the two give the same trajectories bit for bit.

State: LOCAL_POSITION_NED (position, velocity; float32, NED) and ATTITUDE_QUATERNION
(attitude of FRD in NED, body rates FRD; float32), stamped with the simulator's time in
µs. Commands: HIL_ACTUATOR_CONTROLS controls[0..3] (float32, normalized 0..1 through the
thrust curve). Rounding to float32 happens here, once, for both paths.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

from quadmodel.frames import state_enu_flu_to_ned_frd, state_ned_frd_to_enu_flu
from quadmodel.state import VehicleState
from quadmodel.vehicle import VehicleParams, command_to_thrust, full_scale_thrust, thrust_to_command
from quadmodel.xmath import allof, fmin, where


def f32(values) -> list[float]:
    """Round to float32 exactly as MAVLink's float fields do."""
    return array("f", values).tolist()


@dataclass(frozen=True, slots=True)
class StateFields:
    """The state as MAVLink carries it, with the simulator time: `ned` is the flat float32
    tuple (x, y, z, vx, vy, vz [NED, m, m/s], qw, qx, qy, qz [FRD in NED], p, q, r [FRD, rad/s])."""

    time_usec: int
    ned: tuple[float, ...]

    def __init__(self, time_usec: int, ned: tuple[float, ...]) -> None:
        object.__setattr__(self, "time_usec", time_usec)
        object.__setattr__(self, "ned", ned)


def encode_state(s: VehicleState, time_usec: int) -> StateFields:
    """Internal ENU/FLU state → wire values (the simulator's side)."""
    return StateFields(time_usec, tuple(f32(state_enu_flu_to_ned_frd(s.p, s.v, s.q, s.omega))))


def decode_state(f: StateFields) -> VehicleState:
    """Wire values → internal ENU/FLU state (the companion's side; the one state adapter)."""
    p, v, q, w = state_ned_frd_to_enu_flu(f.ned)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not allof(n > 0.0):
        raise ValueError("zero attitude quaternion")
    return VehicleState(f.time_usec * 1e-6, p, v, (q[0] / n, q[1] / n, q[2] / n, q[3] / n), w)


def encode_commands(f: list[float], p: VehicleParams) -> list[float]:
    """Motor thrusts (N) → normalized float32 commands 0..1 (controls[0..3])."""
    fs, k = full_scale_thrust(p), p.thrust_curve_k
    if k == 0.0:  # linear curve: u = f / f_full, clipped (NaN → 0)
        i = 1.0 / fs
        return f32([where(u > 0.0, fmin(u, 1.0), 0.0) for u in (f[0] * i, f[1] * i, f[2] * i, f[3] * i)])
    return f32([thrust_to_command(fi, fs, k) for fi in f])


def decode_commands(u: list[float], p: VehicleParams) -> list[float]:
    """Normalized commands → motor thrust setpoints (N), the simulator's side."""
    fs, k = full_scale_thrust(p), p.thrust_curve_k
    if k == 0.0:
        return [where(ui > 0.0, fmin(ui, 1.0) * fs, 0.0) for ui in u]
    return [command_to_thrust(ui, fs, k) for ui in u]
