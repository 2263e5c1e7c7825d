"""The same OFFBOARD flight as flight.py's Px4Offboard, through MAVSDK 4 (the native binding).

MAVSDK's plugins do the work they have an API for: Action (arm, take-off, land), Offboard
(the setpoints, and the switch to OFFBOARD), Telemetry (armed flag and flight mode from
the heartbeat, landed state, home, status texts, and the stream rates it has setters for),
Info (the autopilot's version). MavlinkDirect does what they do not: it publishes the live
estimate (NAMED_VALUE_FLOAT RHO1..4/RHOSD1..4, DEBUG_FLOAT_ARRAY, STATUSTEXT) and sends the
commands without a plugin (SET_MESSAGE_INTERVAL for SERVO_OUTPUT_RAW).

The raw telemetry (the state from LOCAL_POSITION_NED and ATTITUDE_QUATERNION: Telemetry's
position_velocity_ned has no timestamp, and every wait here is in the vehicle's own time,
time_boot_ms; the estimator's HIGHRES_IMU, SERVO_OUTPUT_RAW, EXTENDED_SYS_STATE) comes in
one of two ways (`intake`):

- "pymavlink" (the default): the project's UdpEndpoint owns the socket (its decoding, its
  counts, a tlog of both directions), and MAVSDK is a raw:// connection fed every datagram
  from the autopilot; what MAVSDK sends goes out on that socket, into that tlog.
- "direct": MAVSDK owns the socket; MavlinkDirect subscriptions bring those messages as
  JSON. MAVSDK keeps no tlog; the tlog then holds only what this client publishes.

Either way the messages go through the very TelemetryAdapter and LiveEstimator the
pymavlink client uses, so a state and an estimate mean the same in both clients.

MAVSDK calls back on its own thread (and the "pymavlink" intake reads on one of its own);
they only record under a lock and notify, and the phases, in the caller's thread, wait on
that condition. The estimator is fed on the caller's thread while it waits, so the state
never queues behind it. What ends a flight (a disarm, a mode change during the mission) is
noticed in a callback and raised as a FlightError in the caller's thread at its next wait.
The phases, their order, their vehicle-time timeouts and the APF reference are those of
Px4Offboard; the mission loop wakes on each new position (wake_on="state": on each new
state, as Px4Offboard).

MAVSDK also re-sends the latest setpoint on its own at 20 Hz of wall time once one is set,
until the heartbeat shows another mode (harmless: the companion sends a fresh one per
position, faster than that in vehicle time).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from types import SimpleNamespace

from companion.autopilot.flight import (
    ESTIMATOR_MESSAGES,
    STREAMS,
    UNREAD_IDS,
    FlightError,
    FlightRecord,
    OffboardPlanner,
    VehicleClock,
    arm_retrying,
)
from mavio.adapter import TelemetryAdapter
from mavio.link import UdpEndpoint, mavlink
from mavio.tlog import TlogWriter
from mavio.wire import decode_state
from quadmodel import frames
from quadmodel.mission import Mission

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}  # fmt: skip
# Telemetry's FlightMode → the names flight.px4_mode_name gives (the same event texts in both clients)
MODE_NAMES = {"READY": "AUTO.READY", "TAKEOFF": "AUTO.TAKEOFF", "HOLD": "AUTO.LOITER", "MISSION": "AUTO.MISSION",
              "RETURN_TO_LAUNCH": "AUTO.RTL", "LAND": "AUTO.LAND", "FOLLOW_ME": "AUTO.FOLLOW"}  # fmt: skip
# the streams the flight asks for are flight.STREAMS (and the estimator's), less the HEARTBEAT at 2 Hz
# that PX4 refuses (MAV_RESULT_FAILED: it sends its heartbeat at 1 Hz whatever is asked); those
# Telemetry has a rate setter for go through it, the others through MavlinkDirect's COMMAND_LONG
TELEMETRY_RATES = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "position_velocity_ned",
                   mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_quaternion",
                   mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "landed_state",
                   mavlink.MAVLINK_MSG_ID_HOME_POSITION: "home",
                   mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "imu"}  # fmt: skip
STATE_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")
_ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in ESTIMATOR_MESSAGES}
# intake "pymavlink": what this client never reads is only CRC-checked and recorded (flight.UNREAD_IDS;
# MAVSDK parses them all the same)


def _quiet_log(level, message, file, line) -> bool:
    """MAVSDK's own log once no flight records it: DEBUG and INFO dropped, WARN and ERROR printed."""
    return level < 2


