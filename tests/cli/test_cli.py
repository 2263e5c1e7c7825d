"""The CLI end to end: exit codes, the JSON keys issue #2 promises, the figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"

REQUIRED_KEYS = {
    "passed", "collided", "min_clearance_m", "first_trap_time_s", "peak_height_m", "final_tracking_error_m",
    "fault_windows", "rho_true_final", "rho_hat_final", "rho_convergence_time_s", "saturation_time_s",
    "sim_time_s", "wall_time_s", "real_time_factor",
}  # fmt: skip


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, cwd=ROOT)


def test_mission_run_passes_writes_json_and_plots(tmp_path):
    js, plots, tlog = tmp_path / "m.json", tmp_path / "figs", tmp_path / "s.tlog"
    r = run("mission", "run", str(PAPER), "--json", str(js), "--plots", str(plots), "--tlog", str(tlog), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASSED" in r.stdout and "final |z1|" in r.stdout
    m = json.loads(js.read_text())
    assert REQUIRED_KEYS <= m.keys()
    assert m["passed"] is True and m["collided"] is False
    assert len(m["rho_true_final"]) == 4 and len(m["rho_hat_final"]) == 4
    for w in m["fault_windows"]:
        assert {"start_s", "end_s", "max_z3_m", "max_z4"} <= w.keys()
    assert m["sim_time_s"] == 40.0 and m["real_time_factor"] > 1.0
    assert m["tlog"] == str(tlog) and tlog.stat().st_size > 1_000_000  # flown over MAVLink by default
    for name in ("errors.png", "path3d.png", "rho.png", "thrusts.png"):
        png = plots / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_a_failing_mission_exits_1(tmp_path):
    js = tmp_path / "t.json"
    r = run("mission", "run", str(PAPER), "--variant", "traditional", "--json", str(js), "--quiet", "--in-process")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAILED" in r.stdout
    m = json.loads(js.read_text())
    assert m["passed"] is False
    failed = [c["check"] for c in m["checks"] if not c["passed"]]
    assert any("final |z1|" in c for c in failed)


def test_compare_prints_the_four_variants_and_the_no_ftc_ratio(tmp_path):
    """compare on its values: each column is that variant's own flight (the figures of an
    in-process run of it), the ratio line is the ratio of the columns, and the verdict
    lines name the criteria each variant failed."""
    from companion.mission.metrics import compute_metrics
    from companion.mission.runner import run_mission
    from quadmodel.schema import load_mission

    js = tmp_path / "c.json"
    r = run("mission", "compare", str(PAPER), "--quiet", "--in-process", "--json", str(js))
    assert r.returncode == 0, r.stderr
    res = json.loads(js.read_text())
    assert list(res) == ["improved", "traditional", "no-ftc", "literal-height"]
    ms = load_mission(PAPER)
    for v in ("improved", "no-ftc"):
        m = compute_metrics(run_mission(ms, v))
        assert res[v]["fault_windows"] == m["fault_windows"] and res[v]["peak_height_m"] == m["peak_height_m"]
    assert res["improved"]["final_tracking_error_m"] < 1e-5 < 20.0 < res["traditional"]["final_tracking_error_m"]
    rows = {line.split("  ")[0]: line.split() for line in r.stdout.splitlines()}
    z3 = rows["max |z3| in fault [30, 35] s (m)"]
    assert [float(x) for x in z3[-4:]] == pytest.approx(
        [res[v]["fault_windows"][1]["max_z3_m"] for v in res], rel=1e-3)  # fmt: skip
    wi, wn = res["improved"]["fault_windows"][1], res["no-ftc"]["fault_windows"][1]
    late = next(line for line in r.stdout.splitlines() if line.startswith("  [30, 35] s: max_z3"))
    assert f"max_z3 ×{wn['max_z3_m'] / wi['max_z3_m']:.3g}," in late  # 2.33
    lines = r.stdout.splitlines()
    start = lines.index("the mission's criteria per variant:") + 1
    verdict = {line.split()[0]: line for line in lines[start : start + 4]}
    assert verdict["improved"].split()[1] == "PASS" and res["improved"]["passed"] is True
    assert verdict["no-ftc"].split()[1] == "FAIL" and "max |z3| ≤ 0.001 m in [30, 35] s (0.00184)" in verdict["no-ftc"]
    assert "trap detected and escaped" in verdict["traditional"] and res["traditional"]["passed"] is False


def test_usage_errors_exit_2_in_one_line():
    r = run("mission", "run", str(PAPER), "--variant", "bogus")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "describe", "missing.toml"], capture_output=True,
                       text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 2 and r.stderr.strip() == "sim-bridge: error: missing.toml: file not found"


def test_sim_bridge_describe_prints_the_mixing_matrix():
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "describe", str(PAPER)], capture_output=True,
                       text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0
    roll = next(line for line in r.stdout.splitlines() if line.strip().startswith("roll"))
    signs = [float(x) > 0 for x in roll.split()[1:]]
    assert signs == [False, True, True, False]  # rotors 2 and 3 roll right side down


def test_direct_mode_without_a_simulator_is_a_bounded_wait(tmp_path):
    r = run("run", str(PAPER), "--connect", "udp:127.0.0.1:9", "--state-timeout", "1", "--quiet",
            "--tlog", str(tmp_path / "x.tlog"))  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "companion: error: no state from the simulator for 1 s"
    assert "Traceback" not in r.stderr


def test_what_each_part_buys_names_the_criteria_only_the_full_design_meets(capsys):
    from companion.cli import print_what_each_buys

    def checks(**passed):
        return {"checks": [{"check": k.replace("_", " "), "passed": v, "value": ""} for k, v in passed.items()]}

    print_what_each_buys({
        "improved": checks(no_crash=True, escaped=True, clearance=False),
        "no-ftc": checks(no_crash=False, escaped=True, clearance=False),  # fails clearance like improved
        "traditional": checks(no_crash=True, escaped=True, clearance=False),
    })  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "  the fault-tolerant controller: no crash"
    assert lines[2].startswith("  the height factor (over Khatib's field): nothing on this mission")
    assert len(lines) == 3  # no literal-height run, no line for it
