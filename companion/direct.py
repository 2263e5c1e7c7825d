"""Direct mode: the companion flies a simulator that speaks the PX4 simulator API.

State in (HIL_STATE_QUATERNION closes each lockstep batch; LOCAL_POSITION_NED and
ATTITUDE_QUATERNION carry the measured state) → the one state adapter → the control
cascade → HIL_ACTUATOR_CONTROLS out. ρ̂ and D̄̂ go to the GCS output as NAMED_VALUE_FLOAT
RHO1..4 / DBAR1..4 and one DEBUG_FLOAT_ARRAY RHO_HAT at 10 Hz, with a HEARTBEAT as an
onboard controller and STATUSTEXT on events. Every packet both ways goes to the tlog.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from companion import frames
from companion.controller import Controller
from companion.link import UdpEndpoint, mavlink
from companion.mission.model import Mission
from companion.mission.runner import log_row
from companion.tlog import TlogWriter
from companion.wire import StateFields, decode_commands, decode_state, encode_commands

MODE_ARMED = 128
FLAG_LOCKSTEP = 1
PUBLISH_PERIOD_US = 100_000  # 10 Hz
HEARTBEAT_PERIOD_US = 1_000_000
FAULT_THRESHOLD = 0.85  # ρ̂_i below this is reported as a motor fault …
FAULT_CLEAR = 0.9  # … and as recovered above this (hysteresis)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_PAD12 = [0.0] * 12


class StateAdapter:
    """Whatever state arrives → one StateFields per batch. Direct mode takes position and
    velocity from LOCAL_POSITION_NED and attitude and rates from ATTITUDE_QUATERNION, both
    float32, stamped by the HIL_STATE_QUATERNION that closes the batch. A simulator that
    sends only the PX4 API's HIL_STATE_QUATERNION is flown from that alone (degE7, mm,
    cm/s: coarser), in a local frame about its first position."""

    def __init__(self) -> None:
        self.lpn = None
        self.aq = None
        self.origin: tuple[float, float, float] | None = None
        self.fallbacks = 0

    def _keep(self, msg) -> bool:
        """Remember the estimator-like pieces; True if msg was one of them."""
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.lpn = msg
        elif kind == "ATTITUDE_QUATERNION":
            self.aq = msg
        else:
            return False
        return True

    def _pair(self, time_usec: int) -> StateFields:
        lpn, aq = self.lpn, self.aq
        ned = (lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz, aq.q1, aq.q2, aq.q3, aq.q4,
               aq.rollspeed, aq.pitchspeed, aq.yawspeed)  # fmt: skip
        return StateFields(time_usec, ned)

    def feed(self, msg) -> StateFields | None:
        if self._keep(msg) or msg.get_type() != "HIL_STATE_QUATERNION":
            return None
        lpn, aq = self.lpn, self.aq
        us = msg.time_usec
        ms = us // 1000
        if lpn is None or aq is None or lpn.time_boot_ms != ms or aq.time_boot_ms != ms:
            return self._from_hil_state(msg)
        return self._pair(us)

    def _from_hil_state(self, msg) -> StateFields:
        g = (frames.degE7_to_deg(msg.lat), frames.degE7_to_deg(msg.lon), frames.mm_to_m(msg.alt))
        if self.origin is None:
            self.origin = g
        self.fallbacks += 1
        p_ned = frames.enu_to_ned(frames.global_to_local_enu(g, self.origin))
        v_ned = (frames.cmps_to_mps(msg.vx), frames.cmps_to_mps(msg.vy), frames.cmps_to_mps(msg.vz))
        q = msg.attitude_quaternion
        return StateFields(msg.time_usec, (*p_ned, *v_ned, q[0], q[1], q[2], q[3], msg.rollspeed, msg.pitchspeed,
                                           msg.yawspeed))  # fmt: skip


@dataclass
class DirectResult:
    rows: list[tuple] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    reanchors: int = 0
    wall_time_s: float = 0.0
    link: dict = field(default_factory=dict)
    completed: bool = False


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
) -> DirectResult:
    """Fly `mission` (the controller side) against the simulator at `sim` until its duration."""
    ms = mission.variant(variant)
    P, C = ms.vehicle, ms.controller
    tlog = TlogWriter(tlog_path) if tlog_path else None
    link = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, bind=("127.0.0.1", 0), peer=sim, tlog=tlog)
    # raw IMU and GPS are for an autopilot's estimator; direct mode records them unread
    link.skip_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_GPS})
    link.spin_s = 0.002
    link.fast_ids = frozenset({mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                               mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})  # fmt: skip
    out = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, peer=gcs, tlog=tlog) if gcs else None
    ctrl = Controller(P, C, ms.obstacles)
    adapter = StateAdapter()
    res = DirectResult()
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )
    link.send(heartbeat)  # introduces us to the simulator
    trapped_prev = False
    faulty_prev: set[int] = set()
    next_pub = 0
    next_hb = HEARTBEAT_PERIOD_US
    perf = time.perf_counter
    t_wall0 = perf()
    end_us = int(round(ms.duration_s * 1e6))
    next_progress = 1_000_000
    shown = 0
    try:
        while True:
            msgs = link.recv(state_timeout_s)
            if not msgs:
                if out:
                    out.send(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "failsafe: state lost, companion stops"))
                raise TimeoutError(f"no state from the simulator for {state_timeout_s:g} s")
            for msg in msgs:
                fields = adapter.feed(msg)
                if fields is None:
                    continue
                st = decode_state(fields)
                target = ms.target.at(st.t)
                t0 = perf()
                step = ctrl.update(st, target)
                tick_s = perf() - t0
                u = encode_commands(step.f, P)
                us = fields.time_usec
                if us < end_us:
                    link.send(mavlink.MAVLink_hil_actuator_controls_message(
                        us, u + _PAD12, MODE_ARMED, FLAG_LOCKSTEP))  # fmt: skip
                f_cmd = decode_commands(u, P)
                res.rows.append(log_row(st.t, None, step, target, ms.faults.rho(st.t), f_cmd, _ZERO4, False,
                                        tick_s))  # fmt: skip
                if step.ref.trapped != trapped_prev:
                    text = "trap detected: climbing over" if step.ref.trapped else "trap left"
                    res.events.append((st.t, "trap detected" if step.ref.trapped else "trap left"))
                    if out:
                        out.send(_statustext(mavlink.MAV_SEVERITY_WARNING if step.ref.trapped else 6, text))
                    trapped_prev = step.ref.trapped
                rh = step.ftc.rho_hat
                if min(rh) < FAULT_CLEAR or faulty_prev:
                    faulty = {
                        i for i, r in enumerate(rh) if r < FAULT_THRESHOLD or (i in faulty_prev and r < FAULT_CLEAR)
                    }
                else:
                    faulty = faulty_prev
                if faulty != faulty_prev:
                    for i in sorted(faulty - faulty_prev):
                        text = f"fault detected: motor {i + 1} effectiveness {step.ftc.rho_hat[i]:.2f}"
                        res.events.append((st.t, text))
                        if out:
                            out.send(_statustext(mavlink.MAV_SEVERITY_WARNING, text))
                    for i in sorted(faulty_prev - faulty):
                        text = f"fault cleared: motor {i + 1} effectiveness {step.ftc.rho_hat[i]:.2f}"
                        res.events.append((st.t, text))
                        if out:
                            out.send(_statustext(mavlink.MAV_SEVERITY_NOTICE, text))
                    faulty_prev = faulty
                if out and us >= next_pub:
                    next_pub += PUBLISH_PERIOD_US
                    boot_ms = us // 1000
                    for i, v in enumerate(step.ftc.rho_hat):
                        out.send(mavlink.MAVLink_named_value_float_message(boot_ms, f"RHO{i + 1}".encode(), v))
                    for i, v in enumerate(step.ftc.dbar_hat):
                        out.send(mavlink.MAVLink_named_value_float_message(boot_ms, f"DBAR{i + 1}".encode(), v))
                    data = list(step.ftc.rho_hat) + list(step.ftc.dbar_hat)
                    out.send(mavlink.MAVLink_debug_float_array_message(us, b"RHO_HAT", 1, data + [0.0] * (58 - 8)))
                if out and us >= next_hb:
                    next_hb += HEARTBEAT_PERIOD_US
                    out.send(heartbeat)
                if progress is not None and us >= next_progress:
                    next_progress += 1_000_000
                    progress(st.t, ms.duration_s, res.events[shown:])
                    shown = len(res.events)
                if us >= end_us:
                    res.completed = True
                    return res
    finally:
        res.wall_time_s = perf() - t_wall0
        res.reanchors = ctrl.ref.reanchor_count
        res.link = link.stats.as_dict()
        link.close()
        if out:
            out.sock.close()
