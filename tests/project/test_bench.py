"""The benchmark table's machinery (bench/bench_all.py) on its cheap rows, and the
hover-and-circle task the rotorpy comparison flies (our side; rotorpy is only in the
bench extra)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import bench_all  # noqa: E402
import bench_rotorpy  # noqa: E402
import bench_rss  # noqa: E402
from conftest import mission_variant  # noqa: E402


def test_quick_rows_write_the_table_and_json(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_all.py"), "--quick", "--only", "tick", "step",
                        "--json", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "controller tick" in r.stdout and "physics step" in r.stdout
    assert "[bench" in r.stderr  # progress goes to stderr, the table to stdout
    doc = json.loads(out.read_text())
    m = doc["machine"]
    assert m["cpu_count"] >= 1 and m["python"].count(".") == 2 and m["date"].startswith("20")
    assert "git_commit" in m and doc["quick"] is True
    rows = {row["key"]: row for row in doc["rows"]}
    assert list(rows) == ["controller_tick_us", "physics_step_us"]  # --only keeps the table order
    tick = rows["controller_tick_us"]
    for key in ("figure", "unit", "median", "p99", "target", "ratio", "passed", "runs", "note", "extra"):
        assert key in tick
    assert math.isfinite(tick["median"]) and tick["median"] > 0 and tick["p99"] >= tick["median"]
    assert tick["target"] == "≤ 25" and tick["ratio"] == 25.0 / tick["median"]
    assert tick["passed"] is (tick["median"] <= 25.0)
    step = rows["physics_step_us"]
    assert math.isfinite(step["median"]) and step["median"] > 0 and len(step["runs"]) == 1


def test_unknown_group_is_a_usage_error(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    cmd = [sys.executable, str(ROOT / "bench" / "bench_all.py"), "--only", "tick", "nope", "--json", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "nope" in r.stderr and "rotorpy" in r.stderr
    assert not out.exists()


def test_targets_ratios_and_table() -> None:
    lo = bench_all.at_most("t", "tick", "µs", [30.0, 20.0, 10.0], 25.0)
    assert lo.median == 20.0 and lo.ratio == 1.25 and lo.passed
    hi = bench_all.at_least("m", "mission", "×", [90.0, 80.0, 120.0], 100.0)
    assert hi.median == 90.0 and hi.ratio == 0.9 and hi.passed is False
    none = bench_all.Row("x", "not run", "×", None, note="missing")
    text = bench_all.format_table([lo, hi, none])
    lines = text.splitlines()
    assert lines[0].split()[:6] == ["figure", "median", "p99", "target", "ratio", "pass"]
    assert "20.0 µs" in lines[2] and "PASS" in lines[2] and "90.0×" in lines[3] and "FAIL" in lines[3]
    assert "—" in lines[4] and "missing" in lines[4]
    assert [name for name, _ in bench_all.GROUPS][:2] == ["tick", "step"]


def test_circle_task_is_continuous_and_consistent() -> None:
    ref = bench_rotorpy.reference
    h, R, V = bench_rotorpy.HEIGHT_M, bench_rotorpy.RADIUS_M, bench_rotorpy.SPEED_MPS
    assert ref(0.0)[0] == (R, 0.0, h) and ref(1.0)[1] == (0.0, 0.0, 0.0)
    eps = 1e-6
    for t in (1.5, 2.0, 2.5, 3.0, 3.5, 8.0, 14.0):
        (p0, v0, a0), (p1, v1, _) = ref(t), ref(t + eps)
        assert math.isclose(math.hypot(p0[0], p0[1]), R, rel_tol=1e-12) and p0[2] == h
        for i in range(3):  # v = dp/dt, a = dv/dt (one-sided at the kinks)
            assert abs((p1[i] - p0[i]) / eps - v0[i]) < 1e-4
            assert abs((v1[i] - v0[i]) / eps - a0[i]) < 1e-3
    assert math.isclose(math.hypot(*ref(5.0)[1]), V) and math.isclose(math.hypot(*ref(5.0)[2]), V * V / R)


def test_our_side_flies_the_task() -> None:
    f = bench_rotorpy.fly_ours(100.0, 4.0)
    assert f.sim == "ours" and f.duration_s == 4.0 and f.rtf > 0.0
    assert f.max_err_m < 0.1 and f.rms_err_m < 0.05  # hover, the ramp and the start of the circle


def test_peak_rss_of_both_programs_on_a_short_flight() -> None:
    """The real console scripts over loopback UDP, measured from a small process of their own."""
    with mission_variant(bench_rss.PAPER, "duration_s = 40.0", "duration_s = 1.0", "rss") as path:
        runs = bench_rss.measure_isolated(path, 1, timeout_s=60.0)
    floor = runs["floor_mb"][0]
    assert 5.0 < floor < 40.0  # the measuring process: a bare interpreter and the standard library
    for key in ("companion_mb", "sim_bridge_mb"):
        (mb,) = runs[key]
        assert floor < mb < 120.0, (key, mb)  # above the floor: their own memory, numpy and all
        assert mb > 25.0  # numpy alone is ≈ 15 MB over a bare interpreter


def test_rotorpy_bench_runs_both_rotorpy_rows_once() -> None:
    """bench_rotorpy.py --quick: rotorpy as shipped and rotorpy's dynamics under our fixed
    RK4, beside ours; each must fly the task (make test installs the bench extra for this)."""
    import pytest

    pytest.importorskip("rotorpy", reason="the bench extra (pip install -e '.[bench]'; make test installs it)")
    res = bench_rotorpy.measure(rates=(100.0,), duration_s=3.0, repeats=1, sims=("ours", "rotorpy", "rotorpy-rk4"))
    row = res["100"]
    for sim in ("ours", "rotorpy", "rotorpy-rk4"):
        assert bench_rotorpy.flies_the_task(row[sim]), (sim, row[sim])
        assert row[sim]["rtf"] > 0.0
    # the same dynamics and controller: RK4 and RK45 fly the same path to within a millimetre
    assert abs(row["rotorpy"]["max_err_m"] - row["rotorpy-rk4"]["max_err_m"]) < 1e-3
    assert row["rotorpy-rk4"]["rtf"] > row["rotorpy"]["rtf"]  # one RK4 step is less work than RK45's
    assert row["passes"] is (row["ratio"] > 1.0) and row["passes_rk4"] is (row["ratio_rk4"] > 1.0)
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_rotorpy.py"), "--quick"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "rotorpy-rk4" in r.stdout and r.stdout.count("ours / rotorpy") == 2
