"""Direct mode: the companion flies a simulator that speaks the PX4 simulator API.

State in (HIL_STATE_QUATERNION closes each lockstep batch; LOCAL_POSITION_NED and
ATTITUDE_QUATERNION carry the measured state) → the one state adapter → the control
cascade → HIL_ACTUATOR_CONTROLS out. ρ̂ and D̄̂ go to the GCS output as NAMED_VALUE_FLOAT
RHO1..4 (the wrench estimate), RHOSD1..4 (its σ), DBAR1..4 and one DEBUG_FLOAT_ARRAY
RHO_HAT at 10 Hz, with a HEARTBEAT as an
onboard controller and STATUSTEXT on events. Every packet both ways goes to the tlog.

With a latency budget D (a real-time simulator behind a slow or jittery link, played out
by `sim-bridge serve --playout`), each state produces the commands for the control slots
up to its time + D, computed from predicted states and stamped with the simulated time
they are to be applied at (companion.estimation.predictor); each datagram repeats the commands sent
before that are not yet due, so a lost datagram costs nothing.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.control.controller import Controller
from companion.estimation.fault_monitor import EventBook
from companion.estimation.predictor import MAX_BUDGET_S, DelayCompensator
from companion.modes.failsafe import FailsafeConfig, failsafe_thrusts
from companion.modes.record import log_row
from mavio import loopprof
from mavio.adapter import StateAdapter
from mavio.link import UdpEndpoint, mavlink
from mavio.mavfast import codec_for, packer_for
from mavio.tlog import TlogWriter
from mavio.wire import decode_commands, decode_state, encode_commands
from quadmodel.mission import Mission

MODE_ARMED = 128
FLAG_LOCKSTEP = 1
PUBLISH_PERIOD_US = 100_000  # 10 Hz
HEARTBEAT_PERIOD_US = 1_000_000
HELLO_PERIOD_S = 0.1  # the introduction to the simulator is repeated until state arrives
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_PAD12 = [0.0] * 12
REPEAT_COMMANDS = 16  # with a latency budget: at most this many earlier commands ride along in a datagram
# lockstep commands and the 10 Hz estimate are packed straight from their values (UdpEndpoint.send_args)
_ACTUATORS = codec_for(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
_NAMED_FLOAT = packer_for(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
_FLOAT_ARRAY = packer_for(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY)
_PUBLISHED = tuple(f"{what}{i}".encode() for what in ("RHO", "RHOSD", "DBAR") for i in range(1, 5))
_PAD42 = [0.0] * (58 - 16)


@dataclass
class DirectResult:
    rows: list[tuple] = field(default_factory=list)  # one per tick, when run_direct keeps them
    ticks: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)
    reanchors: int = 0
    wall_time_s: float = 0.0
    link: dict = field(default_factory=dict)
    completed: bool = False
    failsafes: int = 0
    interrupted: bool = False
    compensation: dict | None = None  # the delay compensator's counts, with a latency budget


def sidecar_path(tlog_path: str | Path) -> Path:
    return Path(str(tlog_path) + ".json")


def write_sidecar(tlog_path: str | Path, ms: Mission, variant: str) -> None:
    """What a replay needs beyond the packets to re-run the session: which mission (and
    the hash of its file, to notice an edited one), variant and seed."""
    src = Path(ms.source).resolve()
    digest = hashlib.sha256(src.read_bytes()).hexdigest() if src.is_file() else None
    meta = {"recorded_by": "companion direct mode", "mission": str(src), "mission_sha256": digest,
            "variant": variant, "seed": ms.seed, "ftc_rate_hz": ms.controller.ftc_rate_hz}  # fmt: skip
    sidecar_path(tlog_path).write_text(json.dumps(meta, indent=2) + "\n")


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)


def run_direct(
    mission: Mission,
    variant: str,
    sim: tuple[str, int],
    tlog_path: str | None = None,
    gcs: tuple[str, int] | None = None,
    state_timeout_s: float = 5.0,
    progress=None,
    failsafe: FailsafeConfig | None = None,
    signing_key: bytes | None = None,
    latency_budget_s: float | None = None,
    keep_rows: bool = True,
) -> DirectResult:
    """Fly `mission` (the controller side) against the simulator at `sim` until its duration.
    keep_rows: keep the per-tick log in memory (for metrics after the flight); a companion
    flying for real keeps only the tlog, so its memory does not grow with the flight.
    latency_budget_s: stamp commands that far ahead and predict through the delay (the
    simulator must play them out; see companion.estimation.predictor); None: answer each state."""
    flight = DirectFlight(mission, variant, sim, tlog_path, gcs, state_timeout_s, progress, failsafe, signing_key,
                          latency_budget_s, keep_rows)  # fmt: skip
    return flight.run()


class DirectFlight:
    """One direct-mode flight in its phases: set up (endpoints, controller, the hot
    callables bound once), then per state received the controller tick and its booking,
    and while no state comes the hello, the failsafe or the stop; closed in `run`."""

    def __init__(self, mission: Mission, variant: str, sim: tuple[str, int], tlog_path: str | None,
                 gcs: tuple[str, int] | None, state_timeout_s: float, progress, failsafe: FailsafeConfig | None,
                 signing_key: bytes | None, latency_budget_s: float | None, keep_rows: bool) -> None:  # fmt: skip
        self.ms = ms = mission.variant(variant)
        self.P = ms.vehicle
        self.fs_cfg = failsafe or FailsafeConfig()
        self.comp = _compensator(ms, latency_budget_s, self.fs_cfg)
        self.link, self.out = _endpoints(ms, variant, sim, tlog_path, gcs, signing_key, self.comp)
        self.ctrl = Controller(self.P, ms.controller, ms.obstacles)
        self.adapter = StateAdapter()
        self.state_timeout_s, self.progress, self.keep_rows = state_timeout_s, progress, keep_rows
        # hot callables bound once (and, with APF_LOOP_PROFILE set, timed: mavio.loopprof)
        self.update, self.feed, self.target_at = self.ctrl.update, self.adapter.feed, ms.target.at
        self.dec_state, self.enc_commands, self.dec_commands = decode_state, encode_commands, decode_commands
        self.prof = loopprof.for_process("companion")
        if self.prof is not None:
            self._profiled(self.prof)
        self.res = DirectResult()
        self.heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )
        self.events = EventBook(self.res.events)
        self.next_pub, self.next_hb = 0, HEARTBEAT_PERIOD_US
        self.end_us = int(round(ms.duration_s * 1e6))
        self.next_progress, self.shown = 1_000_000, 0
        self.next_hello = self.last_state_wall = time.perf_counter()
        self.last_cmd = None
        self.failsafe_since: float | None = None
        self.fs_base, self.next_resend, self.last_us = 0, 0.0, 0
        self.lift = self.P.m * self.P.g  # the last hover lift Σ ρ̂_i f_i, for the failsafe
        self.rho_last = [1.0, 1.0, 1.0, 1.0]
        self.nonfinite = 0
        self.last_batch: list = []  # with a latency budget: the last datagram of commands
        self.recent: list = []  # … and the last commands sent (those not yet due ride along in the next)
        self.sent: list = []

    def _profiled(self, prof) -> None:
        prof.endpoint(self.link)
        if self.out is not None:
            prof.endpoint(self.out)
        self.update, self.target_at = prof.wrap("control", self.update), prof.wrap("control", self.target_at)
        self.feed, self.dec_state = prof.wrap("decode", self.feed), prof.wrap("decode", self.dec_state)
        self.enc_commands, self.dec_commands = prof.wrap("encode", self.enc_commands), prof.wrap("book",
                                                                                                 self.dec_commands)
        self.book = prof.wrap("book", self.book)  # type: ignore[method-assign]

    def run(self) -> DirectResult:
        """The loop: wait for state (no longer than the next thing due without it), answer
        each new state, and on silence the hello, failsafe or stop. Keeps what was flown on
        a signal; always closes the endpoints and writes the link's statistics."""
        res, link, perf = self.res, self.link, time.perf_counter
        t_wall0 = perf()
        link.send(self.heartbeat)  # introduces us to the simulator
        self.next_hello = perf() + HELLO_PERIOD_S
        self.last_state_wall = perf()
        try:
            while True:
                now = perf()
                if not res.ticks:
                    wait = self.next_hello - now
                elif self.failsafe_since is None:
                    wait = self.last_state_wall + self.fs_cfg.link_timeout_s - now
                else:
                    wait = self.next_resend - now
                got = False
                for msg in link.recv(max(wait, 0.0005)):
                    fields = self.feed(msg)
                    if fields is None:
                        continue
                    got = True
                    if self.on_state(fields):
                        return res
                if not got:
                    self.silent(perf())
        except KeyboardInterrupt:  # SIGINT, or SIGTERM through mavio.signals: keep what was flown
            res.interrupted = True
            if self.out is not None:
                self.out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "companion stopped by a signal"))
            return res
        finally:
            res.wall_time_s = perf() - t_wall0
            if self.prof is not None:
                self.prof.stop(res.ticks)
                self.prof.write()
            res.reanchors = self.ctrl.ref.reanchor_count
            _close(res, link, self.out, self.adapter, self.comp, self.nonfinite)

    def on_state(self, fields) -> bool:
        """One state from the simulator: a repeat gets our last answer again, a new one the
        controller's (or, with a latency budget, the compensator's slots). → True at the end."""
        res, link = self.res, self.link
        if self.prof is not None and not res.ticks:
            self.prof.start()  # the loop from the first state on (not the wait for sim-bridge)
        self.last_state_wall = time.perf_counter()
        if res.ticks and fields.time_usec == self.last_us:  # a repeated batch: our answer was lost
            if self.comp is not None and self.last_batch:
                link.send(*self.last_batch)
            elif self.last_cmd is not None:
                link.send_args(self.last_cmd)
            return False
        if self.failsafe_since is not None:
            self._failsafe_cleared(fields.time_usec)
        st = self.dec_state(fields)
        us = self.last_us = fields.time_usec
        if self.comp is not None:
            self._compensated(st, us)
            return self.finished(st, us)
        target, step, tick_s, u = self._tick(st)
        if us < self.end_us:
            self.last_cmd = (_ACTUATORS, (us, u + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))
            link.send_args(self.last_cmd)
        self.book(st, step, target, self.dec_commands(u, self.P), tick_s, us)
        return self.finished(st, us)

    def _tick(self, st):
        """One controller tick on `st`: → (target, step, its time in s, the guarded commands 0..1)."""
        target = self.target_at(st.t)
        t0 = time.perf_counter()
        step = self.update(st, target)
        tick_s = time.perf_counter() - t0
        return target, step, tick_s, self.enc_commands(self.guarded(step), self.P)

    def _compensated(self, st, us: int) -> None:
        """Latency budget: the compensator's slots up to us + D, in one datagram with the
        earlier commands not yet due (one lost datagram costs nothing)."""
        self.sent.clear()
        self.comp.compensate(st, us, self.control)
        if self.sent:
            self.last_batch = [m for m in self.recent if m.time_usec > us] + self.sent
            self.link.send(*self.last_batch)
            self.recent = (self.recent + self.sent)[-REPEAT_COMMANDS:]

    def _failsafe_cleared(self, time_usec: int) -> None:
        text = f"failsafe cleared: state back after {self.last_state_wall - self.failsafe_since:.2f} s"
        self.res.events.append((time_usec * 1e-6, text))
        if self.out is not None:
            self.out.send(_statustext(mavlink.MAV_SEVERITY_NOTICE, text))
        self.failsafe_since = None

    def book(self, st, step, target, f_cmd, tick_s: float, us: int) -> None:
        """After a controller tick: the log row, events, the 10 Hz estimate and heartbeat."""
        res, out = self.res, self.out
        res.ticks += 1
        if self.keep_rows:
            res.rows.append(log_row(st.t, None, step, target, self.ms.faults.rho(st.t), f_cmd, _ZERO4, False, tick_s))
        trap = self.events.trap(st.t, step.ref.trapped)
        if trap is not None and out is not None:
            text = "trap detected: climbing over" if step.ref.trapped else trap
            out.send(_statustext(mavlink.MAV_SEVERITY_WARNING if step.ref.trapped else 6, text))
        for kind, _, text in self.events.faults(st.t, step.wrench.rho, step.wrench.sd):
            if out is not None:
                sev = mavlink.MAV_SEVERITY_WARNING if kind == "fault" else mavlink.MAV_SEVERITY_NOTICE
                out.send(_statustext(sev, text))
        if out is not None and us >= self.next_pub:
            self.next_pub += PUBLISH_PERIOD_US
            self._publish(step, us)
        if out is not None and us >= self.next_hb:
            self.next_hb += HEARTBEAT_PERIOD_US
            out.send(self.heartbeat)

    def _publish(self, step, us: int) -> None:
        """The published estimate is the wrench estimator's, with its confidence: RHO1..4,
        RHOSD1..4, DBAR1..4; one datagram for the lot (a GCS reads several messages per datagram)."""
        boot_ms = us // 1000
        values = (*step.wrench.rho, *step.wrench.sd, *step.ftc.dbar_hat)
        pub = [(_NAMED_FLOAT, (boot_ms, name, v)) for name, v in zip(_PUBLISHED, values)]
        # RHO_HAT: the estimate (4), its σ (4), D̄̂ (4), the ρ̂ the FTC uses (4)
        pub.append((_FLOAT_ARRAY, (us, b"RHO_HAT", 1, [*values, *step.ftc.rho_hat, *_PAD42])))
        self.out.send_args(*pub)

    def finished(self, st, us: int) -> bool:
        """After each state answered: progress about once a simulated second; True at the end."""
        res = self.res
        if self.progress is not None and us >= self.next_progress:
            self.next_progress += 1_000_000
            self.progress(st.t, self.ms.duration_s, res.events[self.shown :])
            self.shown = len(res.events)
        if us >= self.end_us:
            res.completed = True
            return True
        return False

    def guarded(self, step) -> list[float]:
        """The thrusts to send: NaN or inf never reaches the motors (the failsafe thrust
        goes instead); a finite command updates the failsafe's hover lift."""
        f_out = step.f
        f0, f1, f2, f3 = f_out
        if not (-1e9 < f0 < 1e9 and -1e9 < f1 < 1e9 and -1e9 < f2 < 1e9 and -1e9 < f3 < 1e9):
            self.nonfinite += 1
            return failsafe_thrusts(self.lift, self.rho_last, self.P.f_max, 0.0, self.fs_cfg)
        self.rho_last = r0, r1, r2, r3 = step.ftc.rho_hat
        self.lift = r0 * f0 + r1 * f1 + r2 * f2 + r3 * f3
        return f_out

    def control(self, st, slot_us: int) -> list[float]:
        """Latency budget: one controller tick for the slot at slot_us, from the state
        predicted for then; the command joins the datagram being built."""
        target, step, tick_s, u = self._tick(st)
        if slot_us < self.end_us:
            self.sent.append(mavlink.MAVLink_hil_actuator_controls_message(slot_us, u + _PAD12, MODE_ARMED,
                                                                           FLAG_LOCKSTEP))  # fmt: skip
        f_cmd = self.dec_commands(u, self.P)
        self.book(st, step, target, f_cmd, tick_s, slot_us)
        return f_cmd

    def silent(self, now: float) -> None:
        """No state this wait: before the first, the hello again; after it, past the state
        timeout the companion stops, past the link timeout the failsafe (level, then down)."""
        lost = now - self.last_state_wall
        if lost > self.state_timeout_s:
            if self.out is not None:
                self.out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "failsafe: state lost, companion stops"))
            raise TimeoutError(f"no state from the simulator for {self.state_timeout_s:g} s")
        if not self.res.ticks:  # no state yet: the hello may have been lost, say it again
            if now >= self.next_hello:
                self.link.send(self.heartbeat)
                self.next_hello = now + HELLO_PERIOD_S
            return
        if lost <= self.fs_cfg.link_timeout_s:
            return
        if self.failsafe_since is None:
            self._failsafe_enter(now)
        if now >= self.next_resend and self.last_us < self.end_us:
            self._failsafe_send(now)

    def _failsafe_enter(self, now: float) -> None:
        self.failsafe_since = now
        comp = self.comp
        if comp is not None:  # failsafe commands go after the whole schedule
            self.fs_base = (comp.stamps[-1] if comp.stamps else self.last_us) + comp.interval_us
        text = f"failsafe: no state for {self.fs_cfg.link_timeout_s:g} s, holding level, then descending"
        self.res.events.append((self.last_us * 1e-6, text))
        self.res.failsafes += 1
        if self.out is not None:
            self.out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, text))

    def _failsafe_send(self, now: float) -> None:
        """Stamped with the last state's time: a lockstep simulator still waits for it; with
        a latency budget, after the whole schedule (due at once, and newer)."""
        P = self.P
        f_fs = failsafe_thrusts(self.lift, self.rho_last, P.f_max, now - self.failsafe_since, self.fs_cfg)
        u_fs = encode_commands(f_fs, P)
        stamp = self.last_us
        if self.comp is not None:
            stamp = self.fs_base + int((now - self.failsafe_since) * 1e6)
            self.comp.record(stamp, decode_commands(u_fs, P))
        self.link.send(mavlink.MAVLink_hil_actuator_controls_message(stamp, u_fs + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))
        self.next_resend = now + self.fs_cfg.resend_s


