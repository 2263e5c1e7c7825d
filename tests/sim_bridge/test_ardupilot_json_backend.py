"""sim-bridge's ArduPilot JSON backend: the servo-packet codec, the JSON answer, the motor
map, ArduCopter's parameters from the vehicle, and the lockstep against a scripted servo
sender over real UDP sockets (what ArduCopter's SIM_JSON does on the other end)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port

from companion.autopilot.ardupilot_vehicle import UnflyableVehicle, hover_thrust, vehicle_params, why_not
from quadmodel.frames import euler_to_quat
from quadmodel.schema import load_mission
from quadmodel.vehicle import Rotor
from sim_bridge.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    ArduPilotJsonServer,
    PacketError,
    build_servo_packet,
    classify,
    json_port,
    motor_channels,
    parse_servo_packet,
    pwm_to_command,
    state_answer,
    thrusts_from_pwm,
)

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "missions" / "paper-ardupilot.toml"
IDLE = [1000] * 16


# --- codec -----------------------------------------------------------------------------


def test_servo_packets_round_trip_with_16_and_32_channels() -> None:
    pwm = list(range(1000, 1016))
    raw = build_servo_packet(400, 7, pwm)
    assert len(raw) == 40 and struct.unpack_from("<H", raw)[0] == MAGIC_16
    pkt = parse_servo_packet(raw)
    assert (pkt.frame_rate, pkt.frame_count, pkt.pwm) == (400, 7, tuple(pwm))
    raw32 = build_servo_packet(1200, 2**32 - 1, [1500] * 32)
    assert len(raw32) == 72 and struct.unpack_from("<H", raw32)[0] == MAGIC_32
    assert parse_servo_packet(raw32).frame_count == 2**32 - 1


@pytest.mark.parametrize(
    "raw, reason",
    [
        (b"", "short"),
        (b"\x1a", "short"),
        (struct.pack("<HHI", 12345, 400, 1) + b"\0" * 32, "bad magic"),
        (build_servo_packet(400, 1, IDLE)[:-2], "bad length"),
        (build_servo_packet(400, 1, IDLE) + b"\0\0", "bad length"),
        (struct.pack("<HHI", MAGIC_32, 400, 1) + b"\0" * 32, "bad length"),  # 32-channel magic, 16 channels
    ],
)
def test_what_is_not_a_servo_packet_says_why(raw: bytes, reason: str) -> None:
    with pytest.raises(PacketError) as e:
        parse_servo_packet(raw)
    assert e.value.reason == reason


def test_pwm_maps_to_the_normalized_command_clipped() -> None:
    assert [pwm_to_command(x) for x in (0, 900, 1000, 1250, 1500, 2000, 2200)] == [0.0, 0.0, 0.0, 0.25, 0.5, 1.0, 1.0]


def test_the_answer_is_compact_json_in_ned_frd_with_specific_force() -> None:
    g = 9.81
    line = state_answer(1.25, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (0.5, 0.25, 0.125),
                        (0.0, 0.0, 0.0), g)  # fmt: skip
    text = line.decode()
    assert text.endswith("\n") and text.count("\n") == 1
    assert ": " not in text and ", " not in text  # ArduPilot reads the value right after `"key":`
    d = json.loads(text)
    assert d["timestamp"] == 1.25
    assert d["position"] == [2.0, 1.0, -3.0] and d["velocity"] == [0.2, 0.1, -0.3]  # ENU → NED
    assert d["imu"]["gyro"] == [0.5, -0.25, -0.125]  # FLU → FRD
    assert d["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -g])  # at rest: −g along body z (down)
    # the ENU/FLU identity faces east: yaw +90° in NED, [w, x, y, z]
    assert d["quaternion"] == pytest.approx([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
    assert "attitude" not in d


def test_specific_force_follows_attitude_and_acceleration() -> None:
    g = 9.81
    # rolled +90° about the forward axis (FLU: left wing up → body left points up): the
    # reaction to gravity is along body "up" = FLU +z rotated: FLU y is now world up
    q = euler_to_quat(math.pi / 2, 0.0, 0.0)
    d = json.loads(state_answer(0.0, (0, 0, 0), (0, 0, 0), q, (0, 0, 0), (0.0, 0.0, 0.0), g))
    # FLU (0, g, 0) → FRD (0, −g, 0)
    assert d["imu"]["accel_body"] == pytest.approx([0.0, -g, 0.0], abs=1e-9)
    # level, accelerating up at 2 m/s²: the accelerometer reads −(g + 2) along FRD z
    d = json.loads(state_answer(0.0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0.0, 0.0, 2.0), g))
    assert d["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -(g + 2.0)])
    # level facing east, accelerating east at 1 m/s²: body forward reads +1
    d = json.loads(state_answer(0.0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (1.0, 0.0, 0.0), g))
    assert d["imu"]["accel_body"] == pytest.approx([1.0, 0.0, -g], abs=1e-9)


def test_a_state_that_is_not_finite_is_never_answered() -> None:
    with pytest.raises(ValueError, match="not finite"):
        state_answer(0.0, (math.nan, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 9.81)


def test_frame_counts_are_classified() -> None:
    assert classify(None, 17) == "new"
    assert classify(4, 5) == "new"
    assert classify(5, 5) == "resend"
    assert classify(5, 9) == "jump"
    assert classify(5, 0) == "reset"


# --- motors and parameters -----------------------------------------------------------------


def test_the_paper_rotor_table_is_arducopter_quad_x_channel_for_channel() -> None:
    v = load_mission(MISSION).vehicle
    assert motor_channels(v) == (0, 1, 2, 3)
    pwm = [1000] * 16
    pwm[2] = 1500  # ArduCopter's motor 3 (front-left, CW) …
    f = thrusts_from_pwm(tuple(pwm), motor_channels(v), v)
    assert f == pytest.approx([0.0, 0.0, 0.5 * v.f_max, 0.0])  # … is the mission's motor 3
    assert v.rotors[2].x_frd_m > 0 > v.rotors[2].y_frd_m and v.rotors[2].spin == "cw"


def test_rotors_are_matched_by_bearing_and_spin_not_by_number() -> None:
    v = load_mission(MISSION).vehicle
    r = v.rotors
    shuffled = replace(v, rotors=(r[3], r[0], r[2], r[1]))  # rear-right, front-right, front-left, rear-left
    assert motor_channels(shuffled) == (3, 0, 2, 1)
    flipped = replace(v, rotors=(Rotor(r[0].x_frd_m, r[0].y_frd_m, "cw"),) + r[1:])
    with pytest.raises(ValueError, match="rotor 1 at 45° spinning cw"):
        motor_channels(flipped)
    plus = replace(v, rotors=(Rotor(0.11, 0.0, "cw"), Rotor(-0.11, 0.0, "cw"), Rotor(0.0, 0.11, "ccw"),
                              Rotor(0.0, -0.11, "ccw")))  # fmt: skip
    with pytest.raises(ValueError, match="no ArduCopter quad-X motor"):
        motor_channels(plus)
    with pytest.raises(ValueError, match="3 rotors"):
        motor_channels(replace(v, rotors=r[:3]))


def test_arducopter_parameters_match_the_plant_thrust_chain() -> None:
    v = load_mission(MISSION).vehicle
    p = vehicle_params(v)
    assert (p["FRAME_CLASS"], p["FRAME_TYPE"], p["MOT_PWM_MIN"], p["MOT_PWM_MAX"]) == (1, 1, 1000, 2000)
    assert p["MOT_SPIN_MIN"] == 0.0 and p["MOT_SPIN_MAX"] == 1.0 and p["MOT_SPIN_ARM"] <= p["MOT_SPIN_MIN"]
    assert p["MOT_THST_EXPO"] == v.thrust_curve_k
    assert p["MOT_THST_HOVER"] == pytest.approx(v.m * v.g / (4 * v.f_max), abs=1e-4) == pytest.approx(0.3372, abs=1e-4)
    assert p["MOT_BAT_VOLT_MAX"] == 0.0  # no voltage scaling of a battery-less plant
    # the chain: ArduCopter's thrust fraction T → actuator (expo k, spin 0..1) → PWM → sim-bridge's thrust = T f_max
    k = 0.4
    vk = replace(v, thrust_curve_k=k)
    assert vehicle_params(vk)["MOT_THST_EXPO"] == k
    for T in (0.1, 0.3372, 0.8):
        x = ((k - 1) + math.sqrt((1 - k) ** 2 + 4 * k * T)) / (2 * k)  # AP_Motors' inverse thrust curve
        pwm = int(round(1000 + 1000 * x))
        f = thrusts_from_pwm(tuple([pwm] * 16), (0, 1, 2, 3), vk)
        assert f[0] == pytest.approx(T * vk.f_max, abs=1e-3 * vk.f_max)  # PWM in whole µs


def test_a_vehicle_arducopter_cannot_hover_is_refused_with_the_reason() -> None:
    v = load_mission(MISSION).vehicle
    weak = replace(v, f_max=1.2)  # hover thrust 1.12 of full
    assert hover_thrust(weak) > 1.0
    with pytest.raises(UnflyableVehicle, match=r"hover thrust 1\.124 of full .* MOT_THST_HOVER range"):
        vehicle_params(weak)
    assert "outside" in why_not(replace(v, f_max=30.0))  # 0.045 < 0.125
    assert why_not(v) is None


def test_the_parameter_file_tool_writes_or_refuses_in_one_line(tmp_path: Path, capsys) -> None:
    from companion.autopilot.ardupilot_vehicle import main

    out = tmp_path / "v.parm"
    assert main([str(MISSION), str(out)]) == 0
    lines = dict(line.split() for line in out.read_text().splitlines())
    assert lines["MOT_THST_HOVER"] == "0.3372" and lines["FRAME_TYPE"] == "1"
    assert main([str(ROOT / "configs" / "missions" / "paper.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hover thrust 0.067" in err


# --- lockstep over UDP ------------------------------------------------------------------------


class Sender:
    """A scripted ArduCopter: servo packets out, JSON lines back."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.addr = ("127.0.0.1", port)

    def send(self, count: int, pwm=IDLE, rate: int = 1000) -> None:
        self.sock.sendto(build_servo_packet(rate, count, pwm), self.addr)

    def frame(self, count: int, pwm=IDLE, rate: int = 1000) -> dict:
        self.send(count, pwm, rate)
        return json.loads(self.sock.recv(65536))

    def nothing(self, wait_s: float = 0.2) -> bool:
        self.sock.settimeout(wait_s)
        try:
            self.sock.recv(65536)
            return False
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(5.0)


