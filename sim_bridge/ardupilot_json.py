"""sim-bridge as ArduPilot's JSON physics backend (`arducopter --model JSON:127.0.0.1`,
libraries/SITL/SIM_JSON.cpp), so that a stock ArduCopter SITL flies the mission's
vehicle: the same truth model, faults, disturbances, obstacles, collisions and truth
log as the PX4 path (sim_bridge.server), only the wire differs.

The wire (SPEC §10). ArduCopter sends one binary servo packet per physics frame to UDP
9002 + 10·instance: little-endian uint16 magic (18458: 16 channels, 29569: 32), uint16
frame_rate (Hz), uint32 frame_count, uint16 pwm[16|32]. The simulator answers to the
packet's source with one JSON object ending in '\\n': timestamp (simulated s), imu.gyro
(body FRD rad/s), imu.accel_body (specific force, body FRD, m/s²: (0, 0, −g) at rest),
position and velocity (NED, m and m/s, from the start), quaternion (w, x, y, z of body
FRD in NED). ArduPilot's parser finds keys with strstr and reads the value right after
`"key":`, so the answer is written without spaces. ArduPilot simulates its own GPS,
barometer and magnetometer from this state (SIM_* parameters); the mission's [sensors]
section is PX4's HIL_SENSOR model and does not apply here.

Lockstep. ArduPilot counts a frame for every answer it parses and advances its clock
by the answer's timestamp difference, and it waits for each answer, resending the
same packet every second when none comes. So, per packet from the peer:
- a new frame_count (the last + 1): hold its PWM for one frame and answer the new state;
  a frame is the whole number of physics steps nearest 1/frame_rate, at least one
  (ArduCopter asks ~1000 Hz, and settles on the rate our timestamps give it, so at a
  1 kHz physics rate a frame is one physics step);
- the same frame_count (a resend: the answer was lost): the same answer again, no step;
- a larger jump (packets lost on the way here): one frame, the jump counted. ArduPilot's
  clock follows our timestamps, not its counter, so one step keeps both clocks together;
- a smaller frame_count (ArduPilot restarted its counter): one frame, counted as a reset.
Bad datagrams (length, magic) and datagrams from another address are counted, never
answered. With `speed` F the answers are held to F × the wall clock (lockstep under a
ceiling: ArduPilot waits for them).

Motors. ArduCopter's quad X (AP_MotorsMatrix setup_quad_matrix, MOTOR_FRAME_TYPE_X):
motor 1 at 45° (front-right) CCW, 2 at −135° (rear-left) CCW, 3 at −45° (front-left) CW,
4 at 135° (rear-right) CW, angles clockwise from the nose; SERVOn_FUNCTION's default puts
motor n on output channel n. Each of the mission's rotors (x_frd, y_frd, spin) is matched
to the ArduCopter motor at its bearing with its spin, so the mission's "motor 3" is one
physical rotor whatever the numbering: for the paper's rotor table (PX4's quad X order,
the same layout) mission motor i is channel i. A PWM becomes the normalized command
(pwm − 1000)/1000 clipped to [0, 1] (MOT_PWM_MIN/MAX 1000/2000), then thrust through the
plant's curve, as for HIL_ACTUATOR_CONTROLS (mavio.wire.decode_commands).
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavio.wire import decode_commands
from quadmodel.frames import quat_conj, quat_enu_flu_to_ned_frd, quat_rotate
from quadmodel.mission import Mission
from quadmodel.vehicle import VehicleParams
from sim_bridge.control import ControlPort
from sim_bridge.engine import SimEngine
from sim_bridge.server import PeerTimeout, TruthLog

MAGIC_16 = 18458
MAGIC_32 = 29569
_HEADER = struct.Struct("<HHI")
BASE_PORT = 9002  # + 10 · instance (SITL's JSON backend)
CONTROL_POLL_S = 0.1  # simulated seconds between reads of the control port

# ArduCopter quad X: (motor number, bearing clockwise from the nose in degrees, spin seen from above)
ARDUCOPTER_QUAD_X = ((1, 45.0, "ccw"), (2, -135.0, "ccw"), (3, -45.0, "cw"), (4, 135.0, "cw"))
BEARING_TOL_DEG = 10.0


def json_port(instance: int) -> int:
    return BASE_PORT + 10 * instance


class PacketError(ValueError):
    """A datagram that is not a servo packet: `reason` is the short kind (counted), the
    message says more."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class ServoPacket:
    frame_rate: int  # Hz
    frame_count: int
    pwm: tuple[int, ...]  # µs per output channel (16 or 32)