def _compensator(ms: Mission, latency_budget_s: float | None, fs_cfg: FailsafeConfig) -> DelayCompensator | None:
    """The delay compensator for a latency budget (None without one), on the simulator's
    control interval (whole physics steps, as sim-bridge makes it)."""
    if latency_budget_s is None:
        return None
    if not 0.0 <= latency_budget_s <= MAX_BUDGET_S or latency_budget_s >= fs_cfg.link_timeout_s:
        raise ValueError(f"latency budget {latency_budget_s:g} s: between 0 and {MAX_BUDGET_S:g} s and "
                         f"below the link timeout {fs_cfg.link_timeout_s:g} s")  # fmt: skip
    steps = max(1, int(round(ms.physics_rate_hz / ms.controller.ftc_rate_hz)))
    return DelayCompensator(ms.vehicle, int(round(steps * 1e6 / ms.physics_rate_hz)), latency_budget_s, steps)


def _endpoints(ms: Mission, variant: str, sim: tuple[str, int], tlog_path: str | None, gcs: tuple[str, int] | None,
               signing_key: bytes | None,
               comp: DelayCompensator | None) -> tuple[UdpEndpoint, UdpEndpoint | None]:  # fmt: skip
    """The simulator link and the GCS output (None without a GCS or a tlog), both recorded
    to the tlog; the sidecar written beside it."""
    tlog = TlogWriter(tlog_path) if tlog_path else None
    link = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, bind=("127.0.0.1", 0), peer=sim, tlog=tlog)
    # raw IMU and GPS are for an autopilot's estimator; direct mode records them unread
    link.skip_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_GPS})
    link.spin_s = 0.002 if comp is None else 0.0  # commands due later need no µs wake-ups
    link.fast_ids = frozenset({mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                               mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})  # fmt: skip
    link.allowed = {(1, 1)}  # state only from the simulator (sim-bridge is system 1, component 1)
    if signing_key is not None:
        link.setup_signing(signing_key)
    # the GCS output; without a GCS its messages still go to the tlog, so a replay finds ρ̂
    out = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, peer=gcs, tlog=tlog) if gcs or tlog else None
    if out is not None:
        out.record_unsent = True
    if tlog_path:
        write_sidecar(tlog_path, ms, variant)
    return link, out


def _close(res: DirectResult, link: UdpEndpoint, out: UdpEndpoint | None, adapter: StateAdapter,
           comp: DelayCompensator | None, nonfinite: int) -> None:  # fmt: skip
    """After the flight: the link's statistics (with the adapter's rejections and the
    compensator's counts) into the result, the sockets closed."""
    for why, n in adapter.rejected.items():
        link.stats.rejected_by[why] = link.stats.rejected_by.get(why, 0) + n
        link.stats.rx_rejected += n
    link.stats.rx_stale += adapter.stale
    if nonfinite:
        link.stats.rejected_by["controller output not finite (failsafe thrust sent)"] = nonfinite
    res.link = link.stats.as_dict()
    if comp is not None:
        res.compensation = {"latency_budget_s": comp.budget_us * 1e-6, **comp.stats.as_dict()}
        res.link["compensation"] = res.compensation
    link.close()
    if out is not None:
        out.sock.close()
