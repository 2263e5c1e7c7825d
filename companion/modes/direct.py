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
    ms = mission.variant(variant)
    P, C = ms.vehicle, ms.controller
    fs_cfg = failsafe or FailsafeConfig()
    comp = _compensator(ms, latency_budget_s, fs_cfg)
    link, out = _endpoints(ms, variant, sim, tlog_path, gcs, signing_key, comp)
    ctrl = Controller(P, C, ms.obstacles)
    adapter = StateAdapter()
    # hot callables bound once (and, with APF_LOOP_PROFILE set, timed: mavio.loopprof)
    update, feed, target_at = ctrl.update, adapter.feed, ms.target.at
    dec_state, enc_commands, dec_commands = decode_state, encode_commands, decode_commands
    prof = loopprof.for_process("companion")
    if prof is not None:
        prof.endpoint(link)
        if out is not None:
            prof.endpoint(out)
        update, target_at = prof.wrap("control", update), prof.wrap("control", target_at)
        feed, dec_state = prof.wrap("decode", feed), prof.wrap("decode", dec_state)
        enc_commands, dec_commands = prof.wrap("encode", enc_commands), prof.wrap("book", dec_commands)
    res = DirectResult()
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )
    link.send(heartbeat)  # introduces us to the simulator
    events = EventBook(res.events)
    next_pub = 0
    next_hb = HEARTBEAT_PERIOD_US
    perf = time.perf_counter
    t_wall0 = perf()
    end_us = int(round(ms.duration_s * 1e6))
    next_progress = 1_000_000
    shown = 0
    next_hello = perf() + HELLO_PERIOD_S
    last_cmd = None
    last_state_wall = perf()
    failsafe_since: float | None = None
    fs_base = 0
    next_resend = 0.0
    last_us = 0
    lift = P.m * P.g  # the last hover lift Σ ρ̂_i f_i, for the failsafe
    rho_last = [1.0, 1.0, 1.0, 1.0]
    nonfinite = 0
    last_batch: list = []  # with a latency budget: the last datagram of commands
    recent: list = []  # … and the last commands sent (those not yet due ride along in the next)
    sent: list = []

    def book(st, step, target, f_cmd, tick_s: float, us: int) -> None:
        """After a controller tick: the log row, events, the 10 Hz estimate and heartbeat."""
        nonlocal next_pub, next_hb
        res.ticks += 1
        if keep_rows:
            res.rows.append(log_row(st.t, None, step, target, ms.faults.rho(st.t), f_cmd, _ZERO4, False, tick_s))
        trap = events.trap(st.t, step.ref.trapped)
        if trap is not None and out is not None:
            text = "trap detected: climbing over" if step.ref.trapped else trap
            out.send(_statustext(mavlink.MAV_SEVERITY_WARNING if step.ref.trapped else 6, text))
        for kind, _, text in events.faults(st.t, step.wrench.rho, step.wrench.sd):
            if out is not None:
                sev = mavlink.MAV_SEVERITY_WARNING if kind == "fault" else mavlink.MAV_SEVERITY_NOTICE
                out.send(_statustext(sev, text))
        if out is not None and us >= next_pub:
            next_pub += PUBLISH_PERIOD_US
            boot_ms = us // 1000
            # the published estimate is the wrench estimator's, with its confidence: RHO1..4,
            # RHOSD1..4, DBAR1..4; one datagram for the lot (a GCS reads several messages per datagram)
            values = (*step.wrench.rho, *step.wrench.sd, *step.ftc.dbar_hat)
            pub = [(_NAMED_FLOAT, (boot_ms, name, v)) for name, v in zip(_PUBLISHED, values)]
            # RHO_HAT: the estimate (4), its σ (4), D̄̂ (4), the ρ̂ the FTC uses (4)
            pub.append((_FLOAT_ARRAY, (us, b"RHO_HAT", 1, [*values, *step.ftc.rho_hat, *_PAD42])))
            out.send_args(*pub)
        if out is not None and us >= next_hb:
            next_hb += HEARTBEAT_PERIOD_US
            out.send(heartbeat)

    if prof is not None:
        book = prof.wrap("book", book)

    def finished(st, us: int) -> bool:
        """After each state answered: progress about once a simulated second; True at the end."""
        nonlocal next_progress, shown
        if progress is not None and us >= next_progress:
            next_progress += 1_000_000
            progress(st.t, ms.duration_s, res.events[shown:])
            shown = len(res.events)
        if us >= end_us:
            res.completed = True
            return True
        return False

    def guarded(step) -> list[float]:
        """The thrusts to send: NaN or inf never reaches the motors (the failsafe thrust
        goes instead); a finite command updates the failsafe's hover lift."""
        nonlocal nonfinite, lift, rho_last
        f_out = step.f
        f0, f1, f2, f3 = f_out
        if not (-1e9 < f0 < 1e9 and -1e9 < f1 < 1e9 and -1e9 < f2 < 1e9 and -1e9 < f3 < 1e9):
            nonfinite += 1
            return failsafe_thrusts(lift, rho_last, P.f_max, 0.0, fs_cfg)
        rho_last = r0, r1, r2, r3 = step.ftc.rho_hat
        lift = r0 * f0 + r1 * f1 + r2 * f2 + r3 * f3
        return f_out

    def control(st, slot_us: int) -> list[float]:
        """Latency budget: one controller tick for the slot at slot_us, from the state
        predicted for then; the command joins the datagram being built."""
        target = target_at(st.t)
        t0 = perf()
        step = update(st, target)
        tick_s = perf() - t0
        u = enc_commands(guarded(step), P)
        if slot_us < end_us:
            sent.append(mavlink.MAVLink_hil_actuator_controls_message(slot_us, u + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))
        f_cmd = dec_commands(u, P)
        book(st, step, target, f_cmd, tick_s, slot_us)
        return f_cmd

    def silent(now: float) -> None:
        """No state this wait: before the first, the hello again; after it, past the state
        timeout the companion stops, past the link timeout the failsafe (level, then down)."""
        nonlocal next_hello, failsafe_since, fs_base, next_resend
        lost = now - last_state_wall
        if lost > state_timeout_s:
            if out is not None:
                out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "failsafe: state lost, companion stops"))
            raise TimeoutError(f"no state from the simulator for {state_timeout_s:g} s")
        if not res.ticks:  # no state yet: the hello may have been lost, say it again
            if now >= next_hello:
                link.send(heartbeat)
                next_hello = now + HELLO_PERIOD_S
            return
        if lost <= fs_cfg.link_timeout_s:
            return
        if failsafe_since is None:
            failsafe_since = now
            if comp is not None:  # failsafe commands go after the whole schedule
                fs_base = (comp.stamps[-1] if comp.stamps else last_us) + comp.interval_us
            text = f"failsafe: no state for {fs_cfg.link_timeout_s:g} s, holding level, then descending"
            res.events.append((last_us * 1e-6, text))
            res.failsafes += 1
            if out is not None:
                out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, text))
        if now >= next_resend and last_us < end_us:
            # stamped with the last state's time: a lockstep simulator still waits for it;
            # with a latency budget, after the whole schedule (due at once, and newer)
            f_fs = failsafe_thrusts(lift, rho_last, P.f_max, now - failsafe_since, fs_cfg)
            u_fs = encode_commands(f_fs, P)
            stamp = last_us
            if comp is not None:
                stamp = fs_base + int((now - failsafe_since) * 1e6)
                comp.record(stamp, decode_commands(u_fs, P))
            link.send(mavlink.MAVLink_hil_actuator_controls_message(
                stamp, u_fs + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))  # fmt: skip
            next_resend = now + fs_cfg.resend_s

    try:
        while True:
            now = perf()
            if not res.ticks:
                wait = next_hello - now
            elif failsafe_since is None:
                wait = last_state_wall + fs_cfg.link_timeout_s - now
            else:
                wait = next_resend - now
            msgs = link.recv(max(wait, 0.0005))
            got = False
            for msg in msgs:
                fields = feed(msg)
                if fields is None:
                    continue
                if prof is not None and not res.ticks:
                    prof.start()  # the loop from the first state on (not the wait for sim-bridge)
                got = True
                last_state_wall = perf()
                if res.ticks and fields.time_usec == last_us:  # a repeated batch: our answer was lost
                    if comp is not None and last_batch:
                        link.send(*last_batch)
                    elif last_cmd is not None:
                        link.send_args(last_cmd)
                    continue
                if failsafe_since is not None:
                    text = f"failsafe cleared: state back after {last_state_wall - failsafe_since:.2f} s"
                    res.events.append((fields.time_usec * 1e-6, text))
                    if out is not None:
                        out.send(_statustext(mavlink.MAV_SEVERITY_NOTICE, text))
                    failsafe_since = None
                st = dec_state(fields)
                if comp is not None:
                    us = last_us = fields.time_usec
                    sent.clear()
                    comp.compensate(st, us, control)
                    if sent:
                        # the earlier commands not yet due ride along: one lost datagram costs nothing
                        last_batch = [m for m in recent if m.time_usec > us] + sent
                        link.send(*last_batch)
                        recent = (recent + sent)[-REPEAT_COMMANDS:]
                    if finished(st, us):
                        return res
                    continue
                target = target_at(st.t)
                t0 = perf()
                step = update(st, target)
                tick_s = perf() - t0
                u = enc_commands(guarded(step), P)
                us = last_us = fields.time_usec
                if us < end_us:
                    last_cmd = (_ACTUATORS, (us, u + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))
                    link.send_args(last_cmd)
                book(st, step, target, dec_commands(u, P), tick_s, us)
                if finished(st, us):
                    return res
            if not got:
                silent(perf())
    except KeyboardInterrupt:  # SIGINT, or SIGTERM through mavio.signals: keep what was flown
        res.interrupted = True
        if out is not None:
            out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "companion stopped by a signal"))
        return res
    finally:
        res.wall_time_s = perf() - t_wall0
        if prof is not None:
            prof.stop(res.ticks)
            prof.write()
        res.reanchors = ctrl.ref.reanchor_count
        _close(res, link, out, adapter, comp, nonfinite)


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
