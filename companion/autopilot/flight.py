"""A mission flown by a stock PX4 in OFFBOARD, on the vehicle's clock.

The phases: heartbeat → streams requested (MAV_CMD_SET_MESSAGE_INTERVAL) → a position
estimate and pre-arm passed → arm → take-off (MAV_CMD_NAV_TAKEOFF) and wait until it is
done → hold setpoints streamed → OFFBOARD → the mission (t = 0 at the switch; one
setpoint per state message, the APF reference propagated over the vehicle-time step) →
land → disarmed.

Every wait and every timeout is in the autopilot's own time (time_boot_ms of what it
sends), so a lockstep PX4 running several times faster than real time flies the same
mission; the wall clock only guards against an autopilot whose clock stopped. The
heartbeat's armed flag and mode are followed throughout: disarmed, another mode, a
refused command or no take-off progress end the flight with a FlightError naming it.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.control.allocation import Allocator
from companion.control.lift_margin import margin_limits
from companion.control.reference import ReferenceGenerator, Vec3
from mavio.adapter import TelemetryAdapter
from mavio.link import UdpEndpoint, mavlink
from mavio.tlog import TlogWriter
from mavio.wire import decode_state
from quadmodel import frames
from quadmodel.mission import Mission
from quadmodel.vehicle import effectiveness_matrix

PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO = 4
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_LAND = 2, 3, 6
TYPE_MASK_POS_VEL_YAW = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
# the mission's setpoints: position, velocity, acceleration (feed-forward) and yaw
TYPE_MASK_POS_VEL_ACC_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# what the flight follows, at vehicle-time rates (Hz)
STREAMS = {
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 2.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,  # PX4's echo of the setpoint in force: the latency
}
# what PX4's onboard link streams unasked and this flight does not read: off (in lockstep several
# times faster than real time, decoding them costs the companion more than its control does)
STREAMS_OFF = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    290, 291,  # ESC_INFO, ESC_STATUS (not in the common dialect pymavlink ships)
    mavlink.MAVLINK_MSG_ID_OPEN_DRONE_ID_LOCATION, mavlink.MAVLINK_MSG_ID_OPEN_DRONE_ID_SYSTEM,
)

# datagrams one pump reads when they are already queued (PX4 sends each message alone, and the
# estimator's three 250 Hz streams come at once): the wait loop's own work is paid once for them
PUMP_DATAGRAMS = 16
# what companion.autopilot.live_estimate.LiveEstimator reads (its motor outputs: the SERVO_OUTPUT_RAW it asks for)
ESTIMATOR_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "SERVO_OUTPUT_RAW",
                      "EXTENDED_SYS_STATE")  # fmt: skip
# what PX4's onboard link streams at high rates for the flight and its estimator: through the fast
# codec (its records read like pymavlink's messages); in lockstep pymavlink's decoding of these was a
# fifth of the companion's CPU, which a PX4 on 2 cores competes for
FAST_TELEMETRY = (*ESTIMATOR_MESSAGES, "POSITION_TARGET_LOCAL_NED")
# … and what it streams that a PX4 client never reads: only CRC-checked and recorded
UNREAD_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "ATTITUDE", "GLOBAL_POSITION_INT", "ODOMETRY", "ALTITUDE", "VFR_HUD", "ATTITUDE_TARGET", "GPS_RAW_INT",
    "POSITION_TARGET_GLOBAL_INT", "TIMESYNC"))  # fmt: skip


class FlightError(Exception):
    """The flight could not go on; the message says what happened, in one line."""


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
    subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW", 9: "PRECLAND"}
    name = mains.get(main, f"main {main}")
    return f"{name}.{subs.get(sub, sub)}" if main == PX4_MAIN_AUTO else name


@dataclass
class FlightRecord:
    """What the companion did and saw, per setpoint (mission time, ENU)."""

    t: list[float] = field(default_factory=list)
    p: list[tuple[float, float, float]] = field(default_factory=list)  # the autopilot's estimate
    p_d: list[tuple[float, float, float]] = field(default_factory=list)
    p_target: list[tuple[float, float, float]] = field(default_factory=list)
    trapped: list[bool] = field(default_factory=list)
    rho_hat: list[list[float]] = field(default_factory=list)  # the live estimate at each setpoint
    rho_sd: list[list[float]] = field(default_factory=list)
    f_total_max: list[float] = field(default_factory=list)  # the planner's force bound (N)
    estimator_events: list[tuple[float, int, str]] = field(default_factory=list)  # (mission s, motor, text)
    latency_ms: list[int] = field(default_factory=list)  # setpoint sent → in force at PX4, vehicle ms
    events: list[tuple[float, str]] = field(default_factory=list)  # (vehicle time s, text)
    statustext: list[tuple[float, int, str]] = field(default_factory=list)  # (vehicle s, severity, text)
    t0_vehicle_s: float | None = None  # vehicle time of mission t = 0
    autopilot_version: str | None = None
    phases: dict[str, float] = field(default_factory=dict)  # phase → vehicle time it began (s)
    link: dict = field(default_factory=dict)


class OffboardPlanner:
    """The APF reference of an autopilot-flown mission, one step per new state (pure): its
    limits from the live ρ̂ (companion.control.lift_margin: the balanced lift the motors have left
    bounds the force, the tilt, the braking and the speeds) or from the nominal motors, the
    reference propagated over the vehicle-time step, and the step recorded. Every OFFBOARD
    and GUIDED client flies through it."""

    def __init__(self, mission: Mission, rec: FlightRecord, uses_estimate: bool = True) -> None:
        P, C = mission.vehicle, mission.controller
        self.ms, self.rec, self.uses_estimate = mission, rec, uses_estimate
        self.ref = ReferenceGenerator(P.m, P.K, P.g, mission.obstacles, C.apf, C.repulsion_form, C.limits, C.leash_m)
        self.alloc = Allocator(effectiveness_matrix(P), P.f_max)
        # the autopilot's own controller tracks the reference and needs lift on top of it: the
        # bound handed to the reference is thrust_frac · L(ρ̂), of which it uses thrust_frac again
        # (0.64 of the balanced lift; direct mode, where this companion is the controller, 0.8)
        self.share = C.limits.thrust_frac
        self.lift_nominal = self.share * self.alloc.max_lift([1.0] * len(P.rotors))
        self.f_total_max = self.lift_nominal
        self.margin = margin_limits(P, C.limits, C.apf, self.lift_nominal, self.lift_nominal)
        self.t_last: float | None = None

    def _limits(self, rho: list[float]) -> None:
        P, C = self.ms.vehicle, self.ms.controller
        self.f_total_max = self.share * self.alloc.max_lift([min(max(r, 1e-3), 1.0) for r in rho])
        self.margin = margin_limits(P, C.limits, C.apf, self.f_total_max, self.lift_nominal)
        self.ref.limits, self.ref.gains = self.margin.limits, self.margin.gains

    def step(self, t: float, s, rho: list[float] | None = None,
             sd: list[float] | None = None) -> tuple[Vec3, Vec3, Vec3]:  # fmt: skip
        """The setpoint (position, velocity, acceleration; NED) answering state s at mission time t.

        The acceleration is the reference's own (the virtual mass's v̇_r), a feed-forward: PX4's
        position loop without it trails a reference braking at a m/s² by ≈ a/(MPC_XY_P·
        MPC_XY_VEL_P_ACC) ≈ 0.6 m per m/s² (0.7–0.8 m was seen on SIH in front of obstacle 3)."""
        if self.t_last is not None:
            self.ref.propagate(t - self.t_last)
        self.t_last = t
        tgt = self.ms.target.at(t)
        r = self.rec
        if rho is not None:
            if self.uses_estimate:
                self._limits(rho)
            r.rho_hat.append(rho)
            r.rho_sd.append(sd or [])
        self.ref.force_update(s.p, s.v, tgt.p, tgt.v, tgt.a, self.f_total_max)
        out = self.ref.output()
        r.t.append(t)
        r.p.append(s.p)
        r.p_d.append(out.p_d)
        r.p_target.append(tgt.p)
        r.trapped.append(bool(out.trapped))
        r.f_total_max.append(self.f_total_max)
        return frames.enu_to_ned(out.p_d), frames.enu_to_ned(out.v_d), frames.enu_to_ned(self.ref.acceleration())


def fly_mission(fl, duration_s: float, log: Callable[[str], None] = print, quiet: bool = False,
                heartbeat_timeout_s: float = 60.0,
                pace: Callable[[bool], None] | None = None) -> tuple[float, float]:  # fmt: skip
    """The phases of every autopilot-flown mission, in order: heartbeat, estimate, arm and
    take-off, the switch (OFFBOARD / GUIDED), the mission, landing. pace(on): from the take-off
    to the landing a lockstep simulator waits for this client (orchestrate.Epoch). Returns
    (mission wall s, mission vehicle s)."""
    fl.connect(wall_timeout_s=heartbeat_timeout_s)
    fl.ready()
    fl.arm_and_take_off()
    if pace is not None:
        pace(True)
    fl.enter_offboard()
    wall_mission, v_mission = time.monotonic(), fl.clock.s

    def progress(t: float) -> None:
        if not quiet and int(t) % 5 == 0:
            s = fl.state
            log(f"companion: t = {t:5.1f} s  p = ({s.p[0]:6.2f}, {s.p[1]:6.2f}, {s.p[2]:6.2f}) m (estimate)")

    fl.fly(duration_s, progress)
    mission = time.monotonic() - wall_mission, fl.clock.s - v_mission
    if pace is not None:
        pace(False)
    fl.land()
    return mission


def arm_retrying(flight, arm: Callable[[], None], within_s: float) -> None:
    """Arm, retried each second of vehicle time while the autopilot refuses (PX4 reports its
    pre-arm checks as events, not in SYS_STATUS); after within_s, one line with its reason."""
    start = flight.clock.s
    while True:
        try:
            arm()
            return
        except FlightError as e:
            if "refused" not in str(e) or flight.clock.s - start > within_s:
                why = flight.why_not_ready() if flight.why_not_ready else ""
                who = getattr(flight, "autopilot_name", "PX4")
                raise FlightError(f"{e}{f'; {who} says: {why}' if why else ''}") from None
            flight.sleep(1.0)


class VehicleClock:
    """The autopilot's time from what it sends: the newest time_boot_ms seen (s)."""

    def __init__(self) -> None:
        self.s = -1.0
        self.wall = time.monotonic()

    def see(self, msg) -> None:
        ms = getattr(msg, "time_boot_ms", None)
        if ms is not None and ms * 1e-3 > self.s:
            self.s = ms * 1e-3
            self.wall = time.monotonic()