_PACKETS = {MAGIC_16: struct.Struct("<HHI16H"), MAGIC_32: struct.Struct("<HHI32H")}


def parse_servo_packet(data: bytes) -> ServoPacket:
    """One of ArduPilot's servo datagrams → ServoPacket; PacketError names what is wrong."""
    if len(data) < 2:
        raise PacketError("short", f"servo packet of {len(data)} bytes")
    magic = data[0] | data[1] << 8
    fmt = _PACKETS.get(magic)
    if fmt is None:
        raise PacketError("bad magic", f"bad magic {magic} (ArduPilot sends {MAGIC_16} or {MAGIC_32})")
    if len(data) != fmt.size:
        raise PacketError("bad length", f"servo packet of {len(data)} bytes, magic {magic} needs {fmt.size}")
    v = fmt.unpack(data)
    return ServoPacket(v[1], v[2], v[3:])


def build_servo_packet(frame_rate: int, frame_count: int, pwm: tuple[int, ...] | list[int]) -> bytes:
    """The datagram ArduPilot sends (16 or 32 channels): for tests and tools."""
    magic = MAGIC_16 if len(pwm) == 16 else MAGIC_32 if len(pwm) == 32 else None
    if magic is None:
        raise ValueError(f"{len(pwm)} channels: ArduPilot sends 16 or 32")
    return _HEADER.pack(magic, frame_rate, frame_count) + struct.pack(f"<{len(pwm)}H", *pwm)


def pwm_to_command(pwm: int) -> float:
    """PWM (µs, MOT_PWM_MIN/MAX 1000/2000) → normalized motor command in [0, 1]."""
    return min(max((pwm - 1000) * 1e-3, 0.0), 1.0)


def motor_channels(p: VehicleParams) -> tuple[int, ...]:
    """For each of the mission's rotors, the ArduCopter output channel (0-based) of the
    quad-X motor at its bearing with its spin; ValueError where the vehicle is not a quad X."""
    if len(p.rotors) != len(ARDUCOPTER_QUAD_X):
        raise ValueError(f"{len(p.rotors)} rotors: the ArduPilot JSON path flies a quad X (4 rotors)")
    out: list[int] = []
    for i, r in enumerate(p.rotors, 1):
        bearing = math.degrees(math.atan2(r.y_frd_m, r.x_frd_m))
        match = [n for n, b, spin in ARDUCOPTER_QUAD_X
                 if spin == r.spin and abs((bearing - b + 180.0) % 360.0 - 180.0) <= BEARING_TOL_DEG]  # fmt: skip
        if not match:
            raise ValueError(f"rotor {i} at {bearing:.0f}° spinning {r.spin}: no ArduCopter quad-X motor there "
                             "(1: 45° ccw, 2: −135° ccw, 3: −45° cw, 4: 135° cw)")  # fmt: skip
        out.append(match[0] - 1)
    if len(set(out)) != len(out):
        raise ValueError("two rotors at one ArduCopter quad-X motor position")
    return tuple(out)


def thrusts_from_pwm(pwm: tuple[int, ...], channels: tuple[int, ...], p: VehicleParams) -> list[float]:
    """The mission's motor thrusts (N) from a servo packet's PWM (motor i reads channels[i])."""
    return decode_commands([min(max((pwm[c] - 1000) * 1e-3, 0.0), 1.0) for c in channels], p)  # pwm_to_command


_ANSWER = ('{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},"position":[%r,%r,%r],'
           '"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r]}\n')  # fmt: skip


def state_answer(t: float, p_enu, v_enu, q_enu_flu, w_flu, acc_enu, g: float) -> bytes:
    """The JSON line ArduPilot reads: the truth in NED/FRD. acc_enu is the world
    acceleration over the frame; the accelerometer reads specific force a − g. Written
    by hand (a format, not json.dumps: a third of the frame's cost), compact, shortest
    round-trip floats; ValueError where a value is not finite (JSON has no NaN)."""
    q = quat_enu_flu_to_ned_frd((q_enu_flu[0], q_enu_flu[1], q_enu_flu[2], q_enu_flu[3]))
    f_ned = (acc_enu[1], acc_enu[0], -acc_enu[2] - g)  # a_ned − (0, 0, g)
    f = quat_rotate(quat_conj(q), f_ned)
    vals = (float(t), float(w_flu[0]), -float(w_flu[1]), -float(w_flu[2]), f[0], f[1], f[2],
            float(p_enu[1]), float(p_enu[0]), -float(p_enu[2]), float(v_enu[1]), float(v_enu[0]), -float(v_enu[2]),
            q[0], q[1], q[2], q[3])  # fmt: skip
    if not math.isfinite(math.fsum(vals)):
        raise ValueError(f"state not finite at t = {t!r}: {vals}")
    return (_ANSWER % vals).encode()