class _Raw(SimpleNamespace):
    """A MavlinkDirect message as the adapters read a pymavlink one: fields as attributes."""

    def get_type(self) -> str:
        return self.message_name


class _TapEndpoint(UdpEndpoint):
    """The project's UDP endpoint (its decoding, counts and tlog), with every datagram from the
    autopilot also handed, as it came, to `tap` (MAVSDK's raw connection)."""

    tap: Callable[[bytes], None] | None = None

    def _ingest(self, data: bytes) -> list:
        if self.tap is not None:
            self.tap(data)
        return super()._ingest(data)


class MavsdkPx4Offboard:
    def __init__(self, mission: Mission, listen: tuple[str, int], tlog_path: str | None = None,
                 log: Callable[[str], None] = print, rate_hz: float = 50.0, takeoff_alt_m: float = 2.5,
                 stall_s: float = 10.0, ack_timeout_s: float = 5.0, wake_on: str = "position",
                 intake: str = "pymavlink") -> None:  # fmt: skip
        if wake_on not in ("state", "position"):
            raise ValueError(f"wake_on {wake_on!r}: state or position")
        if intake not in ("pymavlink", "direct"):
            raise ValueError(f"intake {intake!r}: pymavlink or direct")
        try:
            import mavsdk
            from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        except ImportError as e:  # the package, or its native library
            raise FlightError(f"MAVSDK is not usable here: {e}") from None
        self.ms = mission
        self.log = log
        self.rate_hz = rate_hz
        self.takeoff_alt_m = takeoff_alt_m
        self.stall_s = stall_s  # wall seconds without the vehicle's clock moving: it has stopped
        self.ack_timeout_s = ack_timeout_s  # kept for the interface: MAVSDK times its commands itself
        tlog = self._init_link(intake, tlog_path)
        self._init_flight_state(wake_on)
        self.version = mavsdk.__version__
        mavsdk.log_subscribe(self._mavsdk_log)
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.component_id = MAV_COMP_ID_ONBOARD_COMPUTER  # the pymavlink client's identity: system 1, component 191
        self.sdk = Mavsdk(cfg)
        cfg.destroy()
        url = f"udpin://{listen[0]}:{listen[1]}" if intake == "direct" else "raw://"
        result = self.sdk.add_any_connection(url)
        if result != ConnectionResult.SUCCESS:
            self.sdk.destroy()
            raise FlightError(f"MAVSDK could not listen on {url} ({ConnectionResult(result).name})")
        if intake == "pymavlink":
            self._open_pymavlink_intake(listen, tlog)

    def _init_link(self, intake: str, tlog_path: str | None) -> TlogWriter | None:
        """The intake's fields and the tlog (returned: intake "pymavlink" hands it to its endpoint)."""
        # where the raw telemetry comes in (see the module docstring): "pymavlink", the project's UDP
        # endpoint owns the socket and MAVSDK is fed its bytes over a raw:// connection; "direct", MAVSDK
        # owns the socket and MavlinkDirect subscriptions bring the raw messages (as JSON)
        self.intake = intake
        tlog = TlogWriter(tlog_path) if tlog_path else None
        # intake "direct": MAVSDK keeps no tlog; this one holds what the client itself publishes through
        # MavlinkDirect (the estimate), as the pymavlink client records it: system 1, component 191
        self.tlog = tlog if intake == "direct" else None
        self._packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER)
        self.ep: _TapEndpoint | None = None
        self._reader: threading.Thread | None = None
        self._closing = False
        return tlog

    def _init_flight_state(self, wake_on: str) -> None:
        """What the callbacks record and the phases wait on, before anything has come in."""
        # what wakes the mission loop: only a new position (the default: the reference reads p and v,
        # nothing of the attitude), or every new state, LOCAL_POSITION_NED or ATTITUDE_QUATERNION, as
        # Px4Offboard does (its setpoints then lock onto the attitude's arrivals, each using a position
        # about half a period old)
        self.wake_on = wake_on
        self.clock = VehicleClock()
        self.adapter = TelemetryAdapter()
        self.state = None
        self.state_usec = -1  # vehicle time (µs) of self.state: the newer of its two messages
        self.state_seq = 0
        self.target = (1, 1)
        self.armed = False
        self.mode = ""  # Telemetry's FlightMode name
        self.landed_state = ""  # Telemetry's LandedState name
        self.home = False
        self.why_not_ready: Callable[[], str] | None = None  # the autopilot's own account
        self.rec = FlightRecord()
        self.on_start: Callable[[float], None] | None = None  # called with the vehicle time of t = 0
        # every raw message the intake decodes (intake "direct": only those subscribed, the state's and
        # the estimator's), on the caller's thread while it waits
        self.on_message: Callable[[object], None] | None = None
        # the live effectiveness estimate (companion.autopilot.live_estimate), as Px4Offboard's: fed every
        # message it reads, published at 10 Hz of vehicle time; with planner_uses_estimate its ρ̂
        # bounds the planner's force
        self.estimator = None
        self.planner_uses_estimate = True
        self.publish_period_s = 0.1
        # per mission setpoint: (state µs, its position's time_boot_ms, vehicle clock s at send, N, E, D)
        self.sent: list[tuple[int, int, float, float, float, float]] = []
        self._watch: str | None = None
        self._fault: str | None = None
        self._cv = threading.Condition()
        self._est_queue: deque = deque()  # the estimator's messages, fed on the caller's thread
        self._rx: dict[str, int] = {}
        self._bad_json = 0
        self.system = self.action = self.offboard = self.telemetry = self.direct = self.info = None

    def _open_pymavlink_intake(self, listen: tuple[str, int], tlog: TlogWriter | None) -> None:
        """Intake "pymavlink": the project's endpoint on `listen`, tapped into MAVSDK's raw connection; its reader."""
        try:
            self.ep = _TapEndpoint(1, MAV_COMP_ID_ONBOARD_COMPUTER, bind=listen, tlog=tlog)
        except OSError as e:
            self.sdk.destroy()
            raise FlightError(f"cannot listen on {listen[0]}:{listen[1]}: {e.strerror}") from None
        self.ep.fast_ids = frozenset(_ID.values())
        self.ep.skip_ids = UNREAD_IDS
        self.ep.tap = self.sdk.pass_received_raw_bytes
        self.sdk.subscribe_raw_bytes_to_be_sent(self._to_autopilot)
        self._reader = threading.Thread(target=self._read, name="companion-intake", daemon=True)
        self._reader.start()

    # -- callbacks (MAVSDK's thread): record, notify, never raise -------------------------
    def _mavsdk_log(self, level, message: str, file, line) -> bool:
        if level >= 2:  # WARN, ERROR: keep them in the record; DEBUG and INFO stay quiet
            self.rec.events.append((self.clock.s, f"MAVSDK: {message}"))
        return True

    def _on_message(self, m, _ud) -> None:
        """Intake "direct": a MavlinkDirect message (MAVSDK's callback thread)."""
        try:
            msg = _Raw(**json.loads(m.fields_json))
        except (ValueError, TypeError):
            self._bad_json += 1
            return
        self._rx[m.message_name] = self._rx.get(m.message_name, 0) + 1
        self._take(msg, m.message_name)

    def _read(self) -> None:
        """Intake "pymavlink": the endpoint's reader thread; MAVSDK gets each datagram first."""
        ep = self.ep
        while not self._closing:
            try:
                msgs = ep.recv(0.1)
            except OSError:  # closed under us
                return
            for msg in msgs:
                self._take(msg, msg.get_type())

    def _to_autopilot(self, data: bytes) -> None:
        """Intake "pymavlink": what MAVSDK sends (MAVSDK's thread), out on the endpoint's socket,
        into its tlog."""
        ep = self.ep
        if ep is None or ep.peer is None or self._closing:
            return  # before the autopilot's first datagram there is nowhere to send
        try:
            ep.sock.sendto(data, ep.peer)
        except OSError:
            return
        ep.stats.tx_packets += 1
        if ep.tlog is not None:
            ep.tlog.write(data)

    def _take(self, msg, kind: str) -> None:
        """One raw message in (the intake's thread): the vehicle's clock and the state here, the
        rest (the estimator, on_message) queued for the caller's thread."""
        if self.estimator is not None or self.on_message is not None:
            self._est_queue.append(msg)
        if kind not in STATE_MESSAGES:
            return
        with self._cv:
            self.clock.see(msg)
            fields = self.adapter.feed(msg)
            if fields is not None:
                self.state = decode_state(fields)
                self.state_usec = fields.time_usec
                if self.wake_on == "state" or kind == "LOCAL_POSITION_NED":
                    self.state_seq += 1
            self._cv.notify_all()

    def _drain(self) -> None:
        """The queued messages to on_message and the estimator, in arrival order (caller's thread)."""
        q, est, hook = self._est_queue, self.estimator, self.on_message
        while q:
            msg = q.popleft()
            if hook is not None:
                hook(msg)
            if est is not None:
                est.feed(msg)

    def _on_armed(self, armed: bool, _ud) -> None:
        with self._cv:
            was, self.armed = self.armed, bool(armed)
            if was != self.armed:
                self._event("armed" if self.armed else "disarmed")
            if self._watch is not None and not self.armed and self._fault is None:
                self._fault = (f"disarmed by the autopilot during {self._watch} at vehicle time "
                               f"{self.clock.s:.2f} s{self._last_text()}")  # fmt: skip
            self._cv.notify_all()

    def _on_flight_mode(self, mode, _ud) -> None:
        with self._cv:
            name = mode.name
            if name != self.mode:
                self.mode = name
                self._event(f"mode {MODE_NAMES.get(name, name)}")
            if self._watch == "the mission" and name != "OFFBOARD" and self._fault is None:
                self._fault = (f"the autopilot left OFFBOARD for {MODE_NAMES.get(name, name)} during the mission at "
                               f"vehicle time {self.clock.s:.2f} s{self._last_text()}")  # fmt: skip
            self._cv.notify_all()

    def _on_landed_state(self, state, _ud) -> None:
        with self._cv:
            self.landed_state = state.name
            self._cv.notify_all()

    def _on_home(self, _home, _ud) -> None:
        with self._cv:
            self.home = True
            self._cv.notify_all()

    def _on_status_text(self, st, _ud) -> None:
        with self._cv:  # MAVSDK's StatusTextType runs DEBUG 0 … EMERGENCY 7; MAV_SEVERITY the other way
            self.rec.statustext.append((self.clock.s, 7 - int(st.type), st.text.rstrip("\x00")))

    # -- waiting ---------------------------------------------------------------------
    def _last_text(self) -> str:
        return f" (last message: {self.rec.statustext[-1][2]!r})" if self.rec.statustext else ""

    def _event(self, text: str) -> None:
        self.rec.events.append((self.clock.s, text))
        self.log(f"companion: [{self.clock.s:8.2f} s] {text}")

    def _check(self) -> None:
        if self._fault is not None:
            fault, self._fault = self._fault, None
            raise FlightError(fault)

    def wait(self, done: Callable[[], bool], vehicle_s: float, what: str) -> None:
        """Until done() holds (evaluated under the lock); FlightError after vehicle_s of
        vehicle time, when the vehicle's clock stops for stall_s of wall time, or when a
        callback saw the flight end."""
        start = self.clock.s
        while True:
            with self._cv:
                self._check()
                if done():
                    return
                if start >= 0.0 and self.clock.s - start > vehicle_s:
                    raise FlightError(f"{what}: not within {vehicle_s:g} s of vehicle time{self._last_text()}")
                if time.monotonic() - self.clock.wall > self.stall_s:
                    raise FlightError(f"{what}: the autopilot's clock stopped (nothing new for {self.stall_s:g} s)")
                if start < 0.0:
                    start = self.clock.s
            self._drain()  # while nothing is due: after a setpoint, before the next wait
            with self._cv:
                if not done() and self._fault is None:
                    self._cv.wait(0.05)

    def sleep(self, vehicle_s: float) -> None:
        """Let vehicle_s of the vehicle's time pass."""
        until = self.clock.s + vehicle_s
        self.wait(lambda: self.clock.s >= until, vehicle_s + 1.0, "vehicle time")

    def command(self, cmd: int, *params: float, what: str) -> None:
        """A COMMAND_LONG without a plugin of its own, through MavlinkDirect (which
        retransmits and waits for the final COMMAND_ACK)."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        body = {"target_system": self.target[0], "target_component": self.target[1], "command": cmd,
                "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        try:
            ack = self.direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, *self.target, json.dumps(body)))
        except MavlinkDirectError as e:
            raise FlightError(f"{what}: no COMMAND_ACK ({e.result.name})") from None
        result = json.loads(ack.fields_json).get("result", -1)
        if result != 0:
            raise FlightError(f"{what} refused by the autopilot ({MAV_RESULT_NAMES.get(result, result)})"
                              f"{self._last_text()}")  # fmt: skip

    def request_stream(self, msg_id: int, hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: through Telemetry's rate setter where it has one."""
        what = TELEMETRY_RATES.get(msg_id)
        if what is None:
            self.command(MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz, what=f"stream {msg_id} at {hz:g} Hz")
            return
        try:
            getattr(self.telemetry, f"set_rate_{what}")(hz)
        except Exception as e:  # noqa: BLE001 - a TelemetryError, or one from the ack it waits for
            raise FlightError(f"stream {what} at {hz:g} Hz: refused by the autopilot ({e})") from None

    def publish(self, msg) -> None:
        """A pymavlink message (the estimator's NAMED_VALUE_FLOAT, DEBUG_FLOAT_ARRAY, STATUSTEXT)
        sent as it is through MavlinkDirect, and recorded in the tlog."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        for k, v in fields.items():
            if isinstance(v, bytes):
                fields[k] = v.rstrip(b"\x00").decode(errors="replace")
        kind = msg.get_type()
        try:
            self.direct.send_message(MavlinkMessage(kind, 0, 0, 0, 0, json.dumps(fields)))
        except MavlinkDirectError as e:
            why = f"{kind} not sent ({e.result.name})"
            self._rx[why] = self._rx.get(why, 0) + 1
            return
        if self.tlog is not None:
            self.tlog.write(msg.pack(self._packer))

    def _action(self, call, what: str) -> None:
        """An Action/Offboard call: its refusal as a FlightError in one line."""
        from mavsdk import MavsdkError

        try:
            call()
        except MavsdkError as e:
            result = getattr(e, "result", None)
            name = result.name if result is not None else str(e)
            if name == "TIMEOUT":
                raise FlightError(f"{what}: no COMMAND_ACK (MAVSDK timed out)") from None
            raise FlightError(f"{what} refused by the autopilot ({name}){self._last_text()}") from None
        with self._cv:
            self._event(f"{what} accepted")
            self._check()

    # -- phases ----------------------------------------------------------------------
    def connect(self, wall_timeout_s: float = 60.0) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.info import Info
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        system = self.sdk.first_autopilot(wall_timeout_s)
        if system is None:
            raise FlightError(f"no autopilot heartbeat within {wall_timeout_s:g} s")
        self.system = system
        comps = system.component_ids()
        self.target = (system.get_system_id(), 1 if 1 in comps or not comps else comps[0])
        self.direct = MavlinkDirect(system)
        self.telemetry = Telemetry(system)
        self.action = Action(system)
        self.offboard = Offboard(system)
        self.info = Info(system)
        if self.intake == "direct":
            for name in ESTIMATOR_MESSAGES if self.estimator is not None else STATE_MESSAGES:
                self.direct.subscribe_message(name, self._on_message)
        tel = self.telemetry
        tel.subscribe_armed(self._on_armed)
        tel.subscribe_flight_mode(self._on_flight_mode)
        tel.subscribe_landed_state(self._on_landed_state)
        tel.subscribe_home(self._on_home)
        tel.subscribe_status_text(self._on_status_text)
        streams = {mid: hz for mid, hz in STREAMS.items() if mid != mavlink.MAVLINK_MSG_ID_HEARTBEAT}
        if self.estimator is not None:
            for mid, hz in self.estimator.requested_streams():
                streams[mid] = max(hz, streams.get(mid, 0.0))
        for mid, hz in streams.items():
            self.request_stream(mid, hz)
        with self._cv:  # after the rates' acks: the state messages (and the vehicle's clock) are flowing
            self._event(f"autopilot {self.target[0]}:{self.target[1]} found")

    def ready(self, vehicle_s: float = 60.0) -> None:
        """A position estimate with a home (the arm below retries while pre-arm checks fail)."""
        self.rec.phases["wait for estimate"] = self.clock.s
        self.wait(lambda: self.state is not None and self.home, vehicle_s, "a position estimate with a home")
        with self._cv:
            self._event("position estimate and home")
        self._version()

    def _version(self) -> None:
        if self.rec.autopilot_version is not None or self.info is None:
            return
        try:
            v = self.info.get_version()
        except Exception:  # noqa: BLE001 - not received yet: asked again at close
            return
        git = (v.flight_sw_git_hash or "")[:16]
        base = f"v{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
        self.rec.autopilot_version = f"{base} ({git})" if git else base

    def arm_and_take_off(self, vehicle_s: float = 30.0, arm_within_s: float = 60.0) -> None:
        self.rec.phases["arm"] = self.clock.s
        arm_retrying(self, lambda: self._action(self.action.arm, "arm"), arm_within_s)
        self.rec.phases["armed"] = self.clock.s
        self.wait(lambda: self.armed, 5.0, "armed state in the heartbeat")
        self._watch = "take-off"
        self.rec.phases["take-off"] = self.clock.s
        self._action(self.action.takeoff, "take-off")
        z0 = self.state.p[2]

        def up() -> bool:
            return self.state.p[2] - z0 > self.takeoff_alt_m - 0.3 and self.landed_state == "IN_AIR"

        self.wait(up, vehicle_s, f"take-off to {self.takeoff_alt_m:g} m")
        with self._cv:
            self._event(f"take-off done at {self.state.p[2]:.2f} m")

    def _yaw_ned_deg(self) -> float:
        return math.degrees(frames.wrap_pi(math.pi / 2 - self.ms.controller.psi_d_rad))

    def _setpoint(self, pn, vn, an=None) -> None:
        from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

        yaw = self._yaw_ned_deg()
        pos, vel = PositionNedYaw(pn[0], pn[1], pn[2], yaw), VelocityNedYaw(vn[0], vn[1], vn[2], yaw)
        if an is None:
            self.offboard.set_position_velocity_ned(pos, vel)
        else:  # the reference's acceleration as feed-forward (companion.autopilot.flight.OffboardPlanner.step)
            self.offboard.set_position_velocity_acceleration_ned(pos, vel, AccelerationNed(an[0], an[1], an[2]))

    def enter_offboard(self, stream_s: float = 0.6) -> None:
        """PX4 takes OFFBOARD only once setpoints stream (> 2 Hz): hold the current
        position for stream_s of vehicle time, then Offboard.start()."""
        self.rec.phases["offboard"] = self.clock.s
        start = self.clock.s
        period = 1.0 / self.rate_hz
        next_t = start
        while self.clock.s - start < stream_s:
            if self.clock.s >= next_t:
                self._setpoint(frames.enu_to_ned(self.state.p), (0.0, 0.0, 0.0))
                next_t = self.clock.s + period
            self.sleep(next_t - self.clock.s)
        self._action(self.offboard.start, "mode OFFBOARD")
        self.wait(lambda: self.mode == "OFFBOARD", 5.0, "OFFBOARD in the heartbeat")

    def fly(self, duration_s: float, progress: Callable[[float], None] | None = None) -> None:
        """The mission: one setpoint per new state, t = 0 now."""
        t0 = self.rec.t0_vehicle_s = self.clock.s
        self._watch = "the mission"
        self.rec.phases["mission"] = t0
        if self.on_start is not None:
            self.on_start(t0)
        with self._cv:
            self._event("mission t = 0")
        est = self.estimator
        planner = OffboardPlanner(self.ms, self.rec, self.planner_uses_estimate)
        next_pub = 0.0
        t_last = None
        period = 1.0 / self.rate_hz
        next_progress = 0.0
        seen = self.state_seq
        while True:
            self.wait(lambda seen=seen: self.state_seq != seen, 2.0, "state from the autopilot")
            with self._cv:
                seen, s, s_usec, t = self.state_seq, self.state, self.state_usec, self.clock.s - t0
                pos_ms = self.adapter.pos[0]
            if t_last is not None and t - t_last < 0.5 * period:
                continue
            if t > duration_s:
                break
            t_last = t
            rho = sd = None
            if est is not None:  # fed up to the previous setpoint (the rest waits for after this one)
                rho, sd, _ = est.estimate()
                if t >= next_pub:
                    for m in est.messages(int(self.clock.s * 1000)):
                        self.publish(m)
                    next_pub = t + self.publish_period_s
            pn, vn, an = planner.step(t, s, rho, sd)
            self._setpoint(pn, vn, an)
            self.sent.append((s_usec, pos_ms, self.clock.s, *pn))
            if progress is not None and t >= next_progress:
                progress(t)
                next_progress = t + 1.0
        self._watch = None
        self._drain()
        with self._cv:
            if est is not None:
                self.rec.estimator_events = [(ev.t - t0, ev.motor, ev.text) for ev in est.events]
            self._event(f"mission done at t = {duration_s:g} s")

    def land(self, vehicle_s: float = 90.0) -> None:
        self.rec.phases["land"] = self.clock.s
        self._watch = "landing"
        self._action(self.action.land, "land")
        self._watch = None  # the autopilot disarms itself on the ground: that is the end
        self.wait(lambda: not self.armed, vehicle_s, "landing and disarm")
        self.rec.phases["disarmed"] = self.clock.s
        with self._cv:
            self._event(f"landed and disarmed at {self.state.p[2]:.2f} m")

    def close(self) -> None:
        if self.sdk is None:
            return
        self._version()
        a = self.adapter
        link = {"client": f"mavsdk {self.version}", "intake": self.intake}
        if self.ep is not None:
            link.update(self.ep.stats.as_dict())
        else:
            link.update({"rx_by_type": dict(sorted(self._rx.items())), "rx_bad_json": self._bad_json})
        link.update({"rx_rejected": sum(a.rejected.values()), "rejected_by": dict(sorted(a.rejected.items())),
                     "rx_stale": a.stale, "setpoints_sent": len(self.sent)})  # fmt: skip
        self.rec.link = link
        self._closing = True
        if self._reader is not None:
            self._reader.join(1.0)
        sdk, self.sdk = self.sdk, None
        sdk.destroy()  # plugins and subscriptions first, then the connection
        if self.ep is not None:
            self.ep.close()  # its tlog with it
        if self.tlog is not None:
            self.tlog.close()
        from mavsdk import log_subscribe

        log_subscribe(_quiet_log)  # MAVSDK's log is process-wide: let go of this flight