class Px4Offboard:
    """The PX4 OFFBOARD client; its link, clock, waits, commands and mission loop are shared
    with ArduPilot's GUIDED client (guided.py), which overrides the autopilot-specific hooks:
    mode_name, mission_mode_ok and send_setpoint."""

    autopilot_name = "PX4"
    mission_mode = "OFFBOARD"
    fast_telemetry: tuple[str, ...] = FAST_TELEMETRY
    unread_ids: frozenset[int] = UNREAD_IDS

    def __init__(self, mission: Mission, listen: tuple[str, int], tlog_path: str | None = None,
                 log: Callable[[str], None] = print, rate_hz: float = 50.0, takeoff_alt_m: float = 2.5,
                 stall_s: float = 10.0, ack_timeout_s: float = 5.0) -> None:  # fmt: skip
        self.ms = mission
        tlog = TlogWriter(tlog_path) if tlog_path else None
        self.ep = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, bind=listen, tlog=tlog)
        self.ep.fast_ids = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in self.fast_telemetry)
        self.ep.skip_ids = self.unread_ids
        self.log = log
        self.rate_hz = rate_hz
        self.takeoff_alt_m = takeoff_alt_m
        self.stall_s = stall_s  # wall seconds without the vehicle's clock moving: it has stopped
        self.ack_timeout_s = ack_timeout_s  # wall seconds for a COMMAND_ACK
        self.link_timeout_s = 0.5  # wall seconds without a new state in the mission: telemetry lost (said once)
        self.clock = VehicleClock()
        self.adapter = TelemetryAdapter()
        self.state = None
        self.state_new = False
        self.target = (1, 1)
        self.armed = False
        self.custom_mode = 0
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.home = False
        self.why_not_ready: Callable[[], str] | None = None  # the autopilot's own account
        self.rec = FlightRecord()
        self._acks: list = []
        self._sent: dict[tuple[float, float, float], int] = {}  # float32 NED position → vehicle ms it was sent
        self._watch: str | None = None  # the mode the flight must stay in (None: not checked)
        self.on_start: Callable[[float], None] | None = None  # called with the vehicle time of t = 0
        self.on_message: Callable[[object], None] | None = None  # every message from the autopilot
        # after each read, the vehicle time processed: a lockstep simulator paces itself to it (sim_bridge.control)
        self.on_clock: Callable[[float], None] | None = None
        # the live effectiveness estimate (companion.autopilot.live_estimate): fed every message, published
        # at 10 Hz of vehicle time; with planner_uses_estimate its ρ̂ bounds the planner's force
        self.estimator = None
        self.planner_uses_estimate = True
        self.publish_period_s = 0.1

    # -- link ------------------------------------------------------------------------
    def _pump(self, timeout_s: float) -> None:
        """Read the next datagram (waiting up to timeout_s), then those already queued behind
        it (up to PUMP_DATAGRAMS: an autopilot sends a message a datagram, several at once),
        then report the vehicle time processed once."""
        if self._read(timeout_s):
            n = 1
            while n < PUMP_DATAGRAMS and self._read(0.0):
                n += 1
        if self.on_clock is not None:
            self.on_clock(self.clock.s)

    def _read(self, timeout_s: float) -> bool:
        """One datagram's messages handled; False if none came."""
        msgs = self.ep.recv(timeout_s)
        for msg in msgs:
            self.clock.see(msg)
            kind = msg.get_type()
            if self.on_message is not None:
                self.on_message(msg)
            if self.estimator is not None:
                self.estimator.feed(msg)
            if kind == "HEARTBEAT":
                if (msg.get_srcSystem(), msg.get_srcComponent()) == self.target:
                    self._heartbeat(msg)
            elif kind == "COMMAND_ACK":
                self._acks.append(msg)
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                self.rec.statustext.append((self.clock.s, msg.severity, text.rstrip("\x00")))
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
            elif kind == "HOME_POSITION":
                self.home = True
            elif kind == "POSITION_TARGET_LOCAL_NED" and self._sent:
                sent = self._sent.get((msg.x, msg.y, msg.z))
                if sent is not None:  # the setpoint in force, sent at vehicle time `sent`
                    self.rec.latency_ms.append(msg.time_boot_ms - sent)
            elif kind == "AUTOPILOT_VERSION":
                self.rec.autopilot_version = _version(msg)
            fields = self.adapter.feed(msg)
            if fields is not None:
                self.state = decode_state(fields)
                # the reference reads position and velocity: a new one is what a setpoint answers
                self.state_new = self.state_new or kind == "LOCAL_POSITION_NED"
        return bool(msgs)

    def _heartbeat(self, msg) -> None:
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        was, self.armed = self.armed, armed
        mode = self.mode_name(msg.custom_mode)
        if msg.custom_mode != self.custom_mode:
            self.custom_mode = msg.custom_mode
            self._event(f"mode {mode}")
        if was != armed:
            self._event("armed" if armed else "disarmed")
        if self._watch is not None:
            if not armed:
                raise FlightError(f"disarmed by the autopilot during {self._watch} at vehicle time "
                                  f"{self.clock.s:.2f} s{self._last_text()}")  # fmt: skip
            if self._watch == "the mission" and not self.mission_mode_ok(msg.custom_mode):
                raise FlightError(f"the autopilot left {self.mission_mode} for {mode} during the mission at vehicle "
                                  f"time {self.clock.s:.2f} s{self._last_text()}")  # fmt: skip

    def mode_name(self, custom_mode: int) -> str:
        return px4_mode_name(custom_mode)

    def mission_mode_ok(self, custom_mode: int) -> bool:
        """Whether the heartbeat's mode is the one the mission is flown in."""
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    def _last_text(self) -> str:
        return f" (last message: {self.rec.statustext[-1][2]!r})" if self.rec.statustext else ""

    def _event(self, text: str) -> None:
        self.rec.events.append((self.clock.s, text))
        self.log(f"companion: [{self.clock.s:8.2f} s] {text}")

    def send(self, msg) -> None:
        self.ep.send(msg)

    def wait(self, done: Callable[[], bool], vehicle_s: float, what: str,
             during: Callable[[], None] | None = None) -> None:  # fmt: skip
        """Pump until done() holds (calling during() after each read); FlightError after
        vehicle_s of vehicle time heard (or when its clock stops for stall_s of wall time).
        A clock back after a silence (link_timeout_s of wall time) has leapt over time nobody
        heard: the wait counts on from where it resumed. Counted against the wait, a 4 s
        silence ended it at the first message back when that was not the state awaited."""
        start = self.clock.s
        while not done():
            heard_wall, heard_s = self.clock.wall, self.clock.s
            self._pump(0.05)
            if start >= 0.0 and self.clock.wall - heard_wall > self.link_timeout_s:
                start += self.clock.s - heard_s
            if during is not None:
                during()
            if start >= 0.0 and self.clock.s - start > vehicle_s:
                # the clock may have leapt (the autopilot's host stalled, then sent a burst): what
                # is already queued may hold the answer, stamped within the wait
                while not done() and self._read(0.0):
                    pass
                if done():
                    break
                raise FlightError(f"{what}: not within {vehicle_s:g} s of vehicle time{self._last_text()}")
            if time.monotonic() - self.clock.wall > self.stall_s:
                raise FlightError(f"{what}: the autopilot's clock stopped (nothing new for {self.stall_s:g} s)")
            if start < 0.0:
                start = self.clock.s

    def sleep(self, vehicle_s: float) -> None:
        """Let vehicle_s of the vehicle's time pass (pumping the link meanwhile)."""
        until = self.clock.s + vehicle_s
        self.wait(lambda: self.clock.s >= until, vehicle_s + 1.0, "vehicle time")

    def command(self, cmd: int, *params: float, what: str, during: Callable[[], None] | None = None) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.clear()
        self.send(mavlink.MAVLink_command_long_message(self.target[0], self.target[1], cmd, 0, *p))
        deadline = time.monotonic() + self.ack_timeout_s
        while time.monotonic() < deadline:
            self._pump(0.02)
            if during is not None:
                during()
            for ack in self._acks:
                if ack.command != cmd:
                    continue
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    continue
                if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                    name = mavlink.enums["MAV_RESULT"][ack.result].name if ack.result in \
                        mavlink.enums["MAV_RESULT"] else str(ack.result)  # fmt: skip
                    raise FlightError(f"{what} refused by the autopilot ({name}){self._last_text()}")
                self._event(f"{what} accepted")
                return
        raise FlightError(f"{what}: no COMMAND_ACK within {self.ack_timeout_s:g} s")

    # -- phases ----------------------------------------------------------------------
    def connect(self, wall_timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + wall_timeout_s
        while time.monotonic() < deadline:
            for msg in self.ep.recv(0.2):
                self.clock.see(msg)
                if msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    self.target = (msg.get_srcSystem(), msg.get_srcComponent())
                    self.ep.allowed = {self.target}
                    self._event(f"autopilot {self.target[0]}:{self.target[1]} found")
                    streams = dict(STREAMS)
                    if self.estimator is not None:
                        for mid, hz in self.estimator.requested_streams():
                            streams[mid] = max(hz, streams.get(mid, 0.0))
                    for mid, hz in streams.items():
                        self.request_stream(mid, hz)
                    for mid in STREAMS_OFF:
                        self.request_stream(mid, 0.0)
                    self.send(mavlink.MAVLink_command_long_message(
                        *self.target, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))  # fmt: skip
                    return
        raise FlightError(f"no autopilot heartbeat within {wall_timeout_s:g} s")

    def request_stream(self, msg_id: int, hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL at hz of vehicle time (0: off). Not waited for: a stream the
        autopilot does not have is simply not sent."""
        interval = 1e6 / hz if hz > 0.0 else -1.0
        self.send(mavlink.MAVLink_command_long_message(*self.target, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       float(msg_id), interval, 0, 0, 0, 0, 0))  # fmt: skip

    def ready(self, vehicle_s: float = 60.0) -> None:
        """A position estimate with a home, then arming: PX4 reports its pre-arm checks as
        events, not in SYS_STATUS, so an arm refused while they fail is retried each
        second of vehicle time until vehicle_s has passed."""
        self.rec.phases["wait for estimate"] = self.clock.s
        self.wait(lambda: self.state is not None and self.home, vehicle_s, "a position estimate with a home")
        self._event("position estimate and home")

    def arm_and_take_off(self, vehicle_s: float = 30.0, arm_within_s: float = 60.0) -> None:
        self.rec.phases["arm"] = self.clock.s
        arm_retrying(self, lambda: self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm"), arm_within_s)
        self.rec.phases["armed"] = self.clock.s
        self.wait(lambda: self.armed, 5.0, "armed state in the heartbeat")
        self._watch = "take-off"
        self.rec.phases["take-off"] = self.clock.s
        nan = math.nan
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan, what="take-off")
        z0 = self.state.p[2]

        def up() -> bool:
            return (self.state.p[2] - z0 > self.takeoff_alt_m - 0.3
                    and self.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)  # fmt: skip

        self.wait(up, vehicle_s, f"take-off to {self.takeoff_alt_m:g} m")
        self._event(f"take-off done at {self.state.p[2]:.2f} m")

    def _hold(self, p_enu) -> None:
        pn = frames.enu_to_ned(p_enu)
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(self.clock.s * 1000), *self.target, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_POS_VEL_YAW,
            *pn, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._yaw_ned(), 0.0))  # fmt: skip

    def _yaw_ned(self) -> float:
        return frames.wrap_pi(math.pi / 2 - self.ms.controller.psi_d_rad)

    def enter_offboard(self, stream_s: float = 0.6) -> None:
        """PX4 takes OFFBOARD only once setpoints stream (> 2 Hz): hold the current position,
        streamed at rate_hz of vehicle time, for stream_s before the switch and on until the
        heartbeat shows OFFBOARD (a pause there would trip PX4's offboard-loss failsafe)."""
        self.rec.phases["offboard"] = self.clock.s
        period = 1.0 / self.rate_hz
        hold = self.state.p
        due = [self.clock.s]

        def stream() -> None:
            if self.clock.s >= due[0]:
                self._hold(hold)
                due[0] = self.clock.s + period

        until = self.clock.s + stream_s
        self.wait(lambda: self.clock.s >= until, stream_s + 1.0, "vehicle time while streaming setpoints", stream)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     float(PX4_MAIN_OFFBOARD), what="mode OFFBOARD", during=stream)  # fmt: skip
        self.wait(lambda: (self.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD, 5.0, "OFFBOARD in the heartbeat",
                  stream)  # fmt: skip

    def fly(self, duration_s: float, progress: Callable[[float], None] | None = None) -> None:
        """The mission: one setpoint per new state, t = 0 now."""
        t0 = self.rec.t0_vehicle_s = self.clock.s
        self._watch = "the mission"
        self.rec.phases["mission"] = t0
        if self.on_start is not None:
            self.on_start(t0)
        self._event("mission t = 0")
        est = self.estimator
        planner = OffboardPlanner(self.ms, self.rec, self.planner_uses_estimate)
        next_pub = 0.0
        t_last = None
        period = 1.0 / self.rate_hz
        next_progress = 0.0
        lost = [None]  # wall time the telemetry was found lost, while it is

        def silence() -> None:  # setpoints answer states: none come, none go; say so once
            if lost[0] is None and time.monotonic() - self.clock.wall > self.link_timeout_s:
                lost[0] = time.monotonic()
                self._notice(mavlink.MAV_SEVERITY_CRITICAL, f"failsafe: telemetry lost for {self.link_timeout_s:g} s, "
                             "setpoints stopped")  # fmt: skip

        while True:
            self.state_new = False
            self.wait(lambda: self.state_new, 2.0, "state from the autopilot", silence)
            if lost[0] is not None:
                self._notice(mavlink.MAV_SEVERITY_NOTICE, f"telemetry back after {time.monotonic() - lost[0]:.1f} s")
                lost[0] = None
            t = self.clock.s - t0
            if t_last is not None and t - t_last < 0.5 * period:
                continue
            if t > duration_s:
                break
            t_last = t
            rho = sd = None
            if est is not None:
                rho, sd, _ = est.estimate()
                if t >= next_pub:
                    for m in est.messages(int(self.clock.s * 1000)):
                        self.send(m)
                    next_pub = t + self.publish_period_s
            pn, vn, an = planner.step(t, self.state, rho, sd)
            self.send_setpoint(planner, pn, vn, an, int(self.clock.s * 1000))
            if progress is not None and t >= next_progress:
                progress(t)
                next_progress = t + 1.0
        self._watch = None
        if est is not None:
            self.rec.estimator_events = [(ev.t - t0, ev.motor, ev.text) for ev in est.events]
        self._event(f"mission done at t = {duration_s:g} s")

    def _notice(self, severity: int, text: str) -> None:
        """A STATUSTEXT to the autopilot (which forwards it to ground stations) and the record."""
        self._event(text)
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    def send_setpoint(self, planner: OffboardPlanner, pn, vn, an, now_ms: int) -> None:
        """The planner's step as SET_POSITION_TARGET_LOCAL_NED (p_d, v_d, a_d, yaw; NED)."""
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            now_ms, *self.target, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_POS_VEL_ACC_YAW,
            *pn, *vn, *an, self._yaw_ned(), 0.0))  # fmt: skip
        if len(self._sent) > 512:
            self._sent.clear()
        self._sent[_f32(pn)] = now_ms

    def land(self, vehicle_s: float = 90.0) -> None:
        self.rec.phases["land"] = self.clock.s
        self._watch = "landing"
        self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, what="land")
        self._watch = None  # the autopilot disarms itself on the ground: that is the end
        self.wait(lambda: not self.armed, vehicle_s, "landing and disarm")
        self.rec.phases["disarmed"] = self.clock.s
        self._event(f"landed and disarmed at {self.state.p[2]:.2f} m")

    def close(self) -> None:
        self.rec.link = self.ep.stats.as_dict()
        self.ep.close()


def _f32(v) -> tuple[float, float, float]:
    """A vector as it comes back in a float32 MAVLink field."""
    return tuple(struct.unpack("<3f", struct.pack("<3f", *v)))  # type: ignore[return-value]


def _version(msg) -> str:
    """AUTOPILOT_VERSION as "vMAJOR.MINOR.PATCH (git hash)": PX4 puts the first bytes of its
    git hash in flight_custom_version, lowest byte first."""
    v = msg.flight_sw_version
    git = bytes(msg.flight_custom_version)[::-1].hex().rstrip("0")
    num = f"v{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"
    return f"{num} ({git})" if git else num
