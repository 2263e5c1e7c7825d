"""A scripted fake PX4 checks the companion's offboard sequence: heartbeat → arm → setpoint
stream ≥ 20 Hz for > 1 s → mode switch → continued stream; a refused arm or mode gives a
clear error and exit code 1. ArduPilot's offboard line flies the GUIDED client, whose
sequence (estimate, GUIDED, arm, take-off waited for, then setpoints) tests/test_guided.py
checks against a scripted ArduCopter."""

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

ROOT = Path(__file__).resolve().parent.parent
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


def run_companion(port: int, autopilot: str, tmp_path: Path, duration: float = 3.0, setpoint: str = "position"):
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "run", str(PAPER), "--mode", "offboard", "--autopilot", autopilot,
         "--connect", f"udpin:127.0.0.1:{port}", "--duration", str(duration), "--tlog", str(tmp_path / "o.tlog"),
         "--setpoint", setpoint],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


@pytest.mark.parametrize(("autopilot", "mode_param"), [("px4", 6.0)])
def test_offboard_sequence(tmp_path, autopilot, mode_param):
    port = free_port()
    ap = FakeAutopilot(port, autopilot)
    ap.start()
    try:
        r = run_companion(port, autopilot, tmp_path)
    finally:
        ap.stop.set()
        ap.join()
    assert r.returncode == 0, r.stderr
    cmds = [(t, m) for t, k, m in ap.log if k == "COMMAND_LONG"]
    sps = [t for t, k, _ in ap.log if k == "SET_POSITION_TARGET_LOCAL_NED"]
    expected = [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE]
    assert [m.command for _, m in cmds] == expected
    t_arm, arm = cmds[0]
    t_mode, mode = cmds[1]
    assert arm.param1 == 1.0
    assert mode.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode.param2 == mode_param
    before = [t for t in sps if t_arm < t < t_mode]
    assert before[-1] - before[0] > 1.0  # streamed for over a second before the switch
    assert len(before) / (before[-1] - before[0]) >= 20.0  # at ≥ 20 Hz
    after = [t for t in sps if t > t_mode]
    assert len(after) >= 20 and (after[-1] - t_mode) > 1.0  # and kept streaming
    assert not any(t < t_arm for t in sps)
    sp = [m for _, k, m in ap.log if k == "SET_POSITION_TARGET_LOCAL_NED"][-1]
    assert sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert sp.type_mask & mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE == 0  # position used
    assert sp.type_mask & mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE == 0  # velocity used
    assert sp.z < -1.0  # NED: climbing toward h_d = 9 m from 1 m


@pytest.mark.parametrize("refuse", ["arm", "mode"])
def test_refused_command_exits_1_with_a_clear_message(tmp_path, refuse):
    port = free_port()
    ap = FakeAutopilot(port, "px4", refuse=refuse)
    ap.start()
    try:
        r = run_companion(port, "px4", tmp_path, duration=2.0)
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


class SilentAutopilot(FakeAutopilot):
    """Goes quiet (no telemetry, no heartbeat) from 2.0 to 3.0 s after it starts."""

    def send(self, msg) -> None:
        if msg.get_type() != "COMMAND_ACK" and 2.0 < time.monotonic() - self.t_start < 3.0:
            return
        super().send(msg)

    def run(self) -> None:
        self.t_start = time.monotonic()
        super().run()


def test_telemetry_loss_stops_the_setpoint_stream_and_says_so(tmp_path):
    port = free_port()
    ap = SilentAutopilot(port, "px4")
    ap.start()
    try:
        r = run_companion(port, "px4", tmp_path, duration=4.5)
    finally:
        ap.stop.set()
        ap.join()
    assert r.returncode == 0, r.stderr
    sps = [t for t, k, _ in ap.log if k == "SET_POSITION_TARGET_LOCAL_NED"]
    gaps = [b - a for a, b in zip(sps, sps[1:])]
    assert max(gaps) > 0.4  # the stream stopped while the vehicle was silent …
    assert sum(1 for t in sps if t > 3.2) >= 10  # … and resumed when it came back
    texts = [m.text for _, k, m in ap.log if k == "STATUSTEXT"]
    assert any(t.startswith("failsafe: telemetry lost") for t in texts)
    assert any(t.startswith("telemetry back") for t in texts)
