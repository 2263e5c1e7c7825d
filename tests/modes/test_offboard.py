"""The offboard command line against scripted stand-ins over real UDP (the real PX4 and
ArduCopter flights are in tests/sitl, run by `make sitl`): PX4's by-hand line flies the
vehicle-clock OFFBOARD client (companion.autopilot.flight) against a scripted PX4 — streams
asked for, a position estimate and a home waited for, arm, take-off waited for, setpoints
streamed before the switch to OFFBOARD, the mission, land, disarm; a refused arm or mode gives
one line and exit code 1; telemetry lost mid-mission stops the setpoints and is said. PX4
with attitude setpoints still flies the older wall-clock client (companion.modes.offboard), checked
against the simple fake below. ArduPilot's line flies the GUIDED client (tests/autopilot/test_guided.py)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"


class FakeAutopilot(threading.Thread):
    """Streams heartbeat and state at 20 Hz to the companion's port; answers commands."""

    def __init__(self, port: int, autopilot: str, refuse: str | None = None) -> None:
        super().__init__(daemon=True)
        self.dest = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.kind = mavlink.MAV_AUTOPILOT_PX4 if autopilot == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.refuse = refuse
        self.log: list[tuple[float, str, object]] = []  # (time, event, message)
        self.stop = threading.Event()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def run(self) -> None:
        t0 = time.monotonic()
        next_tx = 0.0
        while not self.stop.is_set():
            now = time.monotonic() - t0
            if now >= next_tx:
                next_tx += 0.05
                ms = int(now * 1000)
                self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, self.kind, 0, 0, 3, 3))
                self.send(mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
                self.send(mavlink.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                                      [0.0] * 4))  # fmt: skip
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                self.log.append((time.monotonic() - t0, kind, msg))
                if kind == "COMMAND_LONG":
                    what = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "arm", mavlink.MAV_CMD_DO_SET_MODE: "mode"}.get(
                        msg.command, "other"
                    )
                    ok = self.refuse != what
                    result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
                    self.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, 1, 191))


