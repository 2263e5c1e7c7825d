"""The live (offboard) motor-effectiveness estimator, companion.autopilot.live_estimate: on telemetry
a real PX4 SITL streamed while flying sim-bridge (tests/data/logs, see PROVENANCE.md), and
on synthetic PX4-like telemetry made from the project's own plant at uneven rates; the
published messages decode with pymavlink."""

from __future__ import annotations

import math
import os
import random
import struct
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.autopilot.live_estimate import LiveEstimator, LiveGains  # noqa: E402
from quadmodel import frames  # noqa: E402
from quadmodel.dynamics import PlantState, QuadrotorPlant  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402
from quadmodel.vehicle import (  # noqa: E402
    command_to_thrust,
    effectiveness_matrix,
    full_scale_thrust,  # noqa: E402
    invert4,
    thrust_to_command,
)

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / "tests" / "data" / "logs"
FAULT_LOG = LOGS / "px4_sitl_offboard_motor3_fault.tlog"  # ρ3 = 0.6 from t = 25 s (PX4 time)
CLEAN_LOG = LOGS / "px4_sitl_offboard_no_fault.tlog"  # the same vehicle manoeuvring, no fault
LANDING_LOG = LOGS / "px4_sitl_offboard_motor3_touchdown.tlog"  # ρ3 = 0.6, touchdown at 77.03 s
FAULT_T = 25.0
# the vehicle those logs flew (paper-quad with 4 N motors and 20 ms lag, like paper-realistic.toml)
VEHICLE = load_mission(ROOT / "configs" / "missions" / "paper-realistic.toml").vehicle


def _replay(path: Path, est: LiveEstimator, every_s: float = 0.05, keep=None) -> list[tuple]:
    """Feed a tlog through `est`; [(autopilot time, ρ̂, σ)] sampled every `every_s`."""
    log = mavutil.mavlink_connection(str(path))  # the default dialect: passing one would change it for all
    out, nxt = [], None
    while (m := log.recv_match()) is not None:
        if m.get_type() == "BAD_DATA" or (keep is not None and not keep(m)):
            continue
        est.feed(m)
        t = est.time
        if nxt is None or t >= nxt:
            rho, sd, _ = est.estimate()
            out.append((t, rho, sd))
            nxt = t + every_s
    log.close()
    return out


def _settled_after(series, t0: float, motor: int, value: float, tol: float) -> float:
    """Seconds after t0 from which ρ̂[motor] stays within tol of value to the end (inf: never)."""
    last_bad = None
    for t, rho, _ in series:
        if t >= t0 and abs(rho[motor] - value) >= tol:
            last_bad = t
    after = [t for t, _, _ in series if t >= t0 and (last_bad is None or t > last_bad)]
    return (after[0] - t0) if after else math.inf


# --- a real PX4 -----------------------------------------------------------------------------


def test_real_px4_log_finds_the_motor_3_fault_within_2_s_once():
    est = LiveEstimator(VEHICLE)
    series = _replay(FAULT_LOG, est)
    settle = _settled_after(series, FAULT_T, 2, 0.6, 0.1)
    assert settle <= 2.0, settle  # measured: 0.2 s
    assert _settled_after(series, FAULT_T, 2, 0.6, 0.05) <= 2.0  # measured: 0.3 s
    for t, rho, _ in series:
        healthy = [rho[i] for i in (0, 1, 3)] + ([rho[2]] if t < FAULT_T else [])
        assert all(abs(r - 1.0) < 0.05 for r in healthy), (t, rho)  # measured: ≤ 0.015
    assert [(e.motor, e.kind) for e in est.events] == [(3, "fault")]
    ev = est.events[0]
    assert FAULT_T < ev.t <= FAULT_T + 2.0  # measured: 0.34 s after onset
    assert ev.text.startswith("motor 3 effectiveness 0.6")
    rho, sd, n = est.estimate()
    assert abs(rho[2] - 0.6) < 0.02 and max(sd) < 0.02 and n > 400
    assert est.motor_source == "SERVO_OUTPUT_RAW"


