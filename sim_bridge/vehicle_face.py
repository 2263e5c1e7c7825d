"""sim-bridge's vehicle face: the telemetry a PX4 quadrotor streams to a ground station,
so MAVProxy, QGroundControl or MAVSDK treat the simulator as a vehicle. Sent from
system 1, component 1 (autopilot PX4) to a GCS UDP port; also the true ρ as
NAMED_VALUE_FLOAT RHOT1..RHOT4. Answers AUTOPILOT_VERSION requests."""

from __future__ import annotations

import math

from companion import frames
from companion.link import UdpEndpoint, mavlink
from companion.state import VehicleState
from sim_bridge import px4_api

TELEMETRY_PERIOD_US = 100_000  # 10 Hz
SLOW_PERIOD_US = 1_000_000  # 1 Hz: heartbeat, SYS_STATUS, HOME_POSITION
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # reported as v1.15.0 release
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)


class VehicleFace:
    def __init__(self, gcs: tuple[str, int], tlog=None) -> None:
        self.ep = UdpEndpoint(1, 1, bind=("127.0.0.1", 0), peer=gcs, tlog=tlog)
        self.ep.sock.setblocking(False)
        self.ep.lock_peer = False  # any ground station may ask for AUTOPILOT_VERSION
        self.next_fast = 0
        self.next_slow = 0
        self.requests = 0

    def heartbeat(self, armed: bool):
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
        boot_ms = time_usec // 1000
        if time_usec >= self.next_slow:
            self.next_slow += SLOW_PERIOD_US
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
            q = frames.quat_enu_flu_to_ned_frd(s.q)
            w = frames.flu_to_frd(s.omega)
            pn = frames.enu_to_ned(s.p)
            vn = frames.enu_to_ned(s.v)
            lat, lon, alt = px4_api.local_to_global(s.p)
            hdg = int(round(math.degrees(frames.quat_to_euler(s.q)[2]) * -1.0 + 90.0) % 360 * 100)  # ENU yaw → heading
            msgs = [
                mavlink.MAVLink_attitude_quaternion_message(boot_ms, *q, *w, [0.0, 0.0, 0.0, 0.0]),
                mavlink.MAVLink_local_position_ned_message(boot_ms, *pn, *vn),
                mavlink.MAVLink_global_position_int_message(
                    boot_ms, frames.deg_to_degE7(lat), frames.deg_to_degE7(lon), frames.m_to_mm(alt),
                    frames.m_to_mm(s.p[2]), *(max(-32768, min(32767, frames.mps_to_cmps(c))) for c in vn), hdg,
                ),
            ]  # fmt: skip
            msgs += [mavlink.MAVLink_named_value_float_message(boot_ms, f"RHOT{i + 1}".encode(), r) for i, r in
                     enumerate(rho)]  # fmt: skip
            self.ep.send(*msgs)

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
