"""The one state path: whatever state arrives over MAVLink → StateFields (NED/FRD wire
values) → companion.wire.decode_state. Direct mode, offboard mode and replay all feed
their messages through these adapters, so a state means the same in each.
"""

from __future__ import annotations

from companion import frames
from companion.wire import StateFields


class StateAdapter:
    """Whatever state arrives → one StateFields per batch. Direct mode takes position and
    velocity from LOCAL_POSITION_NED and attitude and rates from ATTITUDE_QUATERNION, both
    float32, stamped by the HIL_STATE_QUATERNION that closes the batch. A simulator that
    sends only the PX4 API's HIL_STATE_QUATERNION is flown from that alone (degE7, mm,
    cm/s: coarser), in a local frame about its first position."""

    def __init__(self) -> None:
        self.lpn = None
        self.aq = None
        self.origin: tuple[float, float, float] | None = None
        self.fallbacks = 0

    def _keep(self, msg) -> bool:
        """Remember the estimator-like pieces; True if msg was one of them."""
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.lpn = msg
        elif kind == "ATTITUDE_QUATERNION":
            self.aq = msg
        else:
            return False
        return True

    def _pair(self, time_usec: int) -> StateFields:
        lpn, aq = self.lpn, self.aq
        ned = (lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz, aq.q1, aq.q2, aq.q3, aq.q4,
               aq.rollspeed, aq.pitchspeed, aq.yawspeed)  # fmt: skip
        return StateFields(time_usec, ned)

    def feed(self, msg) -> StateFields | None:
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

    def __init__(self, position: str = "local") -> None:
        super().__init__()
        if position not in ("local", "global"):
            raise ValueError(f"position source {position!r}: local or global")
        self.position = position
        self.pos: tuple[int, tuple[float, ...]] | None = None  # (time_boot_ms, NED p and v)
        self.att: tuple[int, tuple[float, ...]] | None = None  # (time_boot_ms, q and rates)

    def feed(self, msg) -> StateFields | None:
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
