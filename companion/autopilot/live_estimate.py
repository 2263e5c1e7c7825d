"""Live motor-effectiveness estimate from an autopilot's telemetry (offboard mode): the
companion flies position setpoints, a stock PX4 flies the motors, and ρ̂ ± σ comes from
what PX4 reports. Pure: no sockets, no wall clock; time is the autopilot's own
(time_boot_ms / time_usec), so a lockstep SITL running faster than real time is fine.

The wrench balance is the direct-mode estimator's (companion.estimation.wrench_model):

    w = [u; τ] = L · diag(f_a) · ρ,   u = m f_s,z + (K v)·R e3,   τ = J ω̇ + ω × J ω

with f_s the accelerometer's specific force, body z (FLU), from HIGHRES_IMU: it measures
(R e3 u − K v)/m in the body, so this is the wrench estimator's u = (m (a + g e3) + K v)·R e3
without differencing anything. Without HIGHRES_IMU, that u with a differenced from
LOCAL_POSITION_NED's velocity. ω̇ is differenced from the gyro (HIGHRES_IMU, else
ATTITUDE_QUATERNION's rates).

Telemetry comes at its own, uneven rates (PX4's onboard link streams what
MAV_CMD_SET_MESSAGE_INTERVAL asked for as its scheduler allows; samples go missing):

- Motor outputs (SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS or HIL_ACTUATOR_CONTROLS,
  whichever comes first) are sampled and held: each is the command from its stamp until
  the next. PX4 SITL sends them as PWM µs: 900 disarmed, 1000 = motor command 0,
  2000 = 1, the same value PX4 sends the simulator as HIL_ACTUATOR_CONTROLS
  (c = (pwm − 1000)/1000). The commands go through the vehicle's thrust curve
  (f = full_scale_thrust (k c² + (1−k) c), as sim-bridge applies them) and the nominal
  first-order motor lag, integrated exactly between samples.
- Each measured signal is differenced between its own timestamps, after a first-order
  low-pass (cutoff `cutoff_hz`, its factor from each sample's own dt); the same filter,
  on the same timestamps, runs on the modelled thrust averaged over the interval each
  sample spans, so both sides of the balance carry the same delay.
- A sample waits (in autopilot time, at most `max_wait_s`) until motor outputs stamped at
  or after it have come, so the thrust over its interval is known. A gap longer than
  `max_gap_s` in a signal restarts its filters; duplicated, reordered and gapped samples
  are skipped and counted in `stats`.
- Holding a command is right while outputs come about as often as PX4 makes them. Where the
  outputs stop for a while and the command has moved across the silence (PX4 SITL was seen
  silent for 44 ms while it cut the thrust by half), what happened in between is not known:
  that span, and three motor time constants after it, is a hole, and samples touching it
  are skipped (their filters restart after it).
- Frozen on the ground: below `min_height_m`, at low thrust, while EXTENDED_SYS_STATE says
  MAV_LANDED_STATE_ON_GROUND, and for any sample whose measured lift differs from
  Σ ρ̂_i f_i by more than `lift_gate` (a touchdown: the gear pushes, PX4 spools down, and its
  land detector says so only a second later; no motor fault moves the lift that far).

Each ρ_i is then the wrench estimator's scalar Kalman filter (ρ a random walk, the
measurement noise learned, a step re-opening the variance), with its per-sample factors
made per-second so that any sample rate gives the same time constants. Fault events come
from companion.estimation.fault_monitor.FaultMonitor, the rule direct mode uses.
"""

from __future__ import annotations

import heapq
import math
import os
from dataclasses import dataclass
from typing import Final, NamedTuple

from companion.estimation.fault_monitor import FaultMonitor
from companion.estimation.wrench_model import collective, thrust_axis, torque
from quadmodel import frames
from quadmodel.vehicle import VehicleParams, command_to_thrust, effectiveness_matrix, full_scale_thrust, invert4

os.environ.setdefault("MAVLINK20", "1")  # DEBUG_FLOAT_ARRAY is MAVLink 2 only
from pymavlink.dialects.v20 import common as mavlink  # type: ignore[import-untyped]  # noqa: E402