def test_real_px4_log_without_fault_reports_nothing_while_manoeuvring():
    est = LiveEstimator(VEHICLE)
    series = _replay(CLEAN_LOG, est)
    assert est.events == []
    assert len(series) > 100
    for t, rho, _ in series:
        assert all(abs(r - 1.0) < 0.05 for r in rho), (t, rho)  # measured: ≤ 0.006
    assert est.n_samples > 300
    # PX4 went silent for 44 ms at 45.17 s while it cut the thrust: held, the outputs would
    # have read ρ1 = ρ4 ≈ 0.5 there; the step across the hole marks it unknown and skipped
    # (and the lift gate would also have refused those samples)
    assert est.stats.get("gyro samples skipped (motor outputs missing)", 0) > 0
    bold = LiveEstimator(VEHICLE, LiveGains(motor_gap_jump=math.inf, lift_gate=math.inf))
    assert min(min(rho) for _, rho, _ in _replay(CLEAN_LOG, bold)) < 0.7


def test_touchdown_is_not_taken_for_a_recovery():
    # the estimate starts mid-descent (ρ3 unknown: one fault event), the vehicle touches down at
    # 77.03 s; the gear's push is no motor's, so ρ3 stays 0.6 and nothing "recovers"
    est = LiveEstimator(VEHICLE)
    series = _replay(LANDING_LOG, est)
    assert [(e.motor, e.kind) for e in est.events] == [(3, "fault")]
    assert all(abs(rho[2] - 0.6) < 0.05 for t, rho, _ in series if t > 75.0)
    assert est.stats["skipped: lift not the motors' (contact?)"] > 10
    assert est.landed  # PX4's land detector, later, freezes it for good
    blind = LiveEstimator(VEHICLE, LiveGains(lift_gate=math.inf))
    _replay(LANDING_LOG, blind)
    assert [e.kind for e in blind.events] == ["fault", "recovered"]  # what the gate prevents


def test_fault_free_part_of_the_fault_log_reports_nothing():
    est = LiveEstimator(VEHICLE)
    _replay(FAULT_LOG, est, keep=lambda m: _stamp(m) < FAULT_T)
    assert est.events == [] and est.n_samples > 200
    rho, _, _ = est.estimate()
    assert all(abs(r - 1.0) < 0.02 for r in rho)


def _stamp(m) -> float:
    if hasattr(m, "time_boot_ms"):
        return m.time_boot_ms * 1e-3
    return getattr(m, "time_usec", 0) * 1e-6


def test_real_px4_log_at_a_third_of_the_rate_and_without_the_imu():
    # every third sample of what was recorded (≈40 Hz, uneven); then no HIGHRES_IMU at all
    # (the lift row from LOCAL_POSITION_NED's velocity, the rates from ATTITUDE_QUATERNION)
    for drop_imu in (False, True):
        rng = random.Random(3)

        def keep(m, drop_imu=drop_imu, rng=rng):
            kind = m.get_type()
            if kind == "HIGHRES_IMU" and drop_imu:
                return False
            return kind not in ("HIGHRES_IMU", "ATTITUDE_QUATERNION", "SERVO_OUTPUT_RAW") or rng.random() < 0.33

        est = LiveEstimator(VEHICLE)
        series = _replay(FAULT_LOG, est, keep=keep)
        assert _settled_after(series, FAULT_T, 2, 0.6, 0.1) <= 2.0, drop_imu
        assert [(e.motor, e.kind) for e in est.events] == [(3, "fault")], drop_imu
        assert all(abs(rho[i] - 1.0) < 0.05 for _, rho, _ in series for i in (0, 1, 3)), drop_imu


def test_requested_streams_are_the_ones_used():
    est = LiveEstimator(VEHICLE, rate_hz=100.0, position_rate_hz=30.0)
    got = dict(est.requested_streams())
    assert got == {mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 100.0, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 100.0,
                   mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 100.0,
                   mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
                   mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0}  # fmt: skip


# --- the published messages -------------------------------------------------------------------


