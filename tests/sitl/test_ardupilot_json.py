"""A stock ArduCopter SITL (../shared/sitl/ardupilot, or $ARDUPILOT_SITL_DIR) flying the
paper-ardupilot vehicle on sim-bridge's ArduPilot JSON backend: `make sitl` runs it,
`make test` does not. sim-bridge serves instance 1 (UDP 9012), ArduCopter's MAVLink comes
to UDP 14560; the flight is judged on sim-bridge's truth log."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from conftest import free_port  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from companion.autopilot.ardupilot_vehicle import vehicle_params, write_parm  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "missions" / "paper-ardupilot.toml"
INSTANCE = 1
MAVLINK_PORT = 14550 + 10 * INSTANCE
TAKEOFF_M = 2.5
GUIDED, LAND = 4, 9
PREARM_OK = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
SPEEDUP = 100  # ArduPilot paces its clock to this × wall clock: high, so the lockstep runs as fast as it can


def _ardupilot_dir() -> Path | None:
    env = os.environ.get("ARDUPILOT_SITL_DIR")
    for c in [Path(env)] if env else [ROOT.parent / "shared" / "sitl" / "ardupilot"]:
        if (c / "run-arducopter").is_file() and (c / "arducopter").is_file():
            return c
    return None


AP_DIR = _ardupilot_dir()
pytestmark = pytest.mark.skipif(
    AP_DIR is None, reason="no ArduCopter SITL build (run-arducopter, arducopter) in $ARDUPILOT_SITL_DIR or "
    f"{ROOT.parent / 'shared' / 'sitl' / 'ardupilot'}"
)  # fmt: skip


class Copter:
    """What the test needs of ArduCopter's MAVLink: its clock, arming, mode, height, texts."""

    def __init__(self, port: int) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245)
        self.boot_ms = 0
        self.armed = False
        self.mode = -1
        self.prearm_ok = False
        self.rel_alt_m = 0.0
        self.alt_log: list[tuple[float, float]] = []  # (ArduCopter's s, its height above home)
        self.texts: list[tuple[int, str]] = []

    def pump(self, wall_s: float = 0.05) -> None:
        msg = self.m.recv_match(blocking=True, timeout=wall_s)
        while msg is not None:
            t = msg.get_type()
            if hasattr(msg, "time_boot_ms"):
                self.boot_ms = max(self.boot_ms, msg.time_boot_ms)
            if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = msg.custom_mode
            elif t == "SYS_STATUS":
                self.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_OK)
            elif t == "GLOBAL_POSITION_INT":
                self.rel_alt_m = msg.relative_alt * 1e-3
                self.alt_log.append((msg.time_boot_ms * 1e-3, self.rel_alt_m))
            elif t == "STATUSTEXT":
                self.texts.append((self.boot_ms, msg.text))
            msg = self.m.recv_match(blocking=False)

    def wait(self, cond, sim_s: float, what: str, wall_s: float = 300.0) -> None:
        """Until cond(), within sim_s of ArduCopter's clock and wall_s of ours."""
        end_ms, wall_end = self.boot_ms + sim_s * 1e3, time.monotonic() + wall_s
        while not cond():
            if self.boot_ms > end_ms or time.monotonic() > wall_end:
                raise AssertionError(f"{what}: not within {sim_s:g} s (ArduCopter at {self.boot_ms / 1e3:.1f} s); "
                                     f"last texts {[t for _, t in self.texts[-6:]]}")  # fmt: skip
            self.pump()

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.m.target_system, self.m.target_component, cmd, 0, *p)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc), NaN where unreadable."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_arducopter_takes_off_holds_through_a_motor_fault_and_lands_on_the_json_backend(tmp_path: Path) -> None:
    ms = load_mission(MISSION)
    parm = tmp_path / "vehicle.parm"
    write_parm(vehicle_params(ms.vehicle), parm)
    truth = tmp_path / "truth.npz"
    sb_out = (tmp_path / "sim-bridge.out").open("w")
    ctl_port = free_port()
    sb = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "serve", str(MISSION), "--ardupilot-json",
                           "--instance", str(INSTANCE), "--duration", "600", "--peer-timeout", "60",
                           "--control", f"udp:127.0.0.1:{ctl_port}", "--truth-log", str(truth)],
                          stdout=sb_out, stderr=subprocess.STDOUT, cwd=ROOT)  # fmt: skip
    ctl = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ctl_port}", source_system=246)
    (fault,) = ms.faults.windows  # paper-ardupilot: ρ3 = 0.6 from mission t = 15 s
    copter = Copter(MAVLINK_PORT)
    ap_out = (tmp_path / "arducopter.out").open("w")
    wall0 = time.monotonic()
    ap = subprocess.Popen([str(AP_DIR / "run-arducopter"), "JSON", str(INSTANCE), str(tmp_path / "work"),
                           "--defaults", f"{AP_DIR / 'copter.parm'},{parm}", "--speedup", str(SPEEDUP)],
                          stdout=ap_out, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        hb = copter.m.wait_heartbeat(timeout=60)
        assert hb is not None, "no HEARTBEAT from ArduCopter within 60 s"
        copter.m.mav.request_data_stream_send(copter.m.target_system, copter.m.target_component,
                                              mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)  # fmt: skip
        # the height at 50 Hz: the clock comparison below reads it
        copter.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                       mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20_000)  # fmt: skip
        copter.wait(lambda: copter.prearm_ok and copter.boot_ms > 0, 120.0, "pre-arm checks")
        prearm_s = copter.boot_ms / 1e3
        copter.m.set_mode(GUIDED)
        copter.wait(lambda: copter.mode == GUIDED, 5.0, "GUIDED")
        for _ in range(20):  # the EKF may still refuse for a moment (e.g. "need position estimate")
            copter.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            try:
                copter.wait(lambda: copter.armed, 2.0, "arming")
                break
            except AssertionError:
                continue
        assert copter.armed, f"never armed: {[t for _, t in copter.texts[-8:]]}"
        arm_s, arm_wall = copter.boot_ms / 1e3, time.monotonic() - wall0
        copter.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
        copter.wait(lambda: abs(copter.rel_alt_m - TAKEOFF_M) < 0.1, 30.0, f"climb to {TAKEOFF_M} m")
        t_settle = copter.boot_ms / 1e3 + 3.0  # the climb closes in first
        copter.wait(lambda: copter.boot_ms / 1e3 >= t_settle + 10.0, 15.0, "the hold")
        # the fault: mission t = 0 placed on sim-bridge's control port so that it starts 1 s from now
        fault_at = copter.boot_ms / 1e3 + 1.0
        ctl.mav.command_long_send(1, 200, 31010, 0, (fault_at - fault.start_s) * 1e3, 0, 0, 0, 0, 0, 0)
        ack = ctl.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None and ack.result == 0, f"sim-bridge's control port: {ack}"
        copter.wait(lambda: copter.boot_ms / 1e3 >= fault_at + 12.0, 20.0, "the hold under the fault")
        t_hold_end = copter.boot_ms / 1e3
        copter.m.set_mode(LAND)
        copter.wait(lambda: not copter.armed, 60.0, "landing and disarming")
        t_disarmed, wall_flight = copter.boot_ms / 1e3, time.monotonic() - wall0
    finally:
        # ArduCopter first, while sim-bridge still answers (blocked on a silent JSON port it
        # ignores SIGTERM), then sim-bridge, which writes the truth on SIGTERM
        cpu_sb, cpu_ap = _cpu_s(sb.pid), _cpu_s(ap.pid)
        t_stop = time.monotonic()
        _stop(ap)
        ap_stop_wall = time.monotonic() - t_stop
        _stop(sb)
        sb_out.close()
        ap_out.close()
    z = np.load(truth)
    meta = json.loads(str(z["meta"]))
    t, h = z["t"], z["x"][:, 2]
    hold = (t >= t_settle) & (t <= t_settle + 10.0)
    err = np.abs(h[hold] - TAKEOFF_M)
    faulted = np.where(z["rho"][:, 2] < 1.0)[0]
    assert len(faulted), "the fault never started"
    t_fault = t[faulted[0]]
    assert np.all(z["rho"][faulted[0] :, 2] == fault.rho[2]) and np.all(z["rho"][:, [0, 1, 3]] == 1.0)
    onset = (t >= t_fault) & (t < t_fault + 2.0)
    held = (t >= t_fault + 2.0) & (t <= t_fault + 11.0)
    err_onset, err_f = np.abs(h[onset] - TAKEOFF_M), np.abs(h[held] - TAKEOFF_M)
    # ArduCopter's loops made up for the weak rotor on its own channel: motor 3's command (f_act is before ρ)
    # rose to about 1/0.6 of the others'
    f3_share = z["f_act"][held, 2].mean() / z["f_act"][held].mean()
    rtf = meta["sim_time_s"] / meta["wall_time_s"]
    # ArduCopter's clock against sim-bridge's: the first time each says the vehicle is above 1 m
    t_ap_up = next(ta for ta, a in copter.alt_log if a > 1.0)
    offset = t_ap_up - t[np.argmax(h > 1.0)]
    print(f"\nArduCopter on JSON: pre-arm passed at {prearm_s:.1f} s simulated, armed at {arm_s:.1f} s "
          f"({arm_wall:.1f} s wall from start), hold |h − {TAKEOFF_M}| max {err.max():.3f} m "
          f"mean {err.mean():.3f} m over {t_settle:.1f}..{t_settle + 10:.1f} s; ρ3 = {fault.rho[2]:g} from "
          f"{t_fault:.2f} s: max {err_onset.max():.3f} m in the first 2 s, then max {err_f.max():.3f} m mean "
          f"{err_f.mean():.3f} m for 9 s, motor 3 thrust {f3_share:.2f}× the mean, disarmed at {t_disarmed:.1f} s "
          f"({wall_flight:.1f} s wall), lockstep ×{rtf:.2f} ({meta['sim_time_s']:.1f} s in "
          f"{meta['wall_time_s']:.1f} s), ArduCopter's clock − sim-bridge's {offset * 1e3:+.0f} ms, "
          f"ArduCopter stopped in {ap_stop_wall:.1f} s, CPU s: sim-bridge {cpu_sb:.1f}, ArduCopter {cpu_ap:.1f}, "
          f"frames {meta['json']}")  # fmt: skip
    assert abs(offset) < 0.2, f"ArduCopter's clock is {offset:+.3f} s off sim-bridge's: hold window not on the truth"
    assert hold.sum() > 9000, "the truth log does not cover the hold"
    assert t_hold_end - t_settle >= 10.0
    assert err.max() < 0.3, f"height in the hold {h[hold].min():.3f}..{h[hold].max():.3f} m"
    assert abs(t_fault - fault_at) < 0.2, f"fault at {t_fault:.3f} s, asked for {fault_at:.3f} s"
    assert err_f.max() < 0.3, f"height under the fault {h[held].min():.3f}..{h[held].max():.3f} m"
    assert f3_share > 1.2, f"motor 3 commanded {f3_share:.2f}× the mean under ρ3 = {fault.rho[2]:g}"
    down = (t > t_hold_end) & (t <= t_disarmed)
    assert h[down].min() < 0.05, "not on the ground when it disarmed"
    assert not meta["collisions"]
    assert meta["json"]["bad"] == {} and meta["json"]["foreign"] == 0