ID_SERVO: Final = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
ID_AOS: Final = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
ID_HILAC: Final = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
ID_IMU: Final = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
ID_ATT: Final = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
ID_LPN: Final = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ID_ESS: Final = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ON_GROUND: Final = mavlink.MAV_LANDED_STATE_ON_GROUND
MOTOR_KINDS: Final = {"SERVO_OUTPUT_RAW": ID_SERVO, "ACTUATOR_OUTPUT_STATUS": ID_AOS, "HIL_ACTUATOR_CONTROLS": ID_HILAC}
# HIGHRES_IMU.fields_updated: accelerometer x, y, z and gyro x, y, z
IMU_ACC_BITS: Final = 0b000111
IMU_GYRO_BITS: Final = 0b111000
_WRAP32: Final = 1 << 32  # SERVO_OUTPUT_RAW.time_usec is a uint32 (µs since boot): it wraps every 71.6 min
_PAD50: Final = [0.0] * 50  # DEBUG_FLOAT_ARRAY carries 58 floats
_NAMES = tuple(f"{what}{i}".encode() for what in ("RHO", "RHOSD") for i in range(1, 5))  # as direct mode


@dataclass(frozen=True)
class LiveGains:
    """The wrench estimator's gains (quadmodel.params.WrenchGains) with its
    per-tick factors at 250 Hz turned into time constants, plus the telemetry's limits."""

    cutoff_hz: float = 15.0  # low-pass on the signals and the thrusts before differencing
    q: float = 0.0003  # random-walk variance growth of ρ (1/s)
    r_init: float = 0.05  # initial measurement variance of one sample's ρ_i
    r_tau_s: float = 0.4  # learning time constant of the measurement variance (r_alpha 0.01 at 250 Hz)
    r_floor: float = 1e-4
    min_thrust_frac: float = 0.15  # frozen while a modelled thrust is below this × hover
    min_height_m: float = 0.3  # and below this height (LOCAL_POSITION_NED, above the EKF origin)
    jump_tau_s: float = 0.2  # running mean of the innovations for step detection (jump_beta 0.02 at 250 Hz)
    jump_sigmas: float = 5.0
    jump_min: float = 0.08
    holdoff_s: float = 0.04  # updates skipped after a freeze ends (10 ticks at 250 Hz)
    max_gap_s: float = 0.1  # a signal silent longer than this restarts its filters
    max_wait_s: float = 0.1  # a sample waits at most this long (autopilot time) for motor outputs
    hold_s: float = 0.5  # held values (attitude, velocity, height, the other signal) older than this are not used
    motor_timeout_s: float = 0.25  # motor outputs older than this: no thrust known, frozen
    imu_average_s: float = 0.004  # a HIGHRES_IMU sample is the mean over this long before its stamp
    motor_gap_factor: float = 2.5  # motor outputs this many typical periods apart (and ≥ 12 ms more) …
    motor_gap_jump: float = 0.1  # … and a thrust step over this × hover across the gap: a hole, thrust unknown
    lift_gate: float = 0.35  # measured lift off Σ ρ̂_i f_i by more than this fraction: not the motors (contact)


class FaultEvent(NamedTuple):
    t: float  # autopilot time, s
    motor: int  # 1-based, as PX4 numbers motors and the text says
    text: str  # ASCII, ≤ 50 characters (STATUSTEXT)

    @property
    def kind(self) -> str:
        return "recovered" if "recovered" in self.text else "fault"