@pytest.fixture
def served(tmp_path: Path):
    ms = replace(load_mission(MISSION), duration_s=0.5)
    ctl = free_port()
    srv = ArduPilotJsonServer(ms, port=0, control=("127.0.0.1", ctl), peer_timeout_s=5.0, frame_timeout_s=5.0)
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(srv.run(tmp_path / "truth.npz")), daemon=True)
    th.start()
    yield srv, Sender(srv.port), th, out, tmp_path / "truth.npz", ctl
    th.join(10)


def test_lockstep_steps_new_frames_answers_resends_and_counts_the_rest(served) -> None:
    srv, ap, th, out, truth, _ = served
    a = ap.frame(0)
    assert a["timestamp"] == pytest.approx(0.001)
    assert ap.frame(1)["timestamp"] == pytest.approx(0.002)
    again = ap.frame(1)  # ArduPilot resends when no answer came: the same answer, no step
    assert again["timestamp"] == pytest.approx(0.002)
    assert ap.frame(5)["timestamp"] == pytest.approx(0.003)  # a jump: one frame
    assert ap.frame(0)["timestamp"] == pytest.approx(0.004)  # the counter restarted: one frame
    ap.sock.sendto(build_servo_packet(1000, 9, IDLE)[:-3], ap.addr)  # truncated
    ap.sock.sendto(struct.pack("<HHI", 999, 1000, 1) + b"\0" * 32, ap.addr)
    assert ap.nothing()  # bad datagrams are not answered
    stranger = Sender(srv.port)
    stranger.send(1)
    assert stranger.nothing()  # nor is anyone but the peer
    assert ap.frame(1, rate=500)["timestamp"] == pytest.approx(0.006)  # 1/500 s: two physics steps
    # full throttle on all four motors: the vehicle climbs and the accelerometer reads more than g
    count, d = 2, None
    while True:
        ap.send(count, [2000] * 4 + [1000] * 12)
        try:
            d = json.loads(ap.sock.recv(65536))
        except TimeoutError:
            break
        count += 1
        if d["timestamp"] >= 0.5 - 1e-9:
            break
    th.join(10)
    assert not th.is_alive() and out["completed"]
    j = out["json"]
    assert (j["frames"], j["resends"], j["jumps"], j["skipped"], j["resets"]) == (count + 3, 1, 1, 3, 1)
    assert j["bad"] == {"bad magic": 1, "bad length": 1} and j["foreign"] == 1 and j["rate_changes"] == 2
    assert d["velocity"][2] < -1.0 and d["position"][2] < 0.0  # up is −D
    assert d["imu"]["accel_body"][2] < -9.81 - 5.0
    z = np.load(truth)
    meta = json.loads(str(z["meta"]))
    assert meta["json"] == j
    t = z["t"]
    assert len(t) == 500 and np.all(np.diff(t) > 0) and t[0] == 0.0
    assert z["x"][-1, 2] == pytest.approx(-d["position"][2], abs=0.05)  # the truth is what was answered
    assert z["f_act"][-1] == pytest.approx([4.0] * 4, rel=0.01)


