"""The one state path: whatever state arrives over MAVLink → StateFields (NED/FRD wire
values) → mavio.wire.decode_state. Direct mode, offboard mode and replay all feed
their messages through these adapters, so a state means the same in each.
"""

from __future__ import annotations

from typing import Any, Final

from mavio.wire import StateFields
from quadmodel import frames

# beyond these a value is not a quadrotor's state but a corrupted or hostile message
MAX_POSITION_M: Final = 1.0e5
MAX_SPEED_MPS: Final = 300.0
MAX_RATE_RADPS: Final = 100.0
MAX_TIME_JUMP_US: Final = 10_000_000


def check_fields(f: StateFields) -> str | None:
    """Why a state cannot be used (None if it can): NaN/inf or out of any physical range.
    (Chained comparisons are False for NaN and catch ±inf: no separate finiteness test.)"""
    x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r = f.ned
    P, V, W = MAX_POSITION_M, MAX_SPEED_MPS, MAX_RATE_RADPS
    if not (-P <= x <= P and -P <= y <= P and -P <= z <= P):
        return "position not finite or out of range"
    if not (-V <= vx <= V and -V <= vy <= V and -V <= vz <= V):
        return "velocity not finite or out of range"
    if not 0.25 < qw * qw + qx * qx + qy * qy + qz * qz < 2.25:
        return "attitude quaternion not finite or not unit"
    if not (-W <= p <= W and -W <= q <= W and -W <= r <= W):
        return "body rate not finite or out of range"
    if f.time_usec < 0:
        return "negative time"
    return None


class StateAdapter:
    """Whatever state arrives → one StateFields per batch. Direct mode takes position and
    velocity from LOCAL_POSITION_NED and attitude and rates from ATTITUDE_QUATERNION, both
    float32, stamped by the HIL_STATE_QUATERNION that closes the batch. A simulator that
    sends only the PX4 API's HIL_STATE_QUATERNION is flown from that alone (degE7, mm,
    cm/s: coarser), in a local frame about its first position."""

    def __init__(self, drop_stale: bool = True) -> None:
        self.drop_stale = drop_stale  # live links drop reordered states; a log replays its order
        # the last good estimator-like pieces: pymavlink messages or the fast codec's records
        self.lpn: Any = None
        self.aq: Any = None
        self.origin: tuple[float, float, float] | None = None
        self.fallbacks = 0
        self.rejected: dict[str, int] = {}  # reason → states refused
        self.stale = 0  # states older than the last one used (reordered, duplicated)
        self.last_usec = -1

    def feed(self, msg) -> StateFields | None:
        """One message in; a checked, newer-than-before state out when it completes one."""
        try:
            f = self._feed(msg)
        except (AttributeError, TypeError, ValueError, IndexError):  # a message missing what it should carry
            f = None
            self._reject("malformed")
        if f is None:
            return None
        why = check_fields(f)
        if why is not None:
            self._reject(why)
            return None
        if self.drop_stale and f.time_usec < self.last_usec:
            self.stale += 1
            return None
        if self.drop_stale and self.last_usec >= 0 and f.time_usec - self.last_usec > MAX_TIME_JUMP_US:
            self._reject("time jumps ahead")  # would make every later state look stale
            return None
        self.last_usec = f.time_usec
        return f

    def _keep(self, msg) -> bool:
        """Remember the estimator-like pieces (a bad one does not replace a good one); True
        if msg was one of them."""
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            P, V = MAX_POSITION_M, MAX_SPEED_MPS
            ok = -P <= msg.x <= P and -P <= msg.y <= P and -P <= msg.z <= P
            if ok and -V <= msg.vx <= V and -V <= msg.vy <= V and -V <= msg.vz <= V:
                self.lpn = msg
            else:
                self._reject("LOCAL_POSITION_NED value not finite or out of range")
        elif kind == "ATTITUDE_QUATERNION":
            W = MAX_RATE_RADPS
            qn = msg.q1 * msg.q1 + msg.q2 * msg.q2 + msg.q3 * msg.q3 + msg.q4 * msg.q4
            if 0.25 < qn < 2.25 and -W <= msg.rollspeed <= W and -W <= msg.pitchspeed <= W and -W <= msg.yawspeed <= W:
                self.aq = msg
            else:
                self._reject("ATTITUDE_QUATERNION value not finite or out of range")
        else:
            return False
        return True

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def _pair(self, time_usec: int) -> StateFields:
        lpn, aq = self.lpn, self.aq
        ned = (lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz, aq.q1, aq.q2, aq.q3, aq.q4,
               aq.rollspeed, aq.pitchspeed, aq.yawspeed)  # fmt: skip
        return StateFields(time_usec, ned)

    def _feed(self, msg) -> StateFields | None:
        if self._keep(msg) or msg.get_type() != "HIL_STATE_QUATERNION":
            return None
        lpn, aq = self.lpn, self.aq
        us = msg.time_usec
        ms = us // 1000
        if lpn is None or aq is None or lpn.time_boot_ms != ms or aq.time_boot_ms != ms:
            return self._from_hil_state(msg)
        return self._pair(us)

    def _from_hil_state(self, msg) -> StateFields:
        g = (frames.degE7_to_deg(msg.lat), frames.degE7_to_deg(msg.lon), frames.mm_to_m(msg.alt))
        if self.origin is None:
            self.origin = g
        self.fallbacks += 1
        p_ned = frames.enu_to_ned(frames.global_to_local_enu(g, self.origin))
        v_ned = (frames.cmps_to_mps(msg.vx), frames.cmps_to_mps(msg.vy), frames.cmps_to_mps(msg.vz))
        q = msg.attitude_quaternion
        return StateFields(msg.time_usec, (*p_ned, *v_ned, q[0], q[1], q[2], q[3], msg.rollspeed, msg.pitchspeed,
                                           msg.yawspeed))  # fmt: skip


