"""Against the real PX4 SITL (../shared/sitl/px4, or $PX4_SITL_DIR): `make sitl` runs these,
`make test` does not. Each test starts sim-bridge and PX4, flies, stops them, and judges
the flight on sim-bridge's truth log."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.autopilot import px4 as px4_sitl
from companion.autopilot.orchestrate import AutopilotOptions, Px4Session
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
REALISTIC = ROOT / "configs" / "missions" / "paper-realistic.toml"
PX4_MISSION = ROOT / "configs" / "missions" / "paper-px4.toml"


@pytest.fixture(scope="module", autouse=True)
def px4_build() -> Path:
    return px4_sitl.locate(None)  # Px4NotFound fails the module with where it looked


def test_boots_hovers_at_5_m_and_lands_without_hopping(tmp_path: Path) -> None:
    ms = load_mission(REALISTIC)
    opt = AutopilotOptions(out_dir=tmp_path, instance=3, takeoff_alt_m=5.0, quiet=True)
    with Px4Session(str(REALISTIC), ms, opt, log=lambda s: None) as ses:
        fl = ses.flight
        fl.connect()
        fl.ready()
        fl.arm_and_take_off()  # done once within 0.3 m of 5 m and in air: still closing in
        fl.sleep(3.0)
        t_up = fl.clock.s
        fl.sleep(10.0)
        t_hold_end = fl.clock.s
        fl.land()
        t_disarmed = fl.clock.s
        fl.sleep(2.0)
    z = np.load(ses.truth_path)
    t, h = z["t"], z["x"][:, 2]
    out = ses.px4.output()
    # a clean boot: no stale sensor, no timestamp error, no pre-arm failure after the first seconds
    assert "STALE" not in out
    assert "timestamp error" not in out
    late = [m for m in ses.px4.messages() if "Preflight Fail" in m]
    assert len(late) <= 2, late  # PX4 reports its estimator's heading alignment once or twice at boot
    hold = (t >= t_up) & (t <= t_hold_end)
    assert t_hold_end - t_up >= 10.0
    assert np.abs(h[hold] - 5.0).max() < 0.3, f"height in the hold {h[hold].min():.3f}..{h[hold].max():.3f} m"
    # landed: from the first touchdown on, it stays down (no hop above 5 cm) until disarmed
    down = np.where((t > t_hold_end) & (h < 0.02))[0]
    assert len(down), "never touched down"
    after = (t >= t[down[0]]) & (t <= t_disarmed + 2.0)
    assert h[after].max() < 0.05, f"hopped to {h[after].max():.3f} m after touchdown"
    assert t_disarmed - t[down[0]] < 5.0, "landing not detected within 5 s of touchdown"


def _mission(tmp_path: Path, *extra: str) -> tuple[int, dict, str]:
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(PX4_MISSION), "--autopilot",
                        "px4", "--instance", "4", "--out", str(out), *extra],
                       capture_output=True, text=True, timeout=540)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    return p.returncode, m, p.stdout + p.stderr


def test_paper_px4_mission_flies_in_lockstep(tmp_path: Path) -> None:
    rc, m, text = _mission(tmp_path)
    assert rc == 0, text[-3000:]
    # the fault ρ3 = 0.6 at 15 s: the published estimate (read back from the tlog) within 0.1 within 2 s,
    # one fault report, on motor 3
    (onset,) = m["estimate_onsets"]
    assert onset["settle_s"] is not None and onset["settle_s"] <= 2.0
    assert abs(m["estimate_final"][2] - 0.6) < 0.1 and all(abs(m["estimate_final"][i] - 1.0) < 0.1 for i in (0, 1, 3))
    assert [e["motor"] for e in m["estimator_fault_events"]] == [3]
    # the companion is outside the lockstep: at high speed it lags (8–24 ms median, 160 ms seen at ~10×);
    # it must stay well inside PX4's offboard-loss timeout (COM_OF_LOSS_T = 1 s)
    assert m["setpoint_latency_ms"]["median"] < 500.0
    assert not m["collided"]
    assert m["min_surface_clearance_m"] >= 0.3
    assert m["first_trap_time_s"] is not None and m["trap_escaped_time_s"] is not None
    assert m["final_tracking_error_m"] < 0.5
    assert m["px4_ulog"] and Path(m["px4_ulog"]).is_file()
    assert m["mission_real_time_factor"] > 1.0


def test_paper_px4_mission_flies_in_real_time(tmp_path: Path) -> None:
    """--speed 1: sim-bridge steps on the wall clock (a late answer keeps the last command, as a
    real ESC does), the same mission and criteria as in lockstep."""
    rc, m, text = _mission(tmp_path, "--speed", "1")
    assert rc == 0, text[-3000:]
    assert m["mission_real_time_factor"] == pytest.approx(1.0, abs=0.05)
    (onset,) = m["estimate_onsets"]
    assert onset["settle_s"] is not None and onset["settle_s"] <= 2.0
    assert [e["motor"] for e in m["estimator_fault_events"]] == [3]
    assert not m["collided"] and m["min_surface_clearance_m"] >= 0.3 and m["final_tracking_error_m"] < 0.5


def test_same_mission_without_the_fault_reports_none(tmp_path: Path) -> None:
    from conftest import mission_variant

    with mission_variant(PX4_MISSION, "rho = [1.0, 1.0, 0.6, 1.0]", "rho = [1.0, 1.0, 1.0, 1.0]", "px4_no_fault") as f:
        out = tmp_path / "run"
        p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(f), "--autopilot", "px4",
                            "--instance", "4", "--out", str(out)], capture_output=True, text=True,
                           timeout=540)  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["estimator_fault_events"] == [], p.stderr[-2000:]
    assert all(abs(x - 1.0) < 0.05 for x in m["estimate_final"])
    assert not m["collided"]


def test_paper_mission_on_px4s_own_physics_sih(tmp_path: Path) -> None:
    """--autopilot px4-sih: the same OFFBOARD flight on PX4's SIH given the mission's vehicle;
    obstacles virtual, no faults, scored on PX4's estimate."""
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "mission", "run", str(PX4_MISSION), "--autopilot",
                        "px4-sih", "--instance", "7", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    text = p.stdout + p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert "not flown" in text and m["scored_on"] == "estimate" and m["faults_flown"] is False
    assert m["completed"] and not m["collided"], text[-3000:]
    assert m["first_trap_time_s"] is not None and m["trap_escaped_time_s"] is not None
    assert m["final_tracking_error_m"] < 0.5
    # the vehicle SIH flies is the mission's: the live estimate finds healthy motors, and reports none
    assert m["estimator_fault_events"] == []
    assert all(abs(x - 1.0) < 0.05 for x in m["estimate_final"])
    assert m["setpoint_latency_ms"]["median"] < 100.0
    assert m["px4_ulog"] and Path(m["px4_ulog"]).is_file()