def test_the_control_port_sets_the_mission_epoch(served) -> None:
    srv, ap, th, out, _, ctl = served
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ctl}", source_system=250)
    c.mav.command_long_send(1, 200, 31010, 0, 200.0, 0, 0, 0, 0, 0, 0)
    for k in range(500):
        ap.frame(k)
    th.join(10)
    assert out["completed"] and out["mission_epoch_s"] == pytest.approx(0.2)
    ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack is not None and ack.command == 31010 and ack.result == 0


def test_no_servo_packet_ends_the_wait_with_a_reason(tmp_path: Path) -> None:
    ms = load_mission(MISSION)
    srv = ArduPilotJsonServer(ms, port=0, peer_timeout_s=0.2)
    from sim_bridge.server import PeerTimeout

    with pytest.raises(PeerTimeout, match="no ArduPilot servo packet within 0.2 s"):
        srv.run(None)


# the CLI tests bind instance 1's port (UDP 9012): one xdist worker runs them, one after the other
PORT_9012 = pytest.mark.xdist_group("ardupilot_json_udp_9012")


@PORT_9012
def test_the_cli_stops_cleanly_on_sigterm_with_the_truth_written(tmp_path: Path) -> None:
    truth = tmp_path / "t.npz"
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "serve", str(MISSION), "--ardupilot-json",
                             "--instance", "1", "--truth", str(truth)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert "udp 9012" in proc.stdout.readline()  # bound: the port is 9002 + 10·instance
        ap = Sender(json_port(1))
        for k in range(50):
            ap.frame(k)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "stopped by a signal" in out and "50 frames" in out
    z = np.load(truth)
    assert len(z["t"]) == 50 and json.loads(str(z["meta"]))["json"]["frames"] == 50