@dataclass
class FrameStats:
    """What came in on the JSON port and what was done with it."""

    frames: int = 0  # new frames stepped
    resends: int = 0  # repeated frame counts answered again without a step
    jumps: int = 0  # frame counts more than one ahead (stepped once)
    skipped: int = 0  # frames missing in those jumps
    resets: int = 0  # frame counts that went backwards (stepped once)
    rate_changes: int = 0  # frame_rate different from the previous packet's
    frame_rate: int = 0  # the last packet's
    bad: dict[str, int] = field(default_factory=dict)  # reason → datagrams
    foreign: int = 0  # datagrams from another address than the peer's

    def reject(self, why: str) -> None:
        self.bad[why] = self.bad.get(why, 0) + 1

    def as_dict(self) -> dict:
        return {"frames": self.frames, "resends": self.resends, "jumps": self.jumps, "skipped": self.skipped,
                "resets": self.resets, "rate_changes": self.rate_changes, "frame_rate": self.frame_rate,
                "bad": dict(sorted(self.bad.items())), "foreign": self.foreign}  # fmt: skip


def classify(last: int | None, count: int) -> str:
    """What a frame_count means after the last one stepped: new, resend, jump or reset."""
    if last is None or count == last + 1:
        return "new"
    if count == last:
        return "resend"
    return "jump" if count > last else "reset"


