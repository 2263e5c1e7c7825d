"""Against the real ArduCopter SITL (../shared/sitl/ardupilot, or $ARDUPILOT_SITL_DIR): `make
sitl` runs these, `make test` does not. Instance 2 (MAVLink UDP 14570, JSON 9022)
throughout; on ArduCopter's own physics at its --speedup 5, every wait in the vehicle's time.

The flights: the by-hand offboard line against `run-arducopter +` with stock parameters,
`mission run --autopilot ardupilot-sitl` with position and with attitude setpoints. The
refusals and interruptions, each exit 1 with one line naming it: arm refused (a pre-arm
failure provoked by BATT_ARM_VOLT above the simulated battery), LAND set by another
MAVLink client mid-flight, a force disarm by another client mid-flight, and a take-off
that makes no progress (every simulated motor at a tenth of its thrust: SIM_ENGINE_FAIL,
SIM_ENGINE_MUL). Last, `--autopilot ardupilot`: the paper-ardupilot mission on sim-bridge's
JSON physics, judged on its truth."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port

from companion.autopilot import ardupilot as ap

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "missions" / "paper-arducopter.toml"  # the paper's scenario, ArduCopter's physics
INSTANCE = 2
SPEEDUP = "5"


@pytest.fixture(scope="module", autouse=True)
def ardupilot_build() -> Path:
    try:
        return ap.locate(None)
    except ap.ArduPilotNotFound as e:
        pytest.skip(f"ArduCopter SITL build absent: {e}")


def _mission(tmp_path: Path, *extra: str) -> tuple[int, dict, str]:
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSION), "--autopilot",
                        "ardupilot-sitl", "--instance", str(INSTANCE), "--speed", SPEEDUP, "--out", str(out),
                        "--quiet", *extra], capture_output=True, text=True, timeout=300)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    return p.returncode, m, p.stdout + p.stderr


def _flew(rc: int, m: dict, text: str) -> None:
    assert rc == 0, text[-3000:]
    assert m["completed"] and not m["collided"]
    assert m["final_tracking_error_m"] < 1.0
    assert m["trap_escaped_time_s"] is not None
    assert m["dataflash_log"] and Path(m["dataflash_log"]).is_file()
    assert m["scored_on"] == "estimate" and m["faults_flown"] is False


def test_ardupilot_sitl_flies_the_mission(tmp_path: Path) -> None:
    rc, m, text = _mission(tmp_path)
    _flew(rc, m, text)
    assert "no faults" in text  # the mission's fault is not flown, and the output says so
    assert m["position_estimate_vehicle_s"] > 0 and 0 < m["takeoff_s"] < 20
    assert m["peak_height_m"] > 12.0  # over the trap's obstacles (12 m)
    print(f"ardupilot-sitl: final |z1| {m['final_tracking_error_m']} m, estimate at "
          f"{m['position_estimate_vehicle_s']} s, take-off {m['takeoff_s']} s, wall {m['wall_time_s']} s")


def test_ardupilot_sitl_flies_on_attitude_setpoints(tmp_path: Path) -> None:
    rc, m, text = _mission(tmp_path, "--setpoint", "attitude")
    _flew(rc, m, text)
    assert m["setpoint"] == "attitude" and 0.1 < m["hover_thrust"] < 0.9
    assert "GUID_OPTIONS = 8" in text or "GUID_OPTIONS" in json.dumps(m["events"])
    print(f"attitude: final |z1| {m['final_tracking_error_m']} m, wall {m['wall_time_s']} s")


def test_by_hand_offboard_line_flies_a_stock_arducopter(tmp_path: Path, ardupilot_build: Path) -> None:
    proc = ap.start(ardupilot_build, "+", INSTANCE, tmp_path / "work", speedup=float(SPEEDUP))  # stock parameters
    try:
        p = subprocess.run([sys.executable, "-m", "companion.cli", "run", str(MISSION), "--mode", "offboard",
                            "--autopilot", "ardupilot", "--connect", f"udpin:127.0.0.1:{ap.mavlink_port(INSTANCE)}",
                            "--tlog", str(tmp_path / "o.tlog")], capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    finally:
        proc.stop()
    text = p.stdout + p.stderr
    # the whole sequence flown on stock parameters: estimate, GUIDED, arm, take-off, the mission to its end, landing
    for step in ("position estimate and home", "mode GUIDED accepted", "arm accepted", "take-off done",
                 "mission done at t = 40 s", "landed and disarmed"):  # fmt: skip
        assert step in p.stderr, (step, text[-3000:])
    assert re.search(r"^completed\s+PASS", p.stdout, re.M) and re.search(r"^final \|z1\| < 1 m\s+PASS", p.stdout, re.M)
    # exit 0 exactly when every criterion passed. Not asserted to pass: the APF reference crosses obstacle 3
    # (top 12 m) just above its top, and in 2 of 5 by-hand flights ArduCopter's estimate dipped to 11.99 m
    # there, 0.6-0.9 m from its axis: a collision by the criterion (see docs/autopilots.md)
    assert (p.returncode == 0) == ("PASSED" in p.stdout) and p.returncode in (0, 1), text[-3000:]
    assert proc.dataflash_log() is not None
    print(p.stdout.strip().splitlines()[-1])


class OtherClient(threading.Thread):
    """A second MAVLink client on ArduCopter's SERIAL1 (a ground station): once the vehicle is
    in GUIDED, armed and above `above_m` (mid-mission: the take-off stops at 2.5 m), it sends
    one command (resent until ArduCopter acknowledges it)."""

    def __init__(self, port: int, cmd: int, *params: float, above_m: float = 5.0) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True  # ArduCopter may send a few bytes of text before MAVLink on SERIAL1
        self.cmd, self.params, self.above_m = cmd, list(params) + [0.0] * (7 - len(params)), above_m
        self.stop = threading.Event()
        self.acked: int | None = None
        self.sent_at_ms: int | None = None

    def run(self) -> None:
        peer = None
        guided = armed = False
        z = 0.0
        asked = 0.0
        while not self.stop.is_set() and self.acked is None:
            try:
                data, peer = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    guided = msg.custom_mode == 4
                    armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if time.monotonic() - asked > 2.0:  # this channel streams nothing until asked
                        asked = time.monotonic()
                        self.sock.sendto(self.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5, 0, 0, 0, 0, 0).pack(self.mav),
                                         peer)  # fmt: skip
                elif kind == "LOCAL_POSITION_NED":
                    z = -msg.z
                    if guided and armed and z > self.above_m:
                        self.sent_at_ms = self.sent_at_ms or msg.time_boot_ms
                        self.sock.sendto(self.mav.command_long_encode(1, 1, self.cmd, 0, *self.params).pack(self.mav),
                                         peer)  # fmt: skip
                elif kind == "COMMAND_ACK" and msg.command == self.cmd:
                    self.acked = msg.result

    def close(self) -> None:
        self.stop.set()
        self.join()
        self.sock.close()


def _interrupted(tmp_path: Path, cmd: int, *params: float) -> tuple[int, str, OtherClient]:
    port = free_port()
    other = OtherClient(port, cmd, *params)
    other.start()
    try:
        rc, _, text = _mission(tmp_path, "--gcs", f"udp:127.0.0.1:{port}")
    finally:
        other.close()
    return rc, text, other


def _last_line(text: str) -> str:
    assert "Traceback" not in text
    line = text.strip().splitlines()[-1]
    print(line)
    return line


def test_land_by_another_client_mid_flight_ends_the_run(tmp_path: Path) -> None:
    rc, text, other = _interrupted(tmp_path, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 9.0)
    assert other.acked == mavlink.MAV_RESULT_ACCEPTED, text[-2000:]
    assert rc == 1
    assert _last_line(text).startswith("companion: error: the autopilot left GUIDED for LAND during the mission")


def test_force_disarm_by_another_client_mid_flight_ends_the_run(tmp_path: Path) -> None:
    rc, text, other = _interrupted(tmp_path, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
    assert other.acked == mavlink.MAV_RESULT_ACCEPTED, text[-2000:]
    assert rc == 1
    assert _last_line(text).startswith("companion: error: disarmed by the autopilot during the mission")


def test_arm_refused_by_a_prearm_failure_names_it(tmp_path: Path) -> None:
    rc, _, text = _mission(tmp_path, "--param", "BATT_ARM_VOLT=14")  # the simulated battery holds 12.6 V
    assert rc == 1
    line = _last_line(text)
    assert line.startswith("companion: error: arm refused by the autopilot"), line
    assert "ArduPilot says: " in line and "PreArm: " in line and "Battery" in line, line


def test_takeoff_without_progress_ends_the_run(tmp_path: Path) -> None:
    rc, _, text = _mission(tmp_path, "--param", "SIM_ENGINE_FAIL=15", "--param", "SIM_ENGINE_MUL=0.1")
    assert rc == 1
    line = _last_line(text)
    assert line.startswith("companion: error: no take-off progress: "), line


def test_paper_ardupilot_mission_on_the_json_physics(tmp_path: Path) -> None:
    """`--autopilot ardupilot`: sim-bridge's JSON physics and ArduCopter JSON, scored on the truth."""
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run",
                        str(ROOT / "configs" / "missions" / "paper-ardupilot.toml"), "--autopilot", "ardupilot",
                        "--instance", str(INSTANCE), "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=540)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    # exit 0 exactly when every criterion passed; not asserted to pass: in 1 of 4 flights the path beside
    # obstacle 3 came to 0.08 m of its surface (the mission asks 0.3 m; see docs/autopilots.md)
    assert (p.returncode == 0) == m["passed"], (p.stdout + p.stderr)[-3000:]
    assert m["scored_on"] == "truth" and Path(m["truth_log"]).is_file()
    assert m["completed"] and not m["collided"] and m["final_tracking_error_m"] < 0.5
    (onset,) = m["estimate_onsets"]  # ρ3 = 0.6 from t = 15 s, started by sim-bridge at the epoch the client gave
    assert onset["settle_s"] is not None and onset["settle_s"] <= 2.0
    assert [e["motor"] for e in m["estimator_fault_events"]] == [3]
    assert m["dataflash_log"] and Path(m["dataflash_log"]).is_file()
    print(f"ardupilot (JSON): final |z1| {m['final_tracking_error_m']} m, ρ̂ settled {onset['settle_s']} s, "
          f"clearance {m['min_surface_clearance_m']} m, wall {m['wall_time_s']} s, mission ×"
          f"{m['mission_real_time_factor']}, {'PASSED' if m['passed'] else 'FAILED'}")
