"""The autopilot orchestration's pure parts and its start-up protocol, without a real
autopilot (the real PX4 flights are in tests/sitl, run by `make sitl`)."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port

from companion.autopilot import px4 as px4_sitl
from companion.autopilot.flight import px4_mode_name
from companion.autopilot.orchestrate import CannotFly, check_vehicle
from quadmodel.faults import DisturbanceSchedule, DisturbanceWindow, FaultSchedule, FaultWindow, shifted
from quadmodel.schema import load_mission
from quadmodel.vehicle import effectiveness_matrix

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "configs" / "missions"


def test_runtime_tree_turns_flattened_links_back_into_links(tmp_path: Path) -> None:
    src = tmp_path / "px4"
    (src / "bin").mkdir(parents=True)
    (src / "etc" / "init.d-posix").mkdir(parents=True)
    (src / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n")
    (src / "bin" / "px4").write_bytes(b"\x7fELF" + b"\0" * 100)
    (src / "bin" / "px4-param").write_text("px4")  # a link that a copy flattened
    (src / "bin" / "px4-alias.sh").write_text("#!/bin/sh\n" + "alias x=y\n" * 10)
    assert px4_sitl.locate(str(src)) == src.resolve()
    rt = px4_sitl.runtime_tree(src, tmp_path / "rt")
    assert (rt / "bin" / "px4-param").is_symlink() and os.readlink(rt / "bin" / "px4-param") == "px4"
    assert not (rt / "bin" / "px4-alias.sh").is_symlink()
    assert (rt / "etc" / "init.d-posix" / "rcS").is_file()


def test_locate_names_where_it_looked(tmp_path: Path) -> None:
    with pytest.raises(px4_sitl.Px4NotFound, match=str(tmp_path)):
        px4_sitl.locate(str(tmp_path))


def test_vehicle_params_follow_the_mission_rotors() -> None:
    ms = load_mission(MISSIONS / "paper-px4.toml")
    p = px4_sitl.vehicle_params(ms.vehicle)
    L = effectiveness_matrix(ms.vehicle)
    for i, r in enumerate(ms.vehicle.rotors):
        assert (p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"]) == (r.x_frd_m, r.y_frd_m)
        # PX4's KM > 0 is a CCW rotor, whose drag torque yaws the body the other way (L's yaw row)
        assert math.copysign(1.0, p[f"CA_ROTOR{i}_KM"]) == -math.copysign(1.0, L[3][i])
    # hover: four motors at the hover command carry the weight (linear curve, 4 N each)
    assert p["MPC_THR_HOVER"] == pytest.approx(0.55 * 9.81 / 4 / 4.0, abs=1e-4)


def test_vehicles_px4_cannot_fly_are_refused_with_the_reason() -> None:
    with pytest.raises(CannotFly, match="f_max = inf"):
        check_vehicle(load_mission(MISSIONS / "paper.toml"))
    check_vehicle(load_mission(MISSIONS / "paper-px4.toml"))


def test_paper_toml_under_px4_is_one_line_and_exit_2(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSIONS / "paper.toml"),
                        "--autopilot", "px4", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if "fast path" not in ln]
    assert len(lines) == 1 and "f_max = inf" in lines[0], p.stderr


def test_no_px4_build_is_exit_2(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSIONS / "paper-px4.toml"),
                        "--autopilot", "px4", "--px4", str(tmp_path / "none"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if "fast path" not in ln]
    assert len(lines) == 1 and "no PX4 SITL build" in lines[0], p.stderr


def test_mode_names() -> None:
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name((4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert px4_mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"


def test_shifted_schedules_meet_the_vehicle_at_the_same_mission_time() -> None:
    f = FaultSchedule((FaultWindow(15.0, 20.0, (1.0, 1.0, 0.6, 1.0)),))
    d = DisturbanceSchedule((DisturbanceWindow("force", 5.0, 20.0, (1.0, 0.0, 0.0), 2.0, 0.3),))
    e = 12.345
    fs, ds = shifted(f, d, e)
    for t in (0.0, 14.99, 15.0, 17.0, 19.999, 20.0, 30.0):
        assert fs.rho(t + e) == f.rho(t)
    for t in (4.0, 6.0, 10.5, 19.0):
        assert ds.at(t + e).force[0] == pytest.approx(d.at(t).force[0], abs=1e-12)


def _fake_px4_session(port: int, answer_after_us: int, control: int | None = None, epoch_ms: float = 0.0):
    """A PX4-like flight stack: heartbeat first, no answer until its clock (the sensor
    stamps) has passed answer_after_us, then one HIL_ACTUATOR_CONTROLS per batch."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    sock.sendall(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0,
                                                   3).pack(mav))  # fmt: skip
    stamps: list[int] = []
    sent_epoch = False
    while True:
        try:
            data = sock.recv(65536)
        except ConnectionResetError:  # sim-bridge closed with our last answer unread
            break
        if not data:
            break
        for msg in mav.parse_buffer(data) or []:
            if msg.get_type() != "HIL_SENSOR":
                continue
            stamps.append(msg.time_usec)
            if control is not None and not sent_epoch and msg.time_usec >= 500_000:
                cs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                cs.sendto(mavlink.MAVLink_command_long_message(1, 200, 31010, 0, epoch_ms, 0, 0, 0, 0, 0, 0)
                          .pack(mav), ("127.0.0.1", control))  # fmt: skip
                cs.close()
                sent_epoch = True
            if msg.time_usec >= answer_after_us:
                sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                    msg.time_usec, [0.0] * 16, 0, 1).pack(mav))  # fmt: skip
    sock.close()
    return stamps


