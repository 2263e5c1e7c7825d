"""A mission flown by a stock ArduCopter in GUIDED, on the vehicle's clock.

The phases: heartbeat → streams requested (MAV_CMD_SET_MESSAGE_INTERVAL; REQUEST_DATA_STREAM
where the firmware acknowledges none of them) → a position estimate with a home
(LOCAL_POSITION_NED: ArduCopter sends it only once its EKF uses GPS, ~41 s after boot) →
GUIDED → arm (retried while pre-arm checks fail) → MAV_CMD_NAV_TAKEOFF and wait until the
height is reached → the mission (t = 0 then; one setpoint per new position) → land
(MAV_CMD_NAV_LAND, ArduCopter switches to LAND and disarms on the ground).

Why the take-off is waited for: a SET_POSITION_TARGET_LOCAL_NED that arrives while GUIDED is
still in its take-off submode on the ground replaces the take-off with position control,
and the copter sits at ground idle until it disarms itself (SPEC §10). Why every heartbeat
is read: another client, a failsafe or the pilot can change the mode or disarm at any time;
then the run ends with a FlightError naming it, as does a refused command or a take-off
that makes no progress.

`--setpoint attitude`: ArduCopter reads SET_ATTITUDE_TARGET's thrust as a climb rate (0.5
holds height) unless GUID_OPTIONS bit 3 is set. The client sets that bit (PARAM_SET, checked
by PARAM_VALUE) and sends thrust as thrust, scaled for the vehicle ArduCopter flies: its
hover throttle MOT_THST_HOVER times the position loop's demand over the weight of the
mission's model (mass cancels: it is the acceleration ratio), times the cosine of the tilt,
since ArduCopter applies its own angle boost (set_throttle_out with boost).

The link, clock, waits, commands, planner and record are Px4Offboard's (flight.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from companion.autopilot.flight import FlightError, OffboardPlanner, Px4Offboard
from companion.control.position import position_control
from mavio.link import mavlink
from quadmodel import frames
from quadmodel.mission import Mission
from quadmodel.vehicle import full_scale_thrust

COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}  # fmt: skip
GUIDED, LAND = 4, 9
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3  # SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
# what the flight follows, at vehicle-time rates (Hz)
STREAMS = {
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 5.0,  # the vehicle's clock before there is a position
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
}
# the fallback for firmware that acknowledges no SET_MESSAGE_INTERVAL: ArduPilot's stream groups
# (POSITION carries LOCAL_POSITION_NED, EXTRA1 ATTITUDE, EXTENDED_STATUS SYS_STATUS)
LEGACY_STREAMS = ((mavlink.MAV_DATA_STREAM_POSITION, 50), (mavlink.MAV_DATA_STREAM_EXTRA1, 50),
                  (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 2), (mavlink.MAV_DATA_STREAM_EXTRA3, 2))  # fmt: skip
ATT_MASK_RATES_IGNORED = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                          | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                          | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # fmt: skip


def copter_mode_name(custom_mode: int) -> str:
    return COPTER_MODES.get(custom_mode, f"mode {custom_mode}")


def attitude_thrust(u_d: float, phi: float, theta: float, m: float, g: float, hover: float) -> float:
    """SET_ATTITUDE_TARGET thrust (GUID_OPTIONS bit 3) for a collective force demand u_d (N) of
    the mission's model at tilt (phi, theta): ArduCopter's hover throttle scaled by the
    demanded acceleration over g, less the angle boost ArduCopter adds itself; in [0, 1]."""
    return min(max(hover * u_d * math.cos(phi) * math.cos(theta) / (m * g), 0.0), 1.0)


class ArduCopterGuided(Px4Offboard):
    autopilot_name = "ArduPilot"
    mission_mode = "GUIDED"
    # ArduPilot's streams are its own (ATTITUDE and GLOBAL_POSITION_INT may be the state): all through pymavlink
    fast_telemetry: tuple[str, ...] = ()
    unread_ids: frozenset[int] = frozenset()

    def __init__(self, mission: Mission, listen: tuple[str, int], tlog_path: str | None = None,
                 log: Callable[[str], None] = print, rate_hz: float = 50.0, takeoff_alt_m: float = 2.5,
                 stall_s: float = 10.0, ack_timeout_s: float = 5.0, setpoint: str = "position",
                 progress_s: float = 8.0) -> None:  # fmt: skip
        if setpoint not in ("position", "attitude"):
            raise ValueError(f"unknown setpoint kind {setpoint!r} (position or attitude)")
        super().__init__(mission, listen, tlog_path, log, rate_hz, takeoff_alt_m, stall_s, ack_timeout_s)
        self.setpoint_kind = setpoint
        self.progress_s = progress_s  # vehicle seconds of take-off without climbing 0.1 m: no progress
        self.hover_thrust: float | None = None
        self.params: dict[str, float] = {}  # every PARAM_VALUE seen
        self.streams_legacy = False
        self._lpn = False
        self._version_msg = None
        self.on_message = self._see
        self.why_not_ready = self._prearm

    # -- what ArduPilot says -----------------------------------------------------------
    def _see(self, msg) -> None:
        kind = msg.get_type()
        if kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            self.params[name.rstrip("\x00")] = float(msg.param_value)
        elif kind == "LOCAL_POSITION_NED":
            self._lpn = True
        elif kind == "AUTOPILOT_VERSION":
            self._version_msg = msg

    def _prearm(self) -> str:
        """ArduPilot's own account of a refused arm: its latest PreArm/Arm texts."""
        texts = [t for _, _, t in self.rec.statustext[-20:] if t.startswith(("PreArm:", "Arm:"))]
        return "; ".join(dict.fromkeys(texts))

    def mode_name(self, custom_mode: int) -> str:
        return copter_mode_name(custom_mode)

    def mission_mode_ok(self, custom_mode: int) -> bool:
        return custom_mode == GUIDED

    def _heartbeat(self, msg) -> None:
        super()._heartbeat(msg)  # armed and mode followed; disarmed or out of GUIDED in the mission: FlightError
        if self._watch == "take-off" and msg.custom_mode != GUIDED:
            raise FlightError(f"the autopilot left GUIDED for {self.mode_name(msg.custom_mode)} during the take-off "
                              f"at vehicle time {self.clock.s:.2f} s{self._last_text()}")  # fmt: skip

    # -- parameters --------------------------------------------------------------------
    def param_get(self, name: str) -> float:
        """PARAM_REQUEST_READ, answered by PARAM_VALUE (asked again each second)."""
        self.params.pop(name, None)
        deadline = time.monotonic() + self.ack_timeout_s
        while time.monotonic() < deadline:
            self.send(mavlink.MAVLink_param_request_read_message(*self.target, name.encode(), -1))
            until = time.monotonic() + 1.0
            while time.monotonic() < min(until, deadline):
                self._pump(0.05)
                if name in self.params:
                    return self.params[name]
        raise FlightError(f"parameter {name}: no PARAM_VALUE within {self.ack_timeout_s:g} s (not a parameter of "
                          "this firmware?)")  # fmt: skip

    def param_set(self, name: str, value: float) -> None:
        """PARAM_SET, checked by the PARAM_VALUE that answers it (sent again each second)."""
        self.params.pop(name, None)
        deadline = time.monotonic() + self.ack_timeout_s
        while time.monotonic() < deadline:
            self.send(mavlink.MAVLink_param_set_message(*self.target, name.encode(), float(value),
                                                        mavlink.MAV_PARAM_TYPE_REAL32))  # fmt: skip
            until = time.monotonic() + 1.0
            while time.monotonic() < min(until, deadline):
                self._pump(0.05)
                if name in self.params:
                    got = self.params[name]
                    if abs(got - value) > 1e-4 * max(1.0, abs(value)):
                        raise FlightError(f"parameter {name}: set to {value:g}, ArduPilot keeps {got:g}")
                    self._event(f"{name} = {got:g}")
                    return
        raise FlightError(f"parameter {name}: no PARAM_VALUE within {self.ack_timeout_s:g} s after PARAM_SET")

    # -- phases ----------------------------------------------------------------------
    def connect(self, wall_timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + wall_timeout_s
        while time.monotonic() < deadline:
            for msg in self.ep.recv(0.2):
                self.clock.see(msg)
                if msg.get_type() != "HEARTBEAT" or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                    continue
                if msg.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    name = mavlink.enums["MAV_AUTOPILOT"][msg.autopilot].name
                    raise FlightError(f"the autopilot on {self.ep.sock.getsockname()[1]} is {name}, not ArduPilot")
                self.target = (msg.get_srcSystem(), msg.get_srcComponent())
                self.ep.allowed = {self.target}
                self._event(f"ArduPilot {self.target[0]}:{self.target[1]} found")
                self._heartbeat(msg)
                self._request_streams()
                self.send(mavlink.MAVLink_command_long_message(
                    *self.target, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))  # fmt: skip
                return
        raise FlightError(f"no autopilot heartbeat within {wall_timeout_s:g} s")

    def _request_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for each stream; if none is acknowledged as accepted within the
        ACK timeout, the older REQUEST_DATA_STREAM groups instead."""
        streams = dict(STREAMS)
        if self.estimator is not None:
            for mid, hz in self.estimator.requested_streams():
                streams[mid] = max(hz, streams.get(mid, 0.0))
        self._acks.clear()
        for mid, hz in streams.items():
            self.request_stream(mid, hz)
        deadline = time.monotonic() + self.ack_timeout_s
        while time.monotonic() < deadline:
            self._pump(0.05)
            acks = [a for a in self._acks if a.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
            if any(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks):
                self._event(f"{len(streams)} streams requested (SET_MESSAGE_INTERVAL)")
                return
            if len(acks) >= len(streams):
                break
        self.streams_legacy = True
        for group, hz in LEGACY_STREAMS:
            self.send(mavlink.MAVLink_request_data_stream_message(*self.target, group, hz, 1))
        self._event("SET_MESSAGE_INTERVAL not accepted: streams requested with REQUEST_DATA_STREAM")

    def ready(self, vehicle_s: float = 120.0) -> None:
        """A position estimate (LOCAL_POSITION_NED) with a home; for attitude setpoints, thrust
        semantics set and the hover throttle read."""
        self.rec.phases["wait for estimate"] = self.clock.s
        self._event("waiting for a position estimate (LOCAL_POSITION_NED, sent once ArduCopter's EKF uses GPS) "
                    "and a home (HOME_POSITION)")  # fmt: skip
        self.wait(lambda: self._lpn and self.state is not None and self.home, vehicle_s,
                  "a position estimate (LOCAL_POSITION_NED) with a home")  # fmt: skip
        self.rec.phases["estimate"] = self.clock.s
        self._event("position estimate and home")
        if self._version_msg is not None:
            self.rec.autopilot_version = ardupilot_version(self._version_msg)
        if self.setpoint_kind == "attitude":
            opts = int(self.param_get("GUID_OPTIONS"))
            if not opts & GUID_OPTIONS_THRUST_AS_THRUST:
                self.param_set("GUID_OPTIONS", float(opts | GUID_OPTIONS_THRUST_AS_THRUST))
            self.hover_thrust = self.param_get("MOT_THST_HOVER")

    def arm_and_take_off(self, vehicle_s: float = 60.0, arm_within_s: float = 30.0) -> None:
        from companion.autopilot.flight import arm_retrying

        self.rec.phases["guided"] = self.clock.s
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(GUIDED),
                     what="mode GUIDED")  # fmt: skip
        self.wait(lambda: self.custom_mode == GUIDED, 5.0, "GUIDED in the heartbeat")
        self.rec.phases["arm"] = self.clock.s
        arm_retrying(self, lambda: self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm"), arm_within_s)
        self.wait(lambda: self.armed, 5.0, "armed state in the heartbeat")
        self.rec.phases["armed"] = self.clock.s
        self._watch = "take-off"
        self.rec.phases["take-off"] = self.clock.s
        alt = self.takeoff_alt_m
        z0 = self.state.p[2]
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt, what=f"take-off to {alt:g} m")
        best = [0.0, self.clock.s]  # height gained, vehicle time it was last improved by 0.1 m

        def climbing() -> None:
            h = self.state.p[2] - z0
            if h > best[0] + 0.1:
                best[0], best[1] = h, self.clock.s
            elif self.clock.s - best[1] > self.progress_s:
                raise FlightError(f"no take-off progress: {max(h, 0.0):.2f} m of {alt:g} m after "
                                  f"{self.clock.s - self.rec.phases['take-off']:.1f} s of vehicle time, nothing "
                                  f"gained for {self.progress_s:g} s{self._last_text()}")  # fmt: skip

        def done() -> bool:  # the height reached and the climb stopped: ArduCopter's take-off has finished
            return self.state.p[2] - z0 > alt - 0.1 and abs(self.state.v[2]) < 0.3

        self.wait(done, vehicle_s, f"take-off to {alt:g} m", climbing)
        self.rec.phases["take-off done"] = self.clock.s
        self._event(f"take-off done at {self.state.p[2]:.2f} m in "
                    f"{self.clock.s - self.rec.phases['take-off']:.1f} s")  # fmt: skip

    def enter_offboard(self, stream_s: float = 0.0) -> None:
        """GUIDED is already in force (it was set before arming); the attitude path reads the
        hover throttle ArduCopter has learnt in the take-off."""
        self._watch = "the mission"
        if not self.mission_mode_ok(self.custom_mode):
            raise FlightError(f"the autopilot is in {self.mode_name(self.custom_mode)}, not GUIDED, at the "
                              "mission start")  # fmt: skip
        if self.setpoint_kind == "attitude":
            self.hover_thrust = self.param_get("MOT_THST_HOVER")
            self._event(f"attitude setpoints, thrust as thrust (GUID_OPTIONS bit 3), hover {self.hover_thrust:.3f}")

    def send_setpoint(self, planner: OffboardPlanner, pn, vn, an, now_ms: int) -> None:
        if self.setpoint_kind == "position":
            super().send_setpoint(planner, pn, vn, an, now_ms)
            return
        P, C = self.ms.vehicle, self.ms.controller
        s, out = self.state, planner.ref.output()
        psi = C.psi_d_rad
        att = position_control(s.p, s.v, out.p_d, out.v_d, out.F_ref, psi, P.m, P.g, C.position, C.limits,
                               len(P.rotors) * full_scale_thrust(P))  # fmt: skip
        q = frames.quat_enu_flu_to_ned_frd(frames.euler_to_quat(att.phi_d, att.theta_d, psi))
        thrust = attitude_thrust(att.u_d, att.phi_d, att.theta_d, P.m, P.g, self.hover_thrust or 0.5)
        self.send(mavlink.MAVLink_set_attitude_target_message(now_ms, *self.target, ATT_MASK_RATES_IGNORED,
                                                              list(q), 0.0, 0.0, 0.0, thrust))  # fmt: skip


def ardupilot_version(msg) -> str:
    """AUTOPILOT_VERSION as "vMAJOR.MINOR.PATCH (git hash)": ArduPilot puts the first 8
    characters of its git hash in flight_custom_version."""
    v = msg.flight_sw_version
    git = bytes(msg.flight_custom_version).rstrip(b"\x00").decode(errors="replace")
    num = f"v{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"
    return f"{num} ({git})" if git else num