class ScriptedPx4(threading.Thread):
    """PX4 as the OFFBOARD client meets it, scripted, its clock `speed` × real time: a 2 Hz
    heartbeat (autopilot PX4, armed flag, custom mode), state (LOCAL_POSITION_NED,
    ATTITUDE_QUATERNION at 50 Hz, EXTENDED_SYS_STATE, HOME_POSITION) once streams are asked
    for; arm, take-off (climbing 2 m/s to 2.5 m), OFFBOARD, land (then disarmed) on command,
    each acknowledged or refused (`refuse`); a position setpoint puts the vehicle there.
    `silent`: no telemetry at all over that span of its own time after the switch to OFFBOARD (s)."""

    def __init__(self, port: int, refuse: str | None = None, speed: float = 8.0,
                 silent: tuple[float, float] | None = None) -> None:  # fmt: skip
        super().__init__(daemon=True)
        self.dest = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.refuse, self.speed, self.silent = refuse, speed, silent
        self.armed, self.main_mode, self.sub_mode, self.streams = False, 4, 3, False  # AUTO.LOITER
        self.p = [0.0, 0.0, 0.0]  # NED
        self.climbing, self.landing = False, False
        self.offboard_at: float | None = None  # its time of the switch to OFFBOARD
        self.log: list[tuple[float, str, object]] = []  # (its time, type, message)
        self.stop = threading.Event()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def ack(self, cmd: int, ok: bool = True) -> None:
        result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
        self.send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, 1, 191))

    def run(self) -> None:
        t0 = time.monotonic()
        last = next_hb = next_tx = 0.0
        while not self.stop.is_set():
            now = (time.monotonic() - t0) * self.speed
            dt, last = now - last, now
            if self.climbing:
                self.p[2] = max(self.p[2] - 2.0 * dt, -2.5)
            if self.landing:
                self.p[2] = min(self.p[2] + 2.0 * dt, 0.0)
                if self.p[2] >= 0.0:
                    self.armed = self.landing = False
            t6 = self.offboard_at
            quiet = self.silent is not None and t6 is not None and self.silent[0] < now - t6 < self.silent[1]
            if now >= next_hb:
                next_hb += 0.5
                if not quiet:
                    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                                                                        if self.armed else 0)  # fmt: skip
                    custom = (self.main_mode << 16) | (self.sub_mode << 24)
                    self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                                base, custom, 3, 3))  # fmt: skip
            if self.streams and now >= next_tx and not quiet:
                next_tx += 0.02
                ms = int(now * 1000)
                vz = -2.0 if self.climbing and self.p[2] > -2.5 else 0.0
                self.send(mavlink.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4))
                self.send(mavlink.MAVLink_local_position_ned_message(ms, *self.p, 0.0, 0.0, vz))
                in_air = mavlink.MAV_LANDED_STATE_IN_AIR if self.p[2] < -0.1 else mavlink.MAV_LANDED_STATE_ON_GROUND
                self.send(mavlink.MAVLink_extended_sys_state_message(0, in_air))
                self.send(mavlink.MAVLink_home_position_message(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0))
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                self.log.append((now, msg.get_type(), msg))
                self._answer(now, msg)

    def _answer(self, now: float, msg) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and self.main_mode == 6:
            self.p = [msg.x, msg.y, msg.z]
        if kind != "COMMAND_LONG":
            return
        c = msg.command
        if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.streams = True
            self.ack(c)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            ok = self.refuse != "arm"
            self.armed = self.armed or (ok and msg.param1 == 1.0)
            self.ack(c, ok)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            self.climbing = self.armed
            self.main_mode, self.sub_mode = 4, 2  # AUTO.TAKEOFF
            self.ack(c, self.armed)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            ok = self.refuse != "mode"
            if ok:
                self.main_mode, self.sub_mode, self.climbing = int(msg.param2), 0, False
                self.offboard_at = now if self.main_mode == 6 else self.offboard_at
            self.ack(c, ok)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            self.main_mode, self.sub_mode, self.landing = 4, 6, True
            self.ack(c)
        else:
            self.ack(c, False)


PX4_MISSION = ROOT / "configs" / "missions" / "paper-px4.toml"


def run_px4_by_hand(port: int, tmp_path: Path, *extra: str):
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", str(PX4_MISSION), "--mode", "offboard", "--autopilot", "px4",
         "--connect", f"udpin:127.0.0.1:{port}", "--tlog", str(tmp_path / "o.tlog"), "--state-timeout", "30", *extra],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def run_companion(port: int, autopilot: str, tmp_path: Path, duration: float = 3.0, setpoint: str = "position"):
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", str(PAPER), "--mode", "offboard", "--autopilot", autopilot,
         "--connect", f"udpin:127.0.0.1:{port}", "--duration", str(duration), "--tlog", str(tmp_path / "o.tlog"),
         "--setpoint", setpoint],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_px4_offboard_sequence_on_the_vehicles_clock(tmp_path):
    port = free_port()
    ap = ScriptedPx4(port, speed=3.0)
    ap.start()
    try:
        r = run_px4_by_hand(port, tmp_path)
    finally:
        ap.stop.set()
        ap.join()
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    cmds = [(t, m.command) for t, k, m in ap.log if k == "COMMAND_LONG"
            and m.command not in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE)]
    order = [c for _, c in cmds]
    assert order == [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_DO_SET_MODE,
                     mavlink.MAV_CMD_NAV_LAND], order  # fmt: skip
    t_takeoff, t_mode = cmds[1][0], cmds[2][0]
    sps = [(t, m) for t, k, m in ap.log if k == "SET_POSITION_TARGET_LOCAL_NED"]
    assert all(t > t_takeoff for t, _ in sps)  # no setpoint before the take-off was done
    before = [t for t, _ in sps if t < t_mode]
    assert before[-1] - before[0] >= 0.5 and len(before) / (before[-1] - before[0]) >= 20.0  # streamed first
    after = [m for t, m in sps if t > t_mode]
    mission = ap.log[-1][0] - t_mode
    assert mission > 40.0 and len(after) >= 0.8 * 50 * 40  # the whole mission, 50 Hz of vehicle time
    assert min(m.z for m in after) < -9.0  # NED: up to the target's 9 m, and over the trap
    assert "PASSED" in r.stdout and "mission t = 0" in r.stderr