def test_published_messages_decode_with_pymavlink():
    est = LiveEstimator(VEHICLE)
    _replay(FAULT_LOG, est)
    rho, sd, _ = est.estimate()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    first = est.messages(29_000)
    wire = b"".join(m.pack(mav) for m in first)
    back = mavlink.MAVLink(None)
    back.robust_parsing = True
    got = back.parse_buffer(wire)
    assert [m.get_type() for m in got] == ["STATUSTEXT"] + ["NAMED_VALUE_FLOAT"] * 8 + ["DEBUG_FLOAT_ARRAY"]
    text = got[0]
    assert text.severity == mavlink.MAV_SEVERITY_WARNING and text.text.startswith("motor 3 effectiveness 0.6")
    named = {m.name: m.value for m in got[1:9]}
    assert list(named) == ["RHO1", "RHO2", "RHO3", "RHO4", "RHOSD1", "RHOSD2", "RHOSD3", "RHOSD4"]
    assert all(m.time_boot_ms == 29_000 for m in got[1:9])
    f32 = [struct.unpack("<f", struct.pack("<f", v))[0] for v in (*rho, *sd)]
    assert list(named.values()) == f32
    arr = got[9]
    assert arr.name == "RHO_HAT" and arr.array_id == 1 and arr.time_usec == 29_000_000
    assert list(arr.data[:8]) == f32 and not any(arr.data[8:])
    # the event is published once; later calls carry the estimate only
    assert [m.get_type() for m in est.messages(29_100)].count("STATUSTEXT") == 0


# --- synthetic telemetry from the project's plant ---------------------------------------------


class _Hover:
    """A PD/PI hover controller on the truth (the autopilot's role), 250 Hz."""

    def __init__(self, P) -> None:
        self.P = P
        self.Linv = invert4(effectiveness_matrix(P))
        self.i_att = [0.0, 0.0, 0.0]
        self.i_z = 0.0

    def thrusts(self, x, p_d, dt: float) -> list[float]:
        P = self.P
        p, v, q, w = x[0:3], x[3:6], tuple(x[6:10]), x[10:13]
        ax = 1.2 * (p_d[0] - p[0]) - 1.8 * v[0]
        ay = 1.2 * (p_d[1] - p[1]) - 1.8 * v[1]
        ez = p_d[2] - p[2]
        self.i_z += ez * dt
        az = 2.0 * ez - 2.5 * v[2] + 0.5 * self.i_z
        phi, theta, psi = frames.quat_to_euler(q)
        e = [-ay / P.g - phi, ax / P.g - theta, 0.0 - psi]  # small angles, heading 0
        for i in range(3):
            self.i_att[i] += e[i] * dt
        J = P.J
        tau = [J[i] * (120.0 * e[i] - 22.0 * w[i] + 60.0 * self.i_att[i]) for i in range(3)]
        u = P.m * (P.g + az) / max(math.cos(phi) * math.cos(theta), 0.5)
        wr = (u, *tau)
        return [sum(self.Linv[i][j] * wr[j] for j in range(4)) for i in range(4)]


def _synthetic_telemetry(fault_at: float | None, duration_s: float = 12.0, seed: int = 1) -> list:
    """PX4-like telemetry of the plant hovering at 5 m under _Hover: commands at 250 Hz,
    SERVO_OUTPUT_RAW ~80 Hz, HIGHRES_IMU ~200 Hz, ATTITUDE_QUATERNION ~100 Hz,
    LOCAL_POSITION_NED ~30 Hz, each with jitter and drops, one 150 ms hole in the IMU
    stream, and delivered with random latency (so reordered)."""
    P = VEHICLE
    rng = random.Random(seed)
    plant = QuadrotorPlant(P)
    hover = P.m * P.g / 4.0
    x0 = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    s = PlantState(x0, [hover] * 4, landed=False)
    ctrl = _Hover(P)
    fs = full_scale_thrust(P)
    next_at = {"imu": 0, "att": 0, "lpn": 0, "servo": 0}
    period = {"imu": 5, "att": 10, "lpn": 33, "servo": 12}
    out = []  # (arrival time ms, seq, message)
    v_hist = [tuple(s.x[3:6])] * 5
    u = [thrust_to_command(hover, fs, P.thrust_curve_k)] * 4
    cmd_t = 0
    for k in range(int(duration_s * 1000)):
        t_ms = k
        if t_ms % 4 == 0:  # the autopilot's control tick: a new command, applied for 4 ms
            f = ctrl.thrusts(s.x, (0.0, 0.0, 5.0), 0.004)
            u = [round(thrust_to_command(fi, fs, P.thrust_curve_k) * 1000) / 1000 for fi in f]  # PX4: 1 µs PWM
            cmd_t = t_ms
        x = s.x
        ned = frames.state_enu_flu_to_ned_frd(tuple(x[0:3]), tuple(x[3:6]), tuple(x[6:10]), tuple(x[10:13]))
        for what in ("imu", "att", "lpn", "servo"):
            if t_ms < next_at[what]:
                continue
            next_at[what] = t_ms + max(1, int(round(period[what] * rng.uniform(0.6, 1.4))))
            if rng.random() < 0.1 or (what == "imu" and 3000 <= t_ms < 3150):
                continue  # dropped
            if what == "imu":
                a = [(x[3 + i] - v_hist[-4][i]) / 0.004 for i in range(3)]  # mean over the last 4 ms
                sf = frames.quat_rotate(frames.quat_conj(tuple(x[6:10])), (a[0], a[1], a[2] + P.g))
                acc = frames.flu_to_frd(sf)
                g = [ned[10 + i] + rng.gauss(0.0, 0.003) for i in range(3)]
                msg = mavlink.MAVLink_highres_imu_message(t_ms * 1000, *(c + rng.gauss(0.0, 0.03) for c in acc), *g,
                                                          0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 25.0, 0x1FFF)  # fmt: skip
            elif what == "att":
                msg = mavlink.MAVLink_attitude_quaternion_message(t_ms, *ned[6:10], *ned[10:13])
            elif what == "lpn":
                msg = mavlink.MAVLink_local_position_ned_message(t_ms, *ned[0:6])
            else:  # the command in force, stamped when it was made, as PX4's actuator_outputs
                pwm = [int(round(1000 + 1000 * c)) for c in u]
                msg = mavlink.MAVLink_servo_output_raw_message(cmd_t * 1000, 0, *pwm, 900, 900, 900, 900)
            out.append((t_ms + rng.uniform(0.0, 6.0), len(out), msg))
        rho = (1.0, 1.0, 0.6, 1.0) if fault_at is not None and t_ms >= fault_at * 1000 else (1.0, 1.0, 1.0, 1.0)
        s = plant.step(s, [command_to_thrust(c, fs, P.thrust_curve_k) for c in u], 0.001, rho)
        v_hist = v_hist[1:] + [tuple(s.x[3:6])]
    out.sort()
    return [m for _, _, m in out]