def test_sim_bridge_free_runs_until_px4_answers_then_locks_step(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    control = free_port()
    truth = tmp_path / "t.npz"
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "serve", str(MISSIONS / "paper-px4.toml"),
                             "--tcp", "--instance", str(port - 4560), "--duration", "2", "--no-gcs", "--truth-log",
                             str(truth), "--control", f"udp:127.0.0.1:{control}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert f"lockstep on tcp {port}" in proc.stdout.readline()
        stamps = _fake_px4_session(port, 160_000, control, epoch_ms=1000.0)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    # never the same stamp twice (PX4 rejects a repeated timestamp), strictly increasing, 4 ms apart
    assert all(b - a == 4000 for a, b in zip(stamps, stamps[1:])), stamps[:50]
    assert stamps[0] == 0 and stamps[-1] == 2_000_000
    import json

    import numpy as np

    z = np.load(truth)
    meta = json.loads(str(z["meta"]))
    assert meta["free_run_intervals"] == 40  # 0.16 s unanswered at 250 Hz
    assert meta["mission_epoch_s"] == 1.0
    # ρ follows the mission clock from the epoch: motor 3 at 0.6 from mission t = 15 s, i.e. never in 2 s
    assert (z["rho"] == 1.0).all()


def test_offboard_planner_bounds_the_force_by_the_estimated_lift_and_records_each_step() -> None:
    from companion.autopilot.flight import FlightRecord, OffboardPlanner
    from quadmodel.state import VehicleState

    ms = load_mission(MISSIONS / "paper-px4.toml")
    s = VehicleState(0.0, (0.0, 0.0, 2.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    fed, nominal = OffboardPlanner(ms, FlightRecord()), OffboardPlanner(ms, FlightRecord(), uses_estimate=False)
    rho = [1.0, 1.0, 0.6, 1.0]
    for k in range(3):
        a = fed.step(0.02 * k, s, rho, [0.01] * 4)
        b = nominal.step(0.02 * k, s, rho, [0.01] * 4)
    # the balanced lift (zero torque) the motors have left, as direct mode bounds it: the weak motor sets it;
    # 0.8 of it is the reference's share (the autopilot's controller keeps the rest for tracking)
    assert fed.f_total_max == pytest.approx(0.8 * 4 * 0.6 * 4.0) and nominal.f_total_max == pytest.approx(0.8 * 16.0)
    assert len(fed.rec.t) == 3 and fed.rec.rho_hat[-1] == rho and fed.rec.f_total_max[-1] == fed.f_total_max
    # … and it bounds the braking and the speeds the reference may ask, not only the force
    g, g0 = fed.ref.gains, nominal.ref.gains
    assert g.approach_brake_mps2 < g0.approach_brake_mps2 and g.v_xy_max_mps < g0.v_xy_max_mps
    assert g.v_down_max_mps < g0.v_down_max_mps and fed.margin.lateral_ratio < 1.0 == nominal.margin.lateral_ratio
    # from a hover at 2.5 m the reference climbs to the target height: up is negative z in NED
    assert a[1][2] < 0.0 and b[1][2] < 0.0


def test_sih_params_make_px4s_own_physics_the_missions_vehicle() -> None:
    ms = load_mission(MISSIONS / "paper-px4.toml")
    P = ms.vehicle
    sih = px4_sitl.sih_params(P)
    assert sih["SIH_MASS"] == P.m and sih["SIH_T_MAX"] == P.f_max and sih["SIH_Q_MAX"] == pytest.approx(P.c * P.f_max)
    a = P.l * math.sqrt(0.5)  # PX4's X: the arm on each axis
    assert sih["SIH_L_ROLL"] == pytest.approx(a) and sih["SIH_L_PITCH"] == pytest.approx(a)
    assert sih["SIH_T_TAU"] == P.motor_tau and sih["SIH_KDW"] == 0.0
    # what SIH cannot simulate is refused with the reason
    from dataclasses import replace

    with pytest.raises(px4_sitl.SihCannotFly, match="linear"):
        px4_sitl.sih_params(replace(P, thrust_curve_k=0.3))
    with pytest.raises(px4_sitl.SihCannotFly, match="f_max"):
        px4_sitl.sih_params(replace(P, f_max=math.inf))
    with pytest.raises(px4_sitl.SihCannotFly, match="quadrotor X"):
        px4_sitl.sih_params(replace(P, rotors=P.rotors[1:] + P.rotors[:1]))



def test_rate_gains_give_the_missions_vehicle_the_loop_the_airframe_was_tuned_on() -> None:
    from dataclasses import replace

    P = load_mission(MISSIONS / "paper-px4.toml").vehicle
    # SIH's own default vehicle is what sihsim_quadx is tuned on: its gains stay at 1
    sih_default = replace(P, f_max=5.0, l=0.2 * math.sqrt(2.0), c=0.1 / 5.0, Jx=0.025, Jy=0.025, Jz=0.03)
    rotors = tuple(replace(r, x_frd_m=math.copysign(0.2, r.x_frd_m), y_frd_m=math.copysign(0.2, r.y_frd_m))
                   for r in P.rotors)  # fmt: skip
    sih_default = replace(sih_default, rotors=rotors)
    k0 = px4_sitl.rate_gain_params(sih_default, px4_sitl.SIH_DEFAULT_TUNING)
    assert k0 == {"MC_ROLLRATE_K": 1.0, "MC_PITCHRATE_K": 1.0, "MC_YAWRATE_K": 1.0}
    # the paper's quadrotor: 4 N·0.078 m on 1.9e-3 kg·m² is ≈4× the roll authority, its yaw ≈6×
    k = px4_sitl.sih_params(P)
    own = 4 * 4.0 * P.l * math.sqrt(0.5) / (math.sqrt(2) * P.Jx)
    assert k["MC_ROLLRATE_K"] == pytest.approx(113.14 / own, rel=1e-3)
    assert 0.2 < k["MC_ROLLRATE_K"] == k["MC_PITCHRATE_K"] < 0.3 and 0.1 < k["MC_YAWRATE_K"] < 0.2
    # half the inertia: half the gain
    k2 = px4_sitl.rate_gain_params(replace(P, Jx=P.Jx / 2, Jy=P.Jy / 2), px4_sitl.SIH_DEFAULT_TUNING)
    assert k2["MC_ROLLRATE_K"] == pytest.approx(k["MC_ROLLRATE_K"] / 2, rel=1e-3)

def test_sih_scores_the_estimate_against_virtual_obstacles_and_flies_no_faults() -> None:
    from companion.autopilot.flight import FlightRecord
    from companion.autopilot.orchestrate import evaluate_autopilot
    from companion.autopilot.sih import estimate_path_metrics, sih_mission

    ms = load_mission(MISSIONS / "paper-px4.toml")
    flown = sih_mission(ms)
    assert ms.faults.windows and not flown.faults.windows and not flown.disturbances.windows
    rec = FlightRecord()
    ob = ms.obstacles[0]
    # a straight pass through obstacle 1's collision cylinder, at 2 m
    for k in range(101):
        rec.t.append(0.4 * k)
        rec.p.append((ob.x - 5.0 + 0.1 * k, ob.y, 2.0))
        rec.trapped.append(False)
    m = estimate_path_metrics(flown, rec)
    assert m["collided"] and m["collisions"][0]["obstacle"] == 1
    assert m["min_clearance_per_obstacle_m"][0] == pytest.approx(0.0, abs=1e-9)
    m.update({"scored_on": "estimate", "faults_flown": False, "estimate_onsets": [], "estimator_fault_events": []})
    checks = {name: ok for name, ok, _ in evaluate_autopilot(m, ms)}
    assert checks["no collision (estimate)"] is False
    assert checks["one fault report per faulted motor, none otherwise"] is True  # none flown, none reported


def test_lift_margin_scales_the_limits_by_what_the_motors_have_left() -> None:
    from companion.control.lift_margin import margin_limits

    ms = load_mission(MISSIONS / "paper-px4.toml")
    P, C = ms.vehicle, ms.controller
    nominal = margin_limits(P, C.limits, C.apf, 16.0, 16.0)
    assert nominal.lateral_ratio == 1.0 and nominal.vertical_ratio == 1.0
    assert nominal.gains == C.apf and nominal.limits.tilt_max_deg == C.apf.reference_tilt_max_deg
    w, f = P.m * P.g, 0.8 * 9.6  # motor 3 at 0.6: balanced lift 9.6 N, the planner's share of it
    weak = margin_limits(P, C.limits, C.apf, 9.6, 16.0)
    lat = math.sqrt(f * f - w * w) / math.sqrt(12.8**2 - w * w)
    assert weak.lateral_ratio == pytest.approx(lat)
    assert weak.gains.approach_brake_mps2 == pytest.approx(C.apf.approach_brake_mps2 * lat)
    assert weak.gains.v_xy_max_mps == pytest.approx(C.apf.v_xy_max_mps * math.sqrt(lat))  # same stopping distance
    assert weak.vertical_ratio == pytest.approx((f - w) / (12.8 - w))
    # no lift left beyond the weight: no tilt, no lateral braking, no descent speed left to ask for
    gone = margin_limits(P, C.limits, C.apf, w / 0.8, 16.0)
    assert gone.limits.tilt_max_deg == pytest.approx(0.0, abs=1e-6) and gone.lateral_ratio == pytest.approx(0.0)
    assert gone.gains.v_down_max_mps == pytest.approx(0.0)
    # unlimited speeds stay unlimited (no inf · 0), and unbounded motors change nothing
    from dataclasses import replace

    free = margin_limits(P, C.limits, replace(C.apf, v_xy_max_mps=math.inf), w / 0.8, 16.0)
    assert free.gains.v_xy_max_mps == math.inf
    assert margin_limits(replace(P, f_max=math.inf), C.limits, C.apf, math.inf, math.inf).lateral_ratio == 1.0