class ArduPilotJsonServer:
    """Serves one mission to ArduCopter's JSON backend on UDP 9002 + 10·instance."""

    def __init__(self, mission: Mission, instance: int = 0, host: str = "127.0.0.1", port: int | None = None,
                 speed: float | None = None, control: tuple[str, int] | None = None,
                 peer_timeout_s: float = 30.0, frame_timeout_s: float = 10.0, log=None) -> None:  # fmt: skip
        self.mission = mission
        self.channels = motor_channels(mission.vehicle)
        # one physics step per interval: a frame is a whole number of them (see the module doc)
        self.engine = SimEngine(mission, 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, json_port(instance) if port is None else port))
        self.port = self.sock.getsockname()[1]
        self.speed = speed
        self.peer_timeout_s = peer_timeout_s
        self.frame_timeout_s = frame_timeout_s
        self.log = log or (lambda s: None)
        self.truth = TruthLog()
        self.stats = FrameStats()
        self.peer: tuple[str, int] | None = None
        self.last_count: int | None = None
        self.answer = b""
        self.armed_frames = 0  # frames with any motor above 1000 µs
        self.ended: str | None = None
        self.control: ControlPort | None = None
        if control is not None:  # the mission's epoch, and a GUIDED client to pace to (sim_bridge.control)
            self.control = ControlPort(control, self.engine.set_epoch, self.log)
            self.engine.set_epoch(math.inf)  # no fault, no disturbance before the mission has begun
        self._next_control_t = 0.0
        self._v_prev = (0.0, 0.0, 0.0)

    # --- one datagram ----------------------------------------------------------------

    def handle(self, data: bytes, addr) -> bytes | None:
        """One datagram from addr → the answer to send back to it (None: nothing)."""
        if self.peer is not None and addr != self.peer:
            self.stats.foreign += 1
            return None
        try:
            pkt = parse_servo_packet(data)
        except PacketError as e:
            self.stats.reject(e.reason)
            return None
        st = self.stats
        if self.peer is None:
            self.peer = addr
            self.truth.state(self.engine.t, tuple(self.engine.state.x))
            self.log(f"sim-bridge: ArduPilot JSON peer {addr[0]}:{addr[1]}, {len(pkt.pwm)} channels, "
                     f"{pkt.frame_rate} Hz")  # fmt: skip
        elif pkt.frame_rate != st.frame_rate:
            st.rate_changes += 1
        st.frame_rate = pkt.frame_rate
        kind = classify(self.last_count, pkt.frame_count)
        if kind == "resend":
            st.resends += 1
            return self.answer
        if kind == "jump":
            st.jumps += 1
            st.skipped += pkt.frame_count - self.last_count - 1
        elif kind == "reset":
            st.resets += 1
        self.last_count = pkt.frame_count
        self._frame(pkt)
        return self.answer

    def _frame(self, pkt: ServoPacket) -> None:
        eng, ms = self.engine, self.engine.mission
        P = ms.vehicle
        thrusts = thrusts_from_pwm(pkt.pwm, self.channels, P)
        if any(f > 0.0 for f in thrusts):
            self.armed_frames += 1
        rate = pkt.frame_rate if pkt.frame_rate > 0 else ms.physics_rate_hz
        n = max(1, int(round(ms.physics_rate_hz / rate)))
        for _ in range(n):
            row = eng.step(thrusts)
            self.truth.step(row.f, row.rho, row.plant_saturated)
            self.truth.state(eng.t, tuple(row.x))
        self.stats.frames += 1
        tr = eng.truth()
        dt = n / ms.physics_rate_hz
        acc = ((tr.v[0] - self._v_prev[0]) / dt, (tr.v[1] - self._v_prev[1]) / dt, (tr.v[2] - self._v_prev[2]) / dt)
        self._v_prev = tr.v
        self.answer = state_answer(tr.t, tr.p, tr.v, tr.q, tr.omega, acc, P.g)

    # --- the loop ------------------------------------------------------------------

    def _recv(self, timeout: float):
        r, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        if not r:
            return None
        try:
            return self.sock.recvfrom(65536)
        except OSError:
            return None

    def _poll_control(self) -> None:
        """The control port: the mission's t = 0 (acknowledged) and the client's clock."""
        self.control.poll()

    def run(self, truth_log: str | Path | None = None) -> dict:
        """Serve until the mission's duration is simulated, the peer falls silent, or a
        signal (KeyboardInterrupt) stops it; the truth log is written in every case."""
        ms, eng = self.mission, self.engine
        self.truth.keep = truth_log is not None
        self.log(f"sim-bridge: ArduPilot JSON on udp {self.port}, waiting for ArduCopter's servo packets")
        completed = False
        wall0 = time.perf_counter()
        t_first = None
        try:
            deadline = time.monotonic() + self.peer_timeout_s
            while self.peer is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.close()
                    raise PeerTimeout(f"no ArduPilot servo packet within {self.peer_timeout_s:g} s on udp {self.port}")
                got = self._recv(min(left, 1.0))
                if got is not None:
                    ans = self.handle(*got)
                    if ans:
                        self.sock.sendto(ans, got[1])
            t_first = time.perf_counter()
            while eng.t < ms.duration_s - 1e-9:
                got = self._recv(self.frame_timeout_s)
                if got is None:
                    self.ended = f"no servo packet for {self.frame_timeout_s:g} s at t = {eng.t:.3f} s"
                    self.log(f"sim-bridge: {self.ended}")
                    break
                if self.control is not None:  # no further than a paced client has followed
                    self.control.hold(eng.t)
                ans = self.handle(*got)
                if ans is None:
                    continue
                if self.speed is not None:
                    ahead = t_first + eng.t / self.speed - time.perf_counter()
                    if ahead > 0.0:
                        time.sleep(ahead)
                self.sock.sendto(ans, got[1])
                if self.control is not None and eng.t >= self._next_control_t:
                    self._poll_control()
                    self._next_control_t = eng.t + CONTROL_POLL_S
            else:
                completed = True
        except KeyboardInterrupt:
            pass  # stopped by a signal: the truth so far is still written
        except ValueError as e:  # the truth model left the finite numbers: nothing sane to answer
            self.ended = str(e)
            self.log(f"sim-bridge: {e}")
        wall = time.perf_counter() - (t_first if t_first is not None else wall0)
        self.truth.trim()
        epoch = eng.epoch_s if math.isfinite(eng.epoch_s) else None
        summary = {"sim_time_s": eng.t, "wall_time_s": wall, "rtf": eng.t / wall if wall > 0 else None,
                   "mode": "lockstep" if self.speed is None else f"lockstep at most ×{self.speed:g}",
                   "transport": "ardupilot-json", "json": self.stats.as_dict(), "completed": completed,
                   "mission_epoch_s": epoch, "ended": self.ended, "armed_frames": self.armed_frames,
                   "motor_channels": [c + 1 for c in self.channels],
                   "client_gate": self.control.stats.as_dict() if self.control is not None else None}  # fmt: skip
        if truth_log is not None:
            self.truth.save(truth_log, eng, summary)
        self.close()
        return summary

    def close(self) -> None:
        self.sock.close()
        if self.control is not None:
            self.control.close()