class TelemetryAdapter(StateAdapter):
    """Telemetry a PX4/ArduPilot autopilot streams to a companion (or a log recorded it):
    position from LOCAL_POSITION_NED (or, where a vehicle sends too few, GLOBAL_POSITION_INT:
    horizontal about its first fix, height above home), attitude from ATTITUDE_QUATERNION or ATTITUDE (Euler, FRD in
    NED). A state is emitted on every position or attitude message once both have been
    seen, holding the other at its latest value, stamped with the vehicle's clock."""

    def __init__(self, position: str = "local", drop_stale: bool = True) -> None:
        super().__init__(drop_stale)
        if position not in ("local", "global"):
            raise ValueError(f"position source {position!r}: local or global")
        self.position = position
        self.pos: tuple[int, tuple[float, ...]] | None = None  # (time_boot_ms, NED p and v)
        self.att: tuple[int, tuple[float, ...]] | None = None  # (time_boot_ms, q and rates)

    def _feed(self, msg) -> StateFields | None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED" and self.position == "local":
            self.pos = (msg.time_boot_ms, (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        elif kind == "GLOBAL_POSITION_INT" and self.position == "global":
            if msg.lat == 0 and msg.lon == 0:  # no fix yet
                return None
            # horizontal about the first fix, height above home (relative_alt)
            g = (frames.degE7_to_deg(msg.lat), frames.degE7_to_deg(msg.lon), frames.mm_to_m(msg.relative_alt))
            if self.origin is None:
                self.origin = (g[0], g[1], 0.0)
            p = frames.enu_to_ned(frames.global_to_local_enu(g, self.origin))
            v = (frames.cmps_to_mps(msg.vx), frames.cmps_to_mps(msg.vy), frames.cmps_to_mps(msg.vz))
            self.pos = (msg.time_boot_ms, (*p, *v))
        elif kind == "ATTITUDE_QUATERNION":
            self.att = (msg.time_boot_ms, (msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        elif kind == "ATTITUDE":
            q = frames.euler_to_quat(msg.roll, msg.pitch, msg.yaw)  # Z-Y-X, the same formula in NED/FRD
            self.att = (msg.time_boot_ms, (*q, msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        else:
            return None
        if self.pos is None or self.att is None:
            return None
        return StateFields(max(self.pos[0], self.att[0]) * 1000, self.pos[1] + self.att[1])
