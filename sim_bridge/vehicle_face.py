"""sim-bridge's vehicle face: what a ground station sees of the simulator, on a GCS UDP port.

Two identities, chosen by who flies the simulated vehicle (`autopilot_attached`):

- No autopilot (the companion flies sim-bridge directly over the simulator API, or nothing
  is attached yet): the face *is* the vehicle. It streams the telemetry a PX4 quadrotor
  streams to a ground station — HEARTBEAT (quadrotor, autopilot PX4), ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SYS_STATUS, HOME_POSITION — as system 1,
  component 1, and answers AUTOPILOT_VERSION requests, so MAVProxy, QGroundControl or
  MAVSDK treat the simulator as a vehicle.
- An autopilot attached (a real PX4 SITL over TCP, flying the simulated vehicle): that
  autopilot is the vehicle and speaks for itself on its own GCS port; a second
  "PX4 quadrotor" with its id would be a second vehicle with one id. So the face only
  adds what PX4 cannot know — the true ρ — and introduces itself as a component of the
  autopilot's system that is no vehicle: HEARTBEAT MAV_TYPE_ONBOARD_CONTROLLER,
  MAV_AUTOPILOT_INVALID, component MAV_COMP_ID_USER1 (25), system = the autopilot's id
  (PX4 SITL instance i is system 1 + i). No attitude, position or status, no answers to
  requests (a command addressed to this component is acknowledged UNSUPPORTED).

Both send the true ρ as NAMED_VALUE_FLOAT RHOT1..RHOT4 at 10 Hz. Every integer field is
saturated to its type and counted (sim_bridge.px4_api.sat): no value makes it raise."""

from __future__ import annotations

import math

from mavio.link import UdpEndpoint, mavlink
from quadmodel import frames
from quadmodel.state import VehicleState
from sim_bridge import px4_api
from sim_bridge.px4_api import I16, I32, U32, sat, sat_int

TELEMETRY_PERIOD_US = 100_000  # 10 Hz
SLOW_PERIOD_US = 1_000_000  # 1 Hz: heartbeat, SYS_STATUS, HOME_POSITION
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # reported as v1.15.0 release
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
TRUTH_COMPONENT = mavlink.MAV_COMP_ID_USER1  # the face's component beside an attached autopilot