@PORT_9012
def test_cli_usage_errors_are_one_line(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", str(MISSION), "--ardupilot-json", "--tcp"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--ardupilot-json" in r.stderr
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", str(MISSION), "--ardupilot-json",
                        "--instance", "1", "--peer-timeout", "0.3"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 2 and "no ArduPilot servo packet within 0.3 s" in r.stderr and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 30


def test_speed_holds_the_answers_to_the_wall_clock(tmp_path: Path) -> None:
    ms = replace(load_mission(MISSION), duration_s=0.3)
    srv = ArduPilotJsonServer(ms, port=0, speed=1.5)
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(srv.run(None)), daemon=True)
    th.start()
    ap = Sender(srv.port)
    t0 = time.perf_counter()
    for k in range(300):  # as fast as the answers come
        ap.frame(k)
    wall = time.perf_counter() - t0
    th.join(10)
    assert out["completed"] and out["sim_time_s"] == pytest.approx(0.3)
    assert wall >= 0.3 / 1.5 - 0.005  # never ahead of 1.5 × the wall clock (behind it on a loaded machine)
    assert out["mode"] == "lockstep at most ×1.5"


def test_describe_names_the_arducopter_channels(capsys) -> None:
    from sim_bridge.cli import main

    assert main(["describe", str(MISSION)]) == 0
    assert "motors 1..4 on output channels 1 2 3 4" in capsys.readouterr().out


@PORT_9012
def test_serving_a_vehicle_that_is_not_a_quad_x_is_refused_in_one_line() -> None:
    from conftest import mission_variant

    plus = ('[[vehicle.rotors]]\nx_frd = 0.11\ny_frd = 0.0\nspin = "cw"\n'
            '[[vehicle.rotors]]\nx_frd = -0.11\ny_frd = 0.0\nspin = "cw"\n'
            '[[vehicle.rotors]]\nx_frd = 0.0\ny_frd = 0.11\nspin = "ccw"\n'
            '[[vehicle.rotors]]\nx_frd = 0.0\ny_frd = -0.11\nspin = "ccw"\n\n[start]')  # fmt: skip
    with mission_variant(MISSION, "[start]", plus, "apj_plus") as path:
        r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", str(path), "--ardupilot-json",
                            "--instance", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "rotor 1 at 0° spinning cw: no ArduCopter quad-X motor there" in r.stderr