@pytest.mark.parametrize("refuse", ["arm", "mode"])
def test_refused_command_exits_1_with_a_clear_message(tmp_path, refuse):
    port = free_port()
    ap = ScriptedPx4(port, refuse=refuse, speed=20.0)
    ap.start()
    try:
        r = run_px4_by_hand(port, tmp_path)
    finally:
        ap.stop.set()
        ap.join()
    assert r.returncode == 1
    want = "arm refused by the autopilot (MAV_RESULT_DENIED)" if refuse == "arm" else \
        "mode OFFBOARD refused by the autopilot (MAV_RESULT_DENIED)"  # fmt: skip
    assert r.stderr.strip().splitlines()[-1] == f"companion: error: {want}"
    assert "Traceback" not in r.stderr


def test_no_autopilot_is_a_bounded_wait(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", str(PAPER), "--mode", "offboard", "--connect",
         f"udpin:127.0.0.1:{free_port()}", "--state-timeout", "1", "--tlog", str(tmp_path / "x.tlog")],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == "companion: error: no autopilot heartbeat within 1 s"


def test_attitude_setpoint_variant(tmp_path):
    port = free_port()
    ap = FakeAutopilot(port, "px4")
    ap.start()
    try:
        r = run_companion(port, "px4", tmp_path, setpoint="attitude")
    finally:
        ap.stop.set()
        ap.join()
    assert r.returncode == 0, r.stderr
    ats = [(t, m) for t, k, m in ap.log if k == "SET_ATTITUDE_TARGET"]
    assert not any(k == "SET_POSITION_TARGET_LOCAL_NED" for _, k, _ in ap.log)
    times = [t for t, _ in ats]
    assert len(times) / (times[-1] - times[0]) >= 20.0
    ignore_rates = 0b111
    for _, m in ats:
        assert m.type_mask & ignore_rates == ignore_rates
        assert abs(sum(c * c for c in m.q) - 1.0) < 1e-5
        assert 0.0 < m.thrust <= 1.0
    # climbing from 1 m toward 9 m: more than hover thrust (m g / (4 · 20 N) ≈ 0.067) at first
    assert ats[0][1].thrust > 0.067


def test_telemetry_loss_stops_the_setpoint_stream_and_says_so(tmp_path):
    port = free_port()
    ap = ScriptedPx4(port, speed=4.0, silent=(3.0, 7.0))  # 1 s of wall time without telemetry, mid-mission
    ap.start()
    try:
        r = run_px4_by_hand(port, tmp_path, "--duration", "10")
    finally:
        ap.stop.set()
        ap.join()
    assert "Traceback" not in r.stderr
    sps = [t for t, k, _ in ap.log if k == "SET_POSITION_TARGET_LOCAL_NED"]
    gaps = [b - a for a, b in zip(sps, sps[1:])]
    assert max(gaps) > 3.0  # the stream stopped while the vehicle was silent …
    back = ap.offboard_at + 7.5
    assert sum(1 for t in sps if t > back) >= 20  # … and resumed when it came back
    texts = [m.text for _, k, m in ap.log if k == "STATUSTEXT"]
    assert any(t.startswith("failsafe: telemetry lost") for t in texts), texts
    assert any(t.startswith("telemetry back") for t in texts), texts