class VehicleFace:
    """autopilot_attached: a flight stack (PX4 SITL) flies the vehicle, so the face is only
    a truth component of `system` (that autopilot's system id); else it is the vehicle,
    system 1 component 1 (module docstring). A server that learns the autopilot's id only
    from its first HEARTBEAT starts attached with the default id and calls attach(id)."""

    def __init__(self, gcs: tuple[str, int], tlog=None, autopilot_attached: bool = False, system: int = 1) -> None:
        self.attached = autopilot_attached
        self.system = system if autopilot_attached else 1
        self.component = TRUTH_COMPONENT if autopilot_attached else 1
        self.ep = UdpEndpoint(self.system, self.component, bind=("127.0.0.1", 0), peer=gcs, tlog=tlog)
        self.ep.sock.setblocking(False)
        self.ep.lock_peer = False  # any ground station may ask for AUTOPILOT_VERSION
        self.next_fast = 0
        self.next_slow = 0
        self.requests = 0

    def attach(self, system: int) -> None:
        """A flight stack of this system id now flies the vehicle (it has introduced itself):
        from the next message on the face is only its truth component."""
        self.attached, self.system, self.component = True, system, TRUTH_COMPONENT
        self.ep.mav.srcSystem, self.ep.mav.srcComponent = system, TRUTH_COMPONENT

    def heartbeat(self, armed: bool):
        if self.attached:  # a component of the autopilot's system, not a vehicle
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
            )
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        # PX4 custom mode: main mode in bits 16..23; flown by a companion it is OFFBOARD (6), else MANUAL (1)
        custom = (6 if armed else 1) << 16
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, state, 3
        )

    def idle(self) -> None:
        """While no flight stack is connected: heartbeat only, and answer requests."""
        self.ep.send(self.heartbeat(False))
        self.poll()

    def tick(self, time_usec: int, s: VehicleState, rho: tuple[float, ...], armed: bool) -> None:
        """Called once per simulated interval; sends what is due at this simulated time."""
        self.poll()
        boot_ms = sat_int(time_usec // 1000, *U32, "FACE.time_boot_ms")
        if time_usec >= self.next_slow:
            self.next_slow += SLOW_PERIOD_US
            if self.attached:
                self.ep.send(self.heartbeat(armed))
            else:
                lat, lon, alt = px4_api.HOME_LAT_DEG, px4_api.HOME_LON_DEG, px4_api.HOME_ALT_M
                self.ep.send(
                    self.heartbeat(armed),
                    mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 16800, -1, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_home_position_message(
                        frames.deg_to_degE7(lat), frames.deg_to_degE7(lon), frames.m_to_mm(alt), 0.0, 0.0, 0.0,
                        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec,
                    ),
                )  # fmt: skip
        if time_usec >= self.next_fast:
            self.next_fast += TELEMETRY_PERIOD_US
            msgs = [] if self.attached else self._vehicle_telemetry(boot_ms, s)
            msgs += [mavlink.MAVLink_named_value_float_message(boot_ms, f"RHOT{i + 1}".encode(), r) for i, r in
                     enumerate(rho)]  # fmt: skip
            self.ep.send(*msgs)

    @staticmethod
    def _vehicle_telemetry(boot_ms: int, s: VehicleState) -> list:
        """Attitude and position as a PX4 vehicle streams them (integers saturated)."""
        q = frames.quat_enu_flu_to_ned_frd(s.q)
        w = frames.flu_to_frd(s.omega)
        pn = frames.enu_to_ned(s.p)
        vn = frames.enu_to_ned(s.v)
        lat, lon, alt = px4_api.local_to_global(s.p)
        yaw_deg = math.degrees(frames.quat_to_euler(s.q)[2])
        # ENU yaw → heading, centidegrees 0..35999 (NaN: 0, counted)
        hdg = sat((-yaw_deg + 90.0) % 360.0 * 100.0, 0, 36000, "GLOBAL_POSITION_INT.hdg") % 36000
        return [
            mavlink.MAVLink_attitude_quaternion_message(boot_ms, *q, *w, [0.0, 0.0, 0.0, 0.0]),
            mavlink.MAVLink_local_position_ned_message(boot_ms, *pn, *vn),
            mavlink.MAVLink_global_position_int_message(
                boot_ms, sat(lat * 1e7, *I32, "GLOBAL_POSITION_INT.lat"),
                sat(lon * 1e7, *I32, "GLOBAL_POSITION_INT.lon"), sat(alt * 1000.0, *I32, "GLOBAL_POSITION_INT.alt"),
                sat(s.p[2] * 1000.0, *I32, "GLOBAL_POSITION_INT.relative_alt"),
                sat(vn[0] * 100.0, *I16, "GLOBAL_POSITION_INT.vx"), sat(vn[1] * 100.0, *I16, "GLOBAL_POSITION_INT.vy"),
                sat(vn[2] * 100.0, *I16, "GLOBAL_POSITION_INT.vz"), hdg,
            ),
        ]  # fmt: skip

    def poll(self) -> None:
        """Answer AUTOPILOT_VERSION requests (MAV_CMD_REQUEST_MESSAGE 148 or the old 520)."""
        while True:
            try:
                msgs = self.ep.recv(0.0)
            except OSError:  # BlockingIOError when nothing is waiting
                return
            if not msgs:
                return
            for m in msgs:
                if m.get_type() != "COMMAND_LONG":
                    continue
                cmd = m.command
                if self.attached:  # the autopilot answers for the vehicle; only what is addressed to us
                    if m.target_system == self.system and m.target_component == self.component:
                        no = mavlink.MAV_RESULT_UNSUPPORTED
                        self.ep.send(mavlink.MAVLink_command_ack_message(cmd, no, 0, 0, m.get_srcSystem(),
                                                                         m.get_srcComponent()))  # fmt: skip
                    continue
                wants_version = (cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 148) or (
                    cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                )
                result = mavlink.MAV_RESULT_ACCEPTED if wants_version else mavlink.MAV_RESULT_UNSUPPORTED
                self.ep.send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(),
                                                                 m.get_srcComponent()))  # fmt: skip
                if wants_version:
                    self.requests += 1
                    self.ep.send(mavlink.MAVLink_autopilot_version_message(
                        CAPABILITIES, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18))  # fmt: skip

    def close(self) -> None:
        self.ep.sock.close()