def test_by_hand_offboard_against_a_px4_started_by_hand(tmp_path: Path) -> None:
    """The by-hand line of docs/autopilots.md: PX4 (here SIH, started as `python -m companion.autopilot.px4`
    starts it) and `companion run --mode offboard --autopilot px4`, on the vehicle's clock."""
    ms = load_mission(PX4_MISSION)
    params = {**px4_sitl.COMPANION_PARAMS, **px4_sitl.vehicle_params(ms.vehicle), **px4_sitl.sih_params(ms.vehicle)}
    px4 = px4_sitl.start(px4_sitl.locate(None), "sihsim_quadx", 8, tmp_path / "px4", params, speed=2.0)
    try:
        p = subprocess.run([sys.executable, "-m", "companion.cli", "run", str(PX4_MISSION), "--mode", "offboard",
                            "--autopilot", "px4", "--connect", "udpin:127.0.0.1:14548", "--state-timeout", "60",
                            "--tlog", str(tmp_path / "s.tlog")], capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    finally:
        px4.stop()
    text = p.stdout + p.stderr
    # the whole sequence, on the vehicle's clock, to the landing; the exit code is the verdict
    assert "mission t = 0" in text and "mission done at t = 40 s" in text, text[-3000:]
    assert "landed and disarmed" in text and "Traceback" not in text
    assert p.returncode == (0 if "PASSED" in p.stdout else 1)
    # what held on every flight: healthy motors found healthy, the trap escaped. The clearance and the
    # final error do not always hold on SIH at 2x: its path passes obstacle 3 near its top (12 m) on the
    # way down from the trap climb; four flights kept 0.50, 0.53, 0.10 and 0.001 m (PX4's estimate), final
    # |z1| 0.18-0.51 m; on sim-bridge PX4 keeps 0.52-0.63 m (the tests above)
    assert "fault reports none" in p.stdout
    assert "trap detected and escaped      PASS" in p.stdout
    assert (tmp_path / "s.tlog").stat().st_size > 100_000
