"""The ArduCopter GUIDED client (companion.autopilot.guided) and its by-hand command line against
a scripted ArduCopter stand-in over real UDP (the real ArduCopter flights are in
tests/sitl/test_ardupilot.py, run by `make sitl`), and the pieces that need no autopilot."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port, mission_variant

from companion.autopilot import ardupilot as ap
from companion.autopilot.guided import GUID_OPTIONS_THRUST_AS_THRUST, attitude_thrust, copter_mode_name

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "missions" / "paper-arducopter.toml"
GUIDED, LAND = 4, 9


class ScriptedArduCopter(threading.Thread):
    """ArduCopter as the client meets it, scripted: a 1 Hz heartbeat (autopilot ArduPilot, the
    mode and armed flag), nothing streamed until asked, LOCAL_POSITION_NED and HOME_POSITION
    only after `estimate_after_s`, GUIDED / arm / take-off (climbing 2.5 m/s) / land
    (descending, then disarmed) on command, parameters read and set; a position target puts
    the vehicle there. `legacy`: SET_MESSAGE_INTERVAL unsupported, REQUEST_DATA_STREAM works.
    `refuse`: a command answered MAV_RESULT_FAILED. `land_at_s`: another client's LAND that
    many seconds after the first position target. Its clock runs `speed` × real time (all
    times here are its own)."""

    def __init__(self, port: int, legacy: bool = False, refuse: str | None = None, estimate_after_s: float = 1.0,
                 land_at_s: float | None = None, speed: float = 1.0, climb_mps: float = 2.5) -> None:  # fmt: skip
        super().__init__(daemon=True)
        self.dest = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.legacy, self.refuse, self.estimate_after_s, self.land_at_s = legacy, refuse, estimate_after_s, land_at_s
        self.speed, self.climb_mps = speed, climb_mps
        self.mode, self.armed, self.streams = 0, False, False
        self.p = [0.0, 0.0, 0.0]  # NED
        self.climb_to: float | None = None  # take-off height (m) while taking off
        self.takeoff_done_s: float | None = None
        self.height_at_first_target: float | None = None
        self.first_target_s: float | None = None
        self.params = {"GUID_OPTIONS": 0.0, "MOT_THST_HOVER": 0.39}
        self.log: list[tuple[float, str, object]] = []
        self.stop = threading.Event()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def ack(self, cmd: int, result: int = mavlink.MAV_RESULT_ACCEPTED) -> None:
        self.send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, 1, 191))

    def run(self) -> None:
        t0 = time.monotonic()
        last = next_hb = next_tx = 0.0
        while not self.stop.is_set():
            now = (time.monotonic() - t0) * self.speed
            dt, last = now - last, now
            self._move(now, dt)
            ms = int(now * 1000)
            if now >= next_hb:
                next_hb += 1.0
                armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
                self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                                            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, 3, 3))
            if self.streams and now >= next_tx:
                next_tx += 0.02
                self.send(mavlink.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4))
                if now > self.estimate_after_s:
                    climbing = self.climb_to is not None and self.takeoff_done_s is None and self.armed
                    vz = -self.climb_mps if climbing else 0.0
                    self.send(mavlink.MAVLink_local_position_ned_message(ms, *self.p, 0.0, 0.0, vz))
                    self.send(mavlink.MAVLink_home_position_message(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0))
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                self.log.append((now, msg.get_type(), msg))
                self._answer(now, msg)

    def _move(self, now: float, dt: float) -> None:
        if self.climb_to is not None and self.armed:
            self.p[2] = max(self.p[2] - self.climb_mps * dt, -self.climb_to)
            if self.p[2] <= -self.climb_to and self.takeoff_done_s is None:
                self.takeoff_done_s = now
        if self.mode == LAND and self.armed:
            self.p[2] = min(self.p[2] + 3.0 * dt, 0.0)
            if self.p[2] >= 0.0:
                self.armed = False
        t1 = self.first_target_s
        if self.land_at_s is not None and t1 is not None and now > t1 + self.land_at_s:
            self.mode, self.land_at_s = LAND, None

    def _answer(self, now: float, msg) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            c = msg.command
            if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.streams = self.streams or not self.legacy
                self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED if self.legacy else mavlink.MAV_RESULT_ACCEPTED)
            elif c == mavlink.MAV_CMD_DO_SET_MODE:
                self.mode = int(msg.param2)
                self.ack(c)
            elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.refuse == "arm":
                    self.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL,
                                                                 b"PreArm: Battery 1 below minimum arming voltage"))
                    self.ack(c, mavlink.MAV_RESULT_FAILED)
                else:
                    self.armed = msg.param1 == 1.0
                    self.ack(c)
            elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
                if self.refuse == "takeoff" or not self.armed or self.mode != GUIDED:
                    self.ack(c, mavlink.MAV_RESULT_FAILED)
                else:
                    self.climb_to = msg.param7
                    self.ack(c)
            elif c == mavlink.MAV_CMD_NAV_LAND:
                self.mode = LAND
                self.ack(c)
            else:
                self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
        elif kind == "REQUEST_DATA_STREAM":
            self.streams = True
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if kind == "PARAM_SET":
                self.params[name] = msg.param_value
            if name in self.params:
                self.send(mavlink.MAVLink_param_value_message(name.encode(), self.params[name],
                                                              mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), 0))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self.mode == GUIDED:
            if self.first_target_s is None:
                self.first_target_s, self.height_at_first_target = now, -self.p[2]
            self.climb_to = None
            self.p = [msg.x, msg.y, msg.z]
        elif kind == "SET_ATTITUDE_TARGET":
            self.first_target_s = self.first_target_s or now
            self.climb_to = None


def by_hand(port: int, tmp_path: Path, mission: Path, *extra: str, duration: float = 2.0):
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", str(mission), "--mode", "offboard", "--autopilot", "ardupilot",
         "--connect", f"udpin:127.0.0.1:{port}", "--duration", str(duration), "--tlog", str(tmp_path / "g.tlog"),
         *extra], capture_output=True, text=True, timeout=90)  # fmt: skip


def fly_against(tmp_path: Path, *extra: str, mission: Path = MISSION, **script) -> tuple[subprocess.CompletedProcess,
                                                                                         ScriptedArduCopter]:
    port = free_port()
    ac = ScriptedArduCopter(port, **script)
    ac.start()
    try:
        r = by_hand(port, tmp_path, mission, *extra)
    finally:
        ac.stop.set()
        ac.join()
    return r, ac


def _short_mission():
    """The mission with criteria a 2 s flight can meet (completed, no collision)."""
    return mission_variant(MISSION, "trap_escaped = true\nfinal_tracking_error_m = 1.0",
                           "trap_escaped = false\nfinal_tracking_error_m = 100.0", "guided_short")  # fmt: skip


def _commands(ac: ScriptedArduCopter) -> list[tuple[float, int, object]]:
    return [(t, m.command, m) for t, k, m in ac.log if k == "COMMAND_LONG"]


def test_guided_sequence_waits_for_the_estimate_and_the_take_off(tmp_path: Path) -> None:
    with _short_mission() as f:
        r, ac = fly_against(tmp_path, mission=f, estimate_after_s=1.5)
    assert r.returncode == 0, r.stderr[-3000:]
    cmds = _commands(ac)
    intervals = [m for _, c, m in cmds if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert {int(m.param1) for m in intervals} >= {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                 mavlink.MAVLINK_MSG_ID_HOME_POSITION}  # fmt: skip
    flow = [c for _, c, _ in cmds if c in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                           mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND)]  # fmt: skip
    assert flow == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF,
                    mavlink.MAV_CMD_NAV_LAND]  # fmt: skip
    t_mode = next(t for t, c, _ in cmds if c == mavlink.MAV_CMD_DO_SET_MODE)
    assert t_mode > 1.5  # not before the position estimate
    takeoff = next(m for _, c, m in cmds if c == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == 2.5
    sps = [t for t, k, _ in ac.log if k == "SET_POSITION_TARGET_LOCAL_NED"]
    # no position target until the take-off has finished: the height reached (within 0.1 m), the climb stopped
    assert sps and ac.takeoff_done_s is not None and sps[0] >= ac.takeoff_done_s, (sps[:1], ac.takeoff_done_s)
    assert ac.height_at_first_target == pytest.approx(2.5)
    assert len([t for t in sps if t > sps[0] + 1.0]) >= 20  # streamed through the mission
    assert "PASSED" in r.stdout and "waiting for a position estimate" in r.stderr


def test_legacy_firmware_gets_request_data_stream(tmp_path: Path) -> None:
    with _short_mission() as f:
        r, ac = fly_against(tmp_path, mission=f, legacy=True)
    assert r.returncode == 0, r.stderr[-3000:]
    groups = {m.req_stream_id for _, k, m in ac.log if k == "REQUEST_DATA_STREAM" and m.start_stop == 1}
    assert mavlink.MAV_DATA_STREAM_POSITION in groups
    assert "REQUEST_DATA_STREAM" in r.stderr


def test_mode_changed_mid_mission_exits_1_naming_it(tmp_path: Path) -> None:
    r, _ = fly_against(tmp_path, land_at_s=0.5)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("companion: error: the autopilot left GUIDED for LAND during the mission at vehicle time ")
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(("refuse", "want"), [
    ("takeoff", "companion: error: take-off to 2.5 m refused by the autopilot (MAV_RESULT_FAILED)"),
    ("arm", "companion: error: arm refused by the autopilot (MAV_RESULT_FAILED)"),
])  # fmt: skip
def test_refused_command_exits_1_naming_it(tmp_path: Path, refuse: str, want: str) -> None:
    r, _ = fly_against(tmp_path, refuse=refuse, speed=6.0)  # the arm is retried for 30 s of its time
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(want), last
    if refuse == "arm":  # retried for 30 s of vehicle time, then ArduPilot's reason
        assert last.endswith("ArduPilot says: PreArm: Battery 1 below minimum arming voltage"), last


def test_take_off_without_progress_exits_1_naming_it(tmp_path: Path) -> None:
    r, ac = fly_against(tmp_path, climb_mps=0.005, speed=3.0)  # 4 cm in 8 s of its time: no progress
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("companion: error: no take-off progress: 0.0"), last
    assert "of 2.5 m after " in last and "nothing gained for 8 s" in last
    assert not any(k == "SET_POSITION_TARGET_LOCAL_NED" for _, k, _ in ac.log)


def test_attitude_setpoints_set_thrust_as_thrust_first(tmp_path: Path) -> None:
    with _short_mission() as f:
        r, ac = fly_against(tmp_path, "--setpoint", "attitude", mission=f)
    assert r.returncode == 0, r.stderr[-3000:]
    sets = [(t, m) for t, k, m in ac.log if k == "PARAM_SET"]
    ats = [(t, m) for t, k, m in ac.log if k == "SET_ATTITUDE_TARGET"]
    assert sets and ats
    assert int(sets[0][1].param_value) & GUID_OPTIONS_THRUST_AS_THRUST
    assert sets[0][0] < ats[0][0]
    assert not any(k == "SET_POSITION_TARGET_LOCAL_NED" for _, k, _ in ac.log)
    for _, m in ats:
        assert m.type_mask & 0b111 == 0b111 and abs(sum(c * c for c in m.q) - 1.0) < 1e-5
        assert 0.0 <= m.thrust <= 1.0
    # climbing from 2.5 m toward the 9 m target: more than the hover thrust (0.39) at first
    assert ats[0][1].thrust > 0.39


def test_no_heartbeat_is_a_bounded_wait(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "companion.cli", "run", str(MISSION), "--mode", "offboard",
                        "--autopilot", "ardupilot", "--connect", f"udpin:127.0.0.1:{free_port()}", "--state-timeout",
                        "1", "--tlog", str(tmp_path / "x.tlog")], capture_output=True, text=True,
                       timeout=30)  # fmt: skip
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == "companion: error: no autopilot heartbeat within 1 s"


def test_attitude_thrust_is_the_hover_throttle_scaled_by_the_demand() -> None:
    m, g = 0.55, 9.81
    assert attitude_thrust(m * g, 0.0, 0.0, m, g, 0.39) == pytest.approx(0.39)
    # tilted: ArduCopter adds the angle boost itself, so the vertical share is what is sent
    assert attitude_thrust(m * g / math.cos(0.3), 0.3, 0.0, m, g, 0.39) == pytest.approx(0.39)
    assert attitude_thrust(2.0 * m * g, 0.0, 0.0, m, g, 0.39) == pytest.approx(0.78)
    assert attitude_thrust(10.0 * m * g, 0.0, 0.0, m, g, 0.39) == 1.0
    assert attitude_thrust(-1.0, 0.0, 0.0, m, g, 0.39) == 0.0
    assert copter_mode_name(4) == "GUIDED" and copter_mode_name(9) == "LAND" and copter_mode_name(99) == "mode 99"


def test_locate_and_start_run_arducopter(tmp_path: Path) -> None:
    with pytest.raises(ap.ArduPilotNotFound, match=str(tmp_path)):
        ap.locate(str(tmp_path))
    src = tmp_path / "sitl"
    src.mkdir()
    (src / "arducopter").write_text("")
    (src / "copter.parm").write_text("")
    args = tmp_path / "args.txt"
    script = src / "run-arducopter"
    script.write_text(f'#!/bin/sh\necho "$@" > {args}\nexec sleep 60\n')
    script.chmod(0o755)
    assert ap.locate(str(src)) == src.resolve()
    proc = ap.start(src, "+", 2, tmp_path / "work", {"BATT_ARM_VOLT": 14.0}, speedup=5.0, extra=("--serial1", "x"))
    try:
        deadline = time.monotonic() + 10.0
        while not args.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        words = args.read_text().split()
    finally:
        rc = proc.stop()
    assert rc is not None and proc.proc.poll() is not None  # stopped
    work = (tmp_path / "work").resolve()
    assert words[:3] == ["+", "2", str(work)]
    assert words[3:5] == ["--defaults", f"{src.resolve() / 'copter.parm'},{work / 'companion.parm'}"]
    assert words[5:] == ["--speedup", "5", "--serial1", "x"]
    assert (work / "companion.parm").read_text() == "BATT_ARM_VOLT 14\n"
    assert ap.mavlink_port(2) == 14570 and ap.json_port(2) == 9022


@pytest.mark.parametrize(("extra", "want"), [
    (["--ardupilot", "/nonexistent"], "no ArduCopter SITL build (run-arducopter and arducopter) in /nonexistent"),
    (["--param", "BATT_ARM_VOLT"], "--param 'BATT_ARM_VOLT': expected NAME=VALUE with a number"),
    (["--param", "X=high"], "--param 'X=high': expected NAME=VALUE with a number"),
])  # fmt: skip
def test_mission_run_ardupilot_sitl_usage_errors_exit_2(extra: list[str], want: str) -> None:
    r = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSION), "--autopilot",
                        "ardupilot-sitl", "--instance", "2", *extra], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith(f"companion: error: {want}"), r.stderr
    assert "Traceback" not in r.stderr


def test_ardupilot_options_are_refused_for_px4() -> None:
    r = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSION), "--autopilot", "px4",
                        "--setpoint", "attitude"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2
    want = "companion: error: --setpoint is for --autopilot ardupilot-sitl or ardupilot"
    assert r.stderr.strip().splitlines()[-1] == want


def test_mission_run_with_the_instance_port_in_use_exits_2_before_starting_anything(tmp_path: Path) -> None:
    src = tmp_path / "sitl"
    src.mkdir()
    for f in ("arducopter", "run-arducopter"):
        (src / f).write_text("#!/bin/sh\nexit 1\n")
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", ap.mavlink_port(9)))
    try:
        r = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSION), "--autopilot",
                            "ardupilot-sitl", "--instance", "9", "--ardupilot", str(src), "--out",
                            str(tmp_path / "run")], capture_output=True, text=True, timeout=60)  # fmt: skip
    finally:
        busy.close()
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("companion: error: udp 127.0.0.1:14640 (ArduCopter instance 9's MAVLink): "), last
    assert not (tmp_path / "run" / "arducopter-work" / "arducopter.out").exists()  # nothing was started