@pytest.fixture(scope="module")
def synthetic():
    return {"fault": _synthetic_telemetry(6.0), "clean": _synthetic_telemetry(None, seed=2)}


def _feed_all(msgs, est, every_s=0.05):
    series, nxt = [], None
    for m in msgs:
        est.feed(m)
        t = est.time
        if nxt is None or t >= nxt:
            rho, sd, _ = est.estimate()
            series.append((t, rho, sd))
            nxt = t + every_s
    return series


def test_synthetic_uneven_telemetry_finds_the_fault(synthetic):
    est = LiveEstimator(VEHICLE)
    series = _feed_all(synthetic["fault"], est)
    assert _settled_after(series, 6.0, 2, 0.6, 0.1) <= 2.0
    assert _settled_after(series, 6.0, 2, 0.6, 0.05) <= 2.0
    for t, rho, _ in series:
        if t > 1.0:  # after the filters' start
            healthy = [rho[i] for i in (0, 1, 3)] + ([rho[2]] if t < 6.0 else [])
            assert all(abs(r - 1.0) < 0.05 for r in healthy), (t, rho)
    assert [(e.motor, e.kind) for e in est.events] == [(3, "fault")]
    assert 6.0 < est.events[0].t < 8.0
    # the hole in the IMU stream restarted its filters once; reordered samples were sorted, hardly any lost
    assert est.stats.get("gyro samples skipped (gap)") == 1
    assert est.stats.get("gyro samples skipped (late or repeated)", 0) < 0.01 * est.n_samples
    assert "motor outputs out of order" not in est.stats


def test_synthetic_uneven_telemetry_without_fault_reports_nothing(synthetic):
    est = LiveEstimator(VEHICLE)
    series = _feed_all(synthetic["clean"], est)
    assert est.events == []
    assert all(abs(r - 1.0) < 0.05 for t, rho, _ in series if t > 1.0 for r in rho)


def test_duplicates_and_a_reboot_are_counted_not_fatal(synthetic):
    msgs = synthetic["clean"][:4000]
    est = LiveEstimator(VEHICLE, LiveGains())
    for m in msgs[:2000]:
        est.feed(m)
        est.feed(m)  # every message twice (a repeating link)
    assert est.stats.get("gyro samples skipped (late or repeated)", 0) > 100
    n = est.n_samples
    for m in msgs[:2000]:  # the autopilot restarted: its clock from zero again
        est.feed(m)
    assert est.stats.get("time went back: streams restarted") == 1
    assert est.n_samples > n and est.events == []
    est.feed(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))  # not telemetry it uses: ignored