class _MotorModel:
    """Held commands through a first-order lag, integrated exactly: knots (t, f_a(t), f_cmd),
    the command f_cmd in force from t until the next knot."""

    def __init__(self, tau: float, gap_factor: float, gap_jump_n: float) -> None:
        self.tau = tau
        self.gap_factor = gap_factor
        self.gap_jump = gap_jump_n
        self.knots: list[tuple[float, list[float], list[float]]] = []
        self.dts: list[float] = []  # the last intervals between motor samples
        self.holes: list[tuple[float, float]] = []  # spans where the thrust is not known

    def unknown(self, a: float, b: float) -> bool:
        """Whether the thrust over [a, b] is not known (it touches a hole in the outputs)."""
        return any(lo < b and a < hi for lo, hi in self.holes)

    def latest(self) -> float:
        return self.knots[-1][0] if self.knots else -math.inf

    def _at(self, k: int, t: float) -> list[float]:
        t0, f0, c = self.knots[k]
        if self.tau <= 0.0:
            return c[:]
        e = math.exp(-(t - t0) / self.tau)
        return [c[i] + (f0[i] - c[i]) * e for i in range(4)]

    def set(self, t: float, cmd: list[float]) -> bool:
        """The command stamped t; False (ignored) if older than the newest one."""
        kn = self.knots
        if kn and t < kn[-1][0]:
            return False
        if kn and t == kn[-1][0]:
            kn[-1] = (t, kn[-1][1], cmd)
            return True
        if not kn:
            kn.append((t, cmd[:], cmd))  # first sample: the motors taken as settled on it
            return True
        dt = t - kn[-1][0]
        d = self.dts
        typical = sorted(d)[len(d) // 2] if len(d) >= 5 else dt
        if dt > self.gap_factor * typical and dt > typical + 0.012:
            # what the commands did in between is not known: where they moved (a step across the gap),
            # neither is the thrust, until a few motor time constants after
            prev = kn[-1][2]
            if max(abs(cmd[i] - prev[i]) for i in range(4)) > self.gap_jump:
                self.holes.append((kn[-1][0], t + 3.0 * self.tau))
                del self.holes[:-8]
        else:
            d.append(dt)
            del d[:-15]
        kn.append((t, self._at(len(kn) - 1, t), cmd))
        if len(kn) > 64 and kn[-1][0] - kn[1][0] > 2.0:  # keep about two seconds
            del kn[: len(kn) // 2]
        return True

    def _segment(self, t: float) -> int:
        kn = self.knots
        k = len(kn) - 1
        while k > 0 and kn[k][0] > t:
            k -= 1
        return k

    def average(self, a: float, b: float) -> list[float]:
        """Mean modelled thrust over [a, b] (before the first knot: its value)."""
        kn = self.knots
        if b <= a:
            return self._at(self._segment(b), max(b, kn[0][0]))
        k = self._segment(a)
        acc = [0.0, 0.0, 0.0, 0.0]
        tau = self.tau
        lo = a
        while lo < b:
            t0, f0, c = kn[k]
            hi = kn[k + 1][0] if k + 1 < len(kn) and kn[k + 1][0] < b else b
            if lo < t0:  # before the first knot: its settled value
                for i in range(4):
                    acc[i] += f0[i] * (min(hi, t0) - lo)
                lo = min(hi, t0)
                continue
            span = hi - lo
            if tau <= 0.0:
                for i in range(4):
                    acc[i] += c[i] * span
            else:
                w = tau * (math.exp(-(lo - t0) / tau) - math.exp(-(hi - t0) / tau))
                for i in range(4):
                    acc[i] += c[i] * span + (f0[i] - c[i]) * w
            lo = hi
            k += 1
            if k >= len(kn):
                k = len(kn) - 1
        inv = 1.0 / (b - a)
        return [x * inv for x in acc]


class _Signal:
    """One measured signal, filtered and (optionally) differenced between its own
    timestamps, with the modelled thrust filtered alike."""

    __slots__ = ("t", "xf", "ff", "out", "diff", "shift")

    def __init__(self, differentiate: bool, shift: float) -> None:
        self.diff = differentiate
        self.shift = shift  # the thrust interval of a sample ends this long before its stamp
        self.t: float | None = None
        self.xf: list[float] = []
        self.ff: list[float] = []
        self.out: list[float] = []

    def reset(self) -> None:
        self.t = None

    def update(self, t: float, x: list[float], motors: _MotorModel, G: LiveGains, span: float) -> str | None:
        """None when updated, else why not ("start", "late or repeated", "gap", "motor outputs missing")."""
        if self.t is not None and t > self.t and motors.unknown(self.t - self.shift - span, t - self.shift):
            self.t = None  # restart after the hole
            return "motor outputs missing"
        if self.t is None:
            if motors.unknown(t - self.shift - span, t - self.shift):
                return "motor outputs missing"
            self.t, self.xf = t, x[:]
            self.ff = motors.average(t - self.shift - span, t - self.shift)
            self.out = [0.0, 0.0, 0.0] if self.diff else x[:]
            return "start"
        dt = t - self.t
        if dt <= 0.0:
            return "late or repeated"
        if dt > G.max_gap_s:
            self.t = None
            self.update(t, x, motors, G, span)
            return "gap"
        al = 1.0 - math.exp(-2.0 * math.pi * G.cutoff_hz * dt)
        s = self.shift
        fav = motors.average(t - s - (dt if self.diff else min(span, dt)), t - s)
        xf, ff = self.xf, self.ff
        if self.diff:
            k = al / dt
            self.out = [k * (x[0] - xf[0]), k * (x[1] - xf[1]), k * (x[2] - xf[2])]
        for i in range(len(xf)):
            xf[i] += al * (x[i] - xf[i])
        if not self.diff:
            self.out = xf
        for i in range(4):
            ff[i] += al * (fav[i] - ff[i])
        self.t = t
        return None


class LiveEstimator:
    """ρ̂ ± σ per motor from PX4 telemetry; see the module docstring.

    Offboard loop: send `requested_streams()` as MAV_CMD_SET_MESSAGE_INTERVAL (param1 the
    message id, param2 1e6 / rate µs) once the autopilot is found; `feed(msg)` every message
    from it; at 10 Hz send `messages(time_boot_ms)` to the GCS (they also carry STATUSTEXT
    for new fault events); `estimate()` and `events` for the run's record."""

    def __init__(self, params: VehicleParams, gains: LiveGains | None = None, rate_hz: float = 250.0,
                 position_rate_hz: float = 50.0, output_min: float = 1000.0, output_max: float = 2000.0,
                 motor_channels: tuple[int, int, int, int] = (0, 1, 2, 3),
                 monitor: FaultMonitor | None = None) -> None:  # fmt: skip
        self.P = params
        self.G = gains or LiveGains()
        self.rate_hz = rate_hz
        self.position_rate_hz = position_rate_hz
        self.output_min, self.output_span = output_min, output_max - output_min
        self.channels = motor_channels
        self.L = effectiveness_matrix(params)
        self.Linv = invert4(self.L)
        self.f_full = full_scale_thrust(params)
        self.hover = params.m * params.g / 4.0
        self.monitor = monitor or FaultMonitor()
        self.rho = [1.0, 1.0, 1.0, 1.0]
        self.var = [0.01, 0.01, 0.01, 0.01]  # prior: ρ ≈ 1 ± 0.1
        self.r = [self.G.r_init] * 4
        self.mean_innov = [0.0, 0.0, 0.0, 0.0]
        self.n_samples = 0
        self.events: list[FaultEvent] = []
        self._unsent: list[FaultEvent] = []
        self.stats: dict[str, int] = {}
        self.motor_source: str | None = None
        self._motors = _MotorModel(params.motor_tau, self.G.motor_gap_factor, self.G.motor_gap_jump * self.hover)
        self._queue: list[tuple[float, int, str, tuple]] = []
        self._seq = 0
        self._newest = -math.inf
        h = self.G.imu_average_s
        self._rates = _Signal(True, 0.5 * h)  # gyro → ω̇ (HIGHRES_IMU, or ATTITUDE_QUATERNION's rates)
        self._acc = _Signal(False, 0.0)  # specific force (HIGHRES_IMU)
        self._vel = _Signal(True, 0.0)  # velocity → a (LOCAL_POSITION_NED), without HIGHRES_IMU
        self._imu_seen = False
        self.landed = False  # EXTENDED_SYS_STATE says MAV_LANDED_STATE_ON_GROUND
        self._q: tuple[float, tuple[float, ...]] | None = None  # (t, ENU/FLU quaternion)
        self._pv: tuple[float, tuple[float, ...], tuple[float, ...]] | None = None  # (t, p, v) ENU
        self._live_since: float | None = None
        self._last_update: float | None = None

    @property
    def time(self) -> float:
        """The newest autopilot time seen (s since its boot; -inf before any)."""
        return self._newest

    # --- what to ask for -------------------------------------------------------------

    def requested_streams(self) -> list[tuple[int, float]]:
        """(message id, rate Hz) for MAV_CMD_SET_MESSAGE_INTERVAL: motor outputs, IMU and
        attitude at `rate_hz`, local position at `position_rate_hz`, the landed state at 5 Hz."""
        r = self.rate_hz
        return [(ID_SERVO, r), (ID_IMU, r), (ID_ATT, r), (ID_LPN, self.position_rate_hz), (ID_ESS, 5.0)]

    # --- input -----------------------------------------------------------------------

    def _count(self, what: str) -> None:
        self.stats[what] = self.stats.get(what, 0) + 1

    def _time(self, t: float) -> None:
        """Note a stamp (a clock gone back by seconds: the autopilot restarted, so do the streams)."""
        if t < self._newest - 5.0:
            self._count("time went back: streams restarted")
            self._restart()
        if t > self._newest:
            self._newest = t

    def _restart(self) -> None:
        self._motors = _MotorModel(self.P.motor_tau, self.G.motor_gap_factor, self.G.motor_gap_jump * self.hover)
        self._queue.clear()
        for s in (self._rates, self._acc, self._vel):
            s.reset()
        self._q = self._pv = None
        self._newest = -math.inf
        self._live_since = None
        self._last_update = None

    def feed(self, msg) -> None:
        """One message from the autopilot (any kind; the ones not needed are ignored)."""
        try:
            kind = msg.get_type()
        except AttributeError:
            return
        try:
            if kind in MOTOR_KINDS:
                self._feed_motors(kind, msg)
            elif kind == "HIGHRES_IMU":
                t = msg.time_usec * 1e-6
                bits = msg.fields_updated
                if bits & IMU_GYRO_BITS != IMU_GYRO_BITS:
                    return
                self._imu_seen = True
                acc = (msg.xacc, msg.yacc, msg.zacc) if bits & IMU_ACC_BITS == IMU_ACC_BITS else None
                self._push(t, "imu", (frames.frd_to_flu((msg.xgyro, msg.ygyro, msg.zgyro)),
                                      None if acc is None else frames.frd_to_flu(acc)))  # fmt: skip
            elif kind == "ATTITUDE_QUATERNION":
                q = frames.quat_ned_frd_to_enu_flu((msg.q1, msg.q2, msg.q3, msg.q4))
                w = frames.frd_to_flu((msg.rollspeed, msg.pitchspeed, msg.yawspeed))
                self._push(msg.time_boot_ms * 1e-3, "att", (q, w))
            elif kind == "EXTENDED_SYS_STATE":  # the autopilot's land detector: frozen while on the ground
                self.landed = msg.landed_state == ON_GROUND
                return
            elif kind == "LOCAL_POSITION_NED":
                p = frames.ned_to_enu((msg.x, msg.y, msg.z))
                v = frames.ned_to_enu((msg.vx, msg.vy, msg.vz))
                self._push(msg.time_boot_ms * 1e-3, "lpn", (p, v))
            else:
                return
        except (TypeError, ValueError, IndexError):
            self._count(f"{kind} malformed")
            return
        self._drain()

    def _feed_motors(self, kind: str, msg) -> None:
        if self.motor_source is None:
            self.motor_source = kind
        elif kind != self.motor_source:
            return
        if kind == "SERVO_OUTPUT_RAW":
            if msg.port != 0:  # channels 1..16 only
                return
            t = msg.time_usec * 1e-6
            if self._newest > -math.inf:  # unwrap the uint32 µs stamp near the other streams' time
                k = round((self._newest - t) * 1e6 / _WRAP32)
                t += k * _WRAP32 * 1e-6
            raw = [getattr(msg, f"servo{c + 1}_raw") for c in self.channels]
            cmd = [(v - self.output_min) / self.output_span for v in raw]
        elif kind == "ACTUATOR_OUTPUT_STATUS":
            t = msg.time_usec * 1e-6
            cmd = [(msg.actuator[c] - self.output_min) / self.output_span for c in self.channels]
        else:  # HIL_ACTUATOR_CONTROLS: already 0..1
            t = msg.time_usec * 1e-6
            cmd = [msg.controls[c] for c in self.channels]
        self._time(t)
        P, fs = self.P, self.f_full
        f = [command_to_thrust(c if c == c else 0.0, fs, P.thrust_curve_k) for c in cmd]  # NaN → 0
        if not self._motors.set(t, f):
            self._count("motor outputs out of order")
        self._count("motor samples")

    def _push(self, t: float, what: str, data: tuple) -> None:
        if not t == t:  # NaN stamp
            self._count(f"{what} malformed")
            return
        self._time(t)
        self._seq += 1
        heapq.heappush(self._queue, (t, self._seq, what, data))

    def _drain(self) -> None:
        """Process the samples whose interval the motor outputs now cover (or that waited long enough)."""
        q = self._queue
        covered = self._motors.latest()
        while q and (q[0][0] <= covered or self._newest - q[0][0] > self.G.max_wait_s):
            t, _, what, data = heapq.heappop(q)
            if t > covered:
                self._count("samples without motor outputs")
            self._process(t, what, data)

    # --- the estimate ------------------------------------------------------------------

    def _process(self, t: float, what: str, data: tuple) -> None:
        G = self.G
        if what == "att":
            q, w = data
            self._q = (t, q)
            if not self._imu_seen:
                self._signal(self._rates, t, list(w), "rates", 0.0)
            return
        if what == "lpn":
            p, v = data
            self._pv = (t, p, v)
            if not self._imu_seen:
                self._signal(self._vel, t, list(v), "velocity", 0.0)
            return
        w, acc = data  # imu
        if acc is not None:
            self._signal(self._acc, t, list(acc), "accel", G.imu_average_s)
        self._signal(self._rates, t, list(w), "gyro", G.imu_average_s)

    def _signal(self, s: _Signal, t: float, x: list[float], name: str, span: float) -> None:
        if not self._motors.knots or t - self._motors.latest() > self.G.motor_timeout_s:
            self._count("samples without motor outputs")
            s.reset()
            return
        why = s.update(t, x, self._motors, self.G, span)
        if why is not None:
            if why != "start":
                self._count(f"{name} samples skipped ({why})")
                if why != "late or repeated":
                    self._live_since = None  # filters restarted: hold off while they settle
            return
        if s is self._rates:
            self._update(t)

    def _update(self, t: float) -> None:
        """One measurement of ρ from the latest filtered signals, into the Kalman filters."""
        G, P = self.G, self.P
        hold = G.hold_s
        if self._q is None or t - self._q[0] > hold:
            self._count("skipped: no recent attitude")
            return
        qw, qx, qy, qz = self._q[1]
        e3x, e3y, e3z = e3 = thrust_axis((qw, qx, qy, qz))
        pv = self._pv if self._pv is not None and t - self._pv[0] <= hold else None
        K = P.K
        if self._imu_seen:
            lift = self._acc
            if lift.t is None or t - lift.t > G.max_gap_s:
                self._count("skipped: no recent accelerometer")
                return
            v = pv[2] if pv is not None else (0.0, 0.0, 0.0)
            u = P.m * lift.out[2] + (K[0] * v[0] * e3x + K[1] * v[1] * e3y + K[2] * v[2] * e3z)
        else:
            lift = self._vel
            if lift.t is None or t - lift.t > hold:
                self._count("skipped: no recent velocity")
                return
            a, vf = lift.out, lift.xf
            u = collective(P.m, P.g, K, (a[0], a[1], a[2]), (vf[0], vf[1], vf[2]), e3)
        rs = self._rates
        dp, dq, dr = rs.out
        p_, q_, r_ = rs.xf
        w = (u, *torque(P.J, (dp, dq, dr), (p_, q_, r_)))
        fr, fl = rs.ff, lift.ff
        # frozen on the ground and at low thrust, then held off while the filters settle
        height = pv[1][2] if pv is not None else -math.inf
        ok = height > G.min_height_m and min(min(fr), min(fl)) > G.min_thrust_frac * self.hover and not self.landed
        if ok:  # a lift the motors cannot explain is a contact (touchdown) or an external force: not used
            rho = self.rho
            pred = rho[0] * fl[0] + rho[1] * fl[1] + rho[2] * fl[2] + rho[3] * fl[3]
            if abs(u - pred) > G.lift_gate * pred:
                self._live_since = None
                self._count("skipped: lift not the motors' (contact?)")
                return
        if not ok:
            self._live_since = None
            self._count("frozen (ground or low thrust)")
            return
        if self._live_since is None:
            self._live_since = t
        if t - self._live_since < G.holdoff_s:
            self._last_update = t
            return
        # solve [lift row · diag(fl); torque rows · diag(fr)] z = w (rank-one update of L diag(fr))
        Li = self.Linv
        y = [sum(Li[i][j] * w[j] for j in range(4)) / fr[i] for i in range(4)]  # B⁻¹ w
        b0 = [Li[i][0] / fr[i] for i in range(4)]  # B⁻¹ e0
        c = [fl[i] - fr[i] for i in range(4)]  # lift row: Σ fl_i z_i = Σ fr_i z_i + c·z
        den = 1.0 + sum(c[i] * b0[i] for i in range(4))
        cy = sum(c[i] * y[i] for i in range(4))
        z = [y[i] - b0[i] * cy / den for i in range(4)]
        dt = t - self._last_update if self._last_update is not None else 1.0 / self.rate_hz
        self._last_update = t
        dt = min(max(dt, 0.0), G.max_gap_s)
        self._kalman(z, dt)
        self.n_samples += 1
        sd = [math.sqrt(x) for x in self.var]
        for _, i, text in self.monitor.update(t, self.rho, sd):
            ev = FaultEvent(t, i + 1, text)
            self.events.append(ev)
            self._unsent.append(ev)

    def _kalman(self, z: list[float], dt: float) -> None:
        G = self.G
        beta = 1.0 - math.exp(-dt / G.jump_tau_s)
        ra = 1.0 - math.exp(-dt / G.r_tau_s)
        nei = beta / (2.0 - beta)  # variance ratio of the running mean
        jump2, jmin, rf = G.jump_sigmas**2, G.jump_min, G.r_floor
        dtq = G.q * dt
        rho, var, rr, mean = self.rho, self.var, self.r, self.mean_innov
        for i in range(4):
            pv = var[i] + dtq
            innov = z[i] - rho[i]
            mi = mean[i] + beta * (innov - mean[i])
            r_i = rr[i]
            jump = mi * mi > jump2 * (r_i * nei + pv) and abs(mi) > jmin
            if jump:  # a step: re-open the variance to it, keep the noise estimate
                pv = max(pv, mi * mi)
                mean[i] = 0.0
            else:
                mean[i] = mi
                rr[i] = r_i = max(r_i + ra * (innov * innov - r_i), rf)
            k = pv / (pv + r_i)
            rho[i] = min(max(rho[i] + k * innov, 0.0), 1.0)
            var[i] = (1.0 - k) * pv

    # --- output ------------------------------------------------------------------------

    def estimate(self) -> tuple[list[float], list[float], int]:
        """(ρ̂ [4], σ [4], how many samples went into it)."""
        return self.rho[:], [math.sqrt(x) for x in self.var], self.n_samples

    def messages(self, time_boot_ms: int) -> list:
        """What to publish now (as direct mode does, at 10 Hz): STATUSTEXT for each fault event
        not yet published, NAMED_VALUE_FLOAT RHO1..4 and RHOSD1..4, and DEBUG_FLOAT_ARRAY
        RHO_HAT (array_id 1: ρ̂ [0:4], σ [4:8]; direct mode's D̄̂ and FTC ρ̂ slots [8:16] are 0,
        offboard has neither)."""
        out = []
        for ev in self._unsent:
            sev = mavlink.MAV_SEVERITY_WARNING if ev.kind == "fault" else mavlink.MAV_SEVERITY_NOTICE
            out.append(mavlink.MAVLink_statustext_message(sev, ev.text.encode()[:50], 0, 0))
        self._unsent.clear()
        rho, sd, _ = self.estimate()
        values = [*rho, *sd]
        ms = int(time_boot_ms)
        out += [mavlink.MAVLink_named_value_float_message(ms, name, v) for name, v in zip(_NAMES, values)]
        out.append(mavlink.MAVLink_debug_float_array_message(ms * 1000, b"RHO_HAT", 1, values + _PAD50))
        return out
