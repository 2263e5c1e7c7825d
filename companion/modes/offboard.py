"""Offboard mode for stock autopilots, which take no motor setpoints over MAVLink (PX4
since v1.14, ArduPilot never): the companion flies the APF reference as position and
velocity setpoints and lets the autopilot's own controllers track them.

Sequence: wait for the autopilot's heartbeat and state → arm (COMMAND_LONG
MAV_CMD_COMPONENT_ARM_DISARM) → stream SET_POSITION_TARGET_LOCAL_NED (p_d, v_d, NED) for
more than a second → switch to OFFBOARD (PX4 custom main mode 6) or GUIDED (ArduPilot
mode 4) with MAV_CMD_DO_SET_MODE → keep streaming. Every COMMAND_ACK is checked; a refusal
or a missing answer ends the run with a clear message.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from companion.control.position import position_control
from companion.control.reference import ReferenceGenerator
from mavio.adapter import TelemetryAdapter
from mavio.link import UdpEndpoint, mavlink
from mavio.tlog import TlogWriter
from mavio.wire import decode_state
from quadmodel import frames
from quadmodel.mission import Mission
from quadmodel.vehicle import full_scale_thrust

PX4_OFFBOARD_MAIN_MODE = 6
ARDUPILOT_GUIDED = 4
# SET_POSITION_TARGET_LOCAL_NED.type_mask: use position, velocity and yaw; ignore acceleration and yaw rate
TYPE_MASK_POS_VEL_YAW = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


class OffboardRefused(Exception):
    """The autopilot refused or did not answer a command; the message says which."""


@dataclass
class OffboardResult:
    setpoints: int = 0
    mode_switch_t: float | None = None
    events: list[tuple[float, str]] = field(default_factory=list)
    link: dict = field(default_factory=dict)


class Offboard:
    def __init__(self, mission: Mission, autopilot: str, listen: tuple[str, int], rate_hz: float = 50.0,
                 tlog_path: str | None = None, ack_timeout_s: float = 3.0, log=print,
                 setpoint: str = "position", link_timeout_s: float = 0.5,
                 signing_key: bytes | None = None) -> None:  # fmt: skip
        if autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"unknown autopilot {autopilot!r} (px4 or ardupilot)")
        if setpoint not in ("position", "attitude"):
            raise ValueError(f"unknown setpoint kind {setpoint!r} (position or attitude)")
        self.setpoint_kind = setpoint
        self.ms = mission
        self.autopilot = autopilot
        tlog = TlogWriter(tlog_path) if tlog_path else None
        self.ep = UdpEndpoint(mission_system(), mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, bind=listen, tlog=tlog)
        if signing_key is not None:
            self.ep.setup_signing(signing_key)
        self.rate_hz = rate_hz
        self.ack_timeout_s = ack_timeout_s
        self.adapter = TelemetryAdapter()
        self.state = None
        self.target = (1, 1)
        self.log = log
        P = mission.vehicle
        C = mission.controller
        self.ref = ReferenceGenerator(P.m, P.K, P.g, mission.obstacles, C.apf, C.repulsion_form, C.limits, C.leash_m)
        self.res = OffboardResult()
        self._acks: list = []
        self.link_timeout_s = link_timeout_s
        self.last_state = 0.0
        self.lost = False

    def _pump(self, timeout_s: float) -> None:
        for msg in self.ep.recv(timeout_s):
            kind = msg.get_type()
            if kind == "COMMAND_ACK":
                self._acks.append(msg)
            fields = self.adapter.feed(msg)
            if fields is not None:
                self.state = decode_state(fields)
                self.last_state = time.monotonic()

    def _event(self, t: float, text: str) -> None:
        self.res.events.append((t, text))
        self.log(f"companion: {text}")
        self.ep.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, text.encode()[:50], 0, 0))

    def wait_for_vehicle(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.ep.recv(0.2):
                if msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    self.target = (msg.get_srcSystem(), msg.get_srcComponent())
                    self.ep.allowed = {self.target}  # from now on, only the vehicle is listened to
                    self.log(f"companion: vehicle {self.target[0]}:{self.target[1]} found")
                    return
        raise OffboardRefused(f"no autopilot heartbeat within {timeout_s:g} s")

    def command(self, cmd: int, *params: float, what: str) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.clear()
        self.ep.send(mavlink.MAVLink_command_long_message(self.target[0], self.target[1], cmd, 0, *p))
        deadline = time.monotonic() + self.ack_timeout_s
        while time.monotonic() < deadline:
            self._pump(0.05)
            for ack in self._acks:
                if ack.command == cmd:
                    if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                        name = mavlink.enums["MAV_RESULT"][ack.result].name if ack.result in \
                            mavlink.enums["MAV_RESULT"] else str(ack.result)  # fmt: skip
                        raise OffboardRefused(f"{what} refused by the autopilot ({name})")
                    self.res.events.append((time.monotonic(), f"{what} accepted"))
                    return
        raise OffboardRefused(f"{what}: no COMMAND_ACK within {self.ack_timeout_s:g} s")

    def setpoint(self, t: float) -> None:
        s = self.state
        tgt = self.ms.target.at(t)
        self.ref.force_update(s.p, s.v, tgt.p, tgt.v, tgt.a, 0.8 * 4 * self.ms.vehicle.f_max)
        out = self.ref.output()
        self.ref.propagate(1.0 / self.rate_hz)
        if self.setpoint_kind == "attitude":
            self._attitude_setpoint(t, s, out)
            return
        pn, vn = frames.enu_to_ned(out.p_d), frames.enu_to_ned(out.v_d)
        yaw_ned = frames.wrap_pi(math.pi / 2 - self.ms.controller.psi_d_rad)
        self.ep.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(t * 1000), self.target[0], self.target[1], mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_POS_VEL_YAW,
            *pn, *vn, 0.0, 0.0, 0.0, yaw_ned, 0.0))  # fmt: skip
        self.res.setpoints += 1

    def _attitude_setpoint(self, t: float, s, out) -> None:
        """SET_ATTITUDE_TARGET from the position loop: attitude (FRD in NED) and collective
        thrust normalized by the motors' full-scale lift; body rates ignored."""
        P, C = self.ms.vehicle, self.ms.controller
        psi = C.psi_d_rad
        att = position_control(s.p, s.v, out.p_d, out.v_d, out.F_ref, psi, P.m, P.g, C.position, C.limits,
                               4.0 * full_scale_thrust(P))  # fmt: skip
        q = frames.quat_enu_flu_to_ned_frd(frames.euler_to_quat(att.phi_d, att.theta_d, psi))
        thrust = min(max(att.u_d / (4.0 * full_scale_thrust(P)), 0.0), 1.0)
        mask = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # fmt: skip
        msg = mavlink.MAVLink_set_attitude_target_message(
            int(t * 1000), self.target[0], self.target[1], mask, list(q), 0.0, 0.0, 0.0, thrust
        )
        self.ep.send(msg)
        self.res.setpoints += 1

    def run(self, duration_s: float, vehicle_timeout_s: float = 10.0) -> OffboardResult:
        try:
            self.wait_for_vehicle(vehicle_timeout_s)
            deadline = time.monotonic() + vehicle_timeout_s
            while self.state is None:
                if time.monotonic() > deadline:
                    raise OffboardRefused(f"no LOCAL_POSITION_NED/ATTITUDE_QUATERNION within {vehicle_timeout_s:g} s")
                self._pump(0.1)
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm")
            period = 1.0 / self.rate_hz
            t0 = time.monotonic()
            switched = False
            k = 0
            while True:
                t = k * period
                if t > duration_s:
                    break
                lost = time.monotonic() - self.last_state > self.link_timeout_s
                if lost and not self.lost:  # stop streaming: the autopilot's own offboard failsafe acts
                    self.lost = True
                    self._event(t, "failsafe: telemetry lost, setpoints stopped; the autopilot's failsafe acts")
                elif not lost and self.lost:
                    self.lost = False
                    self._event(t, "telemetry back, setpoints resumed")
                if not self.lost:
                    self.setpoint(t)
                if not switched and t > 1.2:  # PX4 wants a setpoint stream before OFFBOARD
                    mode = PX4_OFFBOARD_MAIN_MODE if self.autopilot == "px4" else ARDUPILOT_GUIDED
                    label = "OFFBOARD" if self.autopilot == "px4" else "GUIDED"
                    self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 float(mode), what=f"mode {label}")  # fmt: skip
                    self.res.mode_switch_t = t
                    switched = True
                    if self.autopilot == "ardupilot":  # GUIDED on the ground needs a takeoff first
                        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0,
                                     self.ms.target.height_m, what="takeoff")  # fmt: skip
                k += 1
                while (wait := t0 + k * period - time.monotonic()) > 0.0:
                    self._pump(wait)
        finally:
            self.res.link = self.ep.stats.as_dict()
            self.ep.close()
        return self.res


def mission_system() -> int:
    """The companion shares the vehicle's system id, as an onboard computer does."""
    return 1
