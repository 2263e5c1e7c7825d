"""Issue #2 acceptance on the paper scenario (SPEC §7), in-process, and issue 17's criteria
that can fail: the FTC-decisive mission, per-window fault bounds, the fault monitor on a
single-motor fault and on a fault-free flight.

Each mission/variant is flown once per test session and shared by the checks. Bounds are
the measured figure with the margin stated beside each.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from companion.mission.metrics import compute_metrics, evaluate
from companion.mission.runner import run_mission
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"
REALISTIC = ROOT / "configs" / "missions" / "paper-realistic.toml"
HOVER = ROOT / "configs" / "missions" / "hover-cruise-fault.toml"
FAULT_FREE = ROOT / "configs" / "missions" / "fault-free-10min.toml"


@cache
def flown(path: Path, variant: str, seed: int | None = None):
    ms = load_mission(path)
    if seed is not None:
        from dataclasses import replace

        ms = replace(ms, seed=seed)
    r = run_mission(ms, variant)
    return r, compute_metrics(r)


def _failed(r, m) -> list[str]:
    return [name for name, ok, _ in evaluate(m, r) if not ok]


def test_paper_improved_meets_the_issue_bounds():
    r, m = flown(PAPER, "improved")
    assert not m["collided"]
    assert m["min_surface_clearance_m"] >= 0.6  # 0.646 m beyond r_c
    assert 9.2 <= m["first_trap_time_s"] <= 9.5  # 9.356 s
    assert 13.5 <= m["peak_height_m"] <= 14.1  # 13.80 m: over the 12 m tops plus r_c
    assert m["max_height_within_rp_m"][2] < 9.1  # obstacle 3 passed in the plane, at h_d = 9 m
    assert m["final_tracking_error_m"] < 1e-5  # 1.6e-6 m
    assert _failed(r, m) == []
    names = [name for name, _, _ in evaluate(m, r)]
    assert "max |z3| ≤ 0.001 m in [30, 35] s" in names and "trap detected and escaped" in names


def test_paper_improved_late_fault_window_z3_within_paper_figure():
    _, m = flown(PAPER, "improved")
    late = [w for w in m["fault_windows"] if w["start_s"] == 30.0][0]
    assert late["max_z3_m"] <= 1e-3  # the paper's bound: 7.9e-4 m
    # the paper's 1e-4 for z4 needs kHz control (paper-1khz.toml); at 250 Hz: 2.96e-3
    assert late["max_z4"] < 3.5e-3


def test_traditional_stays_trapped_without_collision():
    r, m = flown(PAPER, "traditional")
    assert not m["collided"]
    assert m["final_tracking_error_m"] > 20.0
    assert m["first_trap_time_s"] is None  # no height factor, no trap branch
    failed = _failed(r, m)
    assert "trap detected and escaped" in failed and "final |z1| < 0.0001 m" in failed


def test_literal_height_never_clears_the_obstacles():
    r, m = flown(PAPER, "literal-height")
    assert m["final_tracking_error_m"] > 20.0
    p = r.log["p"]
    assert p[:, 2].max() < 12.0  # stays below the obstacles' 12 m top (SPEC §5 decision)
    assert p[:, 1].max() < 2.0  # and never gets past the two obstacles at y = 2


def test_no_ftc_is_worse_in_every_fault_window():
    _, mi = flown(PAPER, "improved")
    _, mn = flown(PAPER, "no-ftc")
    for wi, wn in zip(mi["fault_windows"], mn["fault_windows"], strict=True):
        for key in ("max_z3_m", "max_z4", "rms_z3_m", "rms_z4"):
            assert wn[key] > wi[key], (wi["start_s"], key, wn[key], wi[key])
    late_i, late_n = mi["fault_windows"][1], mn["fault_windows"][1]
    assert late_n["max_z3_m"] > 2.0 * late_i["max_z3_m"]
    assert mn["rho_hat_final"] == [1.0, 1.0, 1.0, 1.0]


def test_paper_no_ftc_fails_every_fault_window_bound_and_nothing_else():
    r, m = flown(PAPER, "no-ftc")
    assert _failed(r, m) == [
        "max |z3| ≤ 0.2 m in [5, 20] s",  # 0.243 m
        "max |z4| ≤ 0.45 in [5, 20] s",  # 0.600
        "max |z3| ≤ 0.001 m in [30, 35] s",  # 1.84e-3 m
        "max |z4| ≤ 0.004 in [30, 35] s",  # 5.41e-3
    ]


def test_realistic_improved_no_collision_and_rejoins():
    r, m = flown(REALISTIC, "improved")
    assert not m["collided"] and not m["ground_impacts"]
    assert m["final_tracking_error_m"] < 0.03  # 0.016 m
    assert m["rejoin_time_s"] < 16.0  # 15.35 s
    assert _failed(r, m) == []


def test_realistic_is_decided_by_the_ftc_and_the_height_factor():
    """The FTC-decisive mission (make demo's comparison), each failure on the truth."""
    r, m = flown(REALISTIC, "no-ftc")
    failed = _failed(r, m)
    assert "no touchdown over 2 m/s" in failed and "final |z1| < 0.05 m" in failed, failed
    crash = max(m["ground_impacts"], key=lambda g: g["speed_mps"])
    assert crash["speed_mps"] > 10.0 and 10.0 < crash["t_s"] < 12.0  # 13.2 m/s at 10.87 s: the faults in the trap
    r, m = flown(REALISTIC, "traditional")
    failed = _failed(r, m)
    assert "trap detected and escaped" in failed and "final |z1| < 0.05 m" in failed, failed
    assert "no touchdown over 2 m/s" not in failed
    r, m = flown(REALISTIC, "literal-height")
    assert "trap detected and escaped" in _failed(r, m)  # the height factor's form is what climbs out


def test_adaptive_rho_hat_moves_toward_the_fault_and_the_commands_compensate():
    """The paper's law is not bound to converge, but by the end of the first window it has
    gone ≥ 60 % of the way from 1 to ρ on every motor (measured 68–92 %), and the weakened
    motors are commanded 1/ρ of the healthy hover thrust (ρ·f_cmd equal across motors)."""
    r, _ = flown(PAPER, "improved")
    t, rho_hat, rho, f = r.log["t"], r.log["rho_hat"], r.log["rho"], r.log["f_cmd"]
    k = int(np.searchsorted(t, 19.99))
    assert (np.abs(rho_hat[k] - rho[k]) <= 0.4 * (1.0 - rho[k])).all(), (rho_hat[k], rho[k])
    healthy = f[(t > 22.0) & (t < 30.0)].mean()
    cruise = (t > 32.0) & (t < 35.0)
    delivered = (f[cruise] * rho[cruise]).mean(axis=0)
    assert np.allclose(delivered, healthy, rtol=0.01), (delivered, healthy)
    assert f[cruise, 1].mean() > 1.9 * healthy  # motor 2 at ρ = 0.5


def test_same_seed_same_run_bit_for_bit():
    a = run_mission(load_mission(REALISTIC))
    b = run_mission(load_mission(REALISTIC))
    cols = [c for c in range(a.log.data.shape[1] - 1)]  # all but the wall-clock tick time
    assert np.array_equal(a.log.data[:, cols], b.log.data[:, cols])


@pytest.mark.parametrize("variant", ["improved", "no-ftc"])
def test_fault_window_metrics_are_reported_per_window(variant):
    _, m = flown(PAPER, variant)
    assert [(w["start_s"], w["end_s"]) for w in m["fault_windows"]] == [(5.0, 20.0), (30.0, 35.0)]
    assert len(m["rho_convergence_time_s"]) == 2
    assert all(len(c["motors"]) == 4 for c in m["rho_convergence_time_s"])


@pytest.mark.parametrize("seed", [2, 3])
def test_realistic_passes_for_other_noise_seeds(seed):
    r, m = flown(REALISTIC, "improved", seed)
    assert not m["collided"]
    assert m["final_tracking_error_m"] < 0.03  # 0.008 and 0.021 m
    assert _failed(r, m) == []


def test_monitor_reports_a_single_motor_fault_and_nothing_else():
    """hover-cruise-fault: ρ3 = 0.6 from t = 10 s. One report, motor 3, within 0.5 s; a
    monitor that flagged every motor (or none) fails the mission's criterion."""
    r, m = flown(HOVER, "improved")
    ((t_ev, text),) = m["fault_events"]
    assert text.startswith("motor 3 effectiveness 0.6") and 10.0 < t_ev < 10.5, (t_ev, text)
    assert _failed(r, m) == []
    name = "one fault report per faulted motor, none otherwise"
    every = [(t_ev, f"motor {i} effectiveness 0.60 +/- 0.01") for i in (1, 2, 3, 4)]
    assert name in _failed(r, {**m, "fault_events": every})
    assert name in _failed(r, {**m, "fault_events": []})


def test_no_false_alarm_on_a_fault_free_flight():
    """The first 90 s of fault-free-10min (the whole ten minutes run in test_estimator)."""
    from dataclasses import replace

    ms = replace(load_mission(FAULT_FREE), duration_s=90.0)
    r = run_mission(ms)
    m = compute_metrics(r)
    assert m["fault_events"] == [] and _failed(r, m) == []
    alarm = [(50.0, "motor 2 effectiveness 0.80 +/- 0.02")]
    assert "one fault report per faulted motor, none otherwise" in _failed(r, {**m, "fault_events": alarm})


def test_hover_cruise_fault_needs_the_ftc_for_its_window_bounds():
    r, m = flown(HOVER, "no-ftc")
    assert _failed(r, m) == ["max |z3| ≤ 0.2 m in [10, 31] s", "max |z4| ≤ 0.25 in [10, 31] s"]  # 0.309, 0.382


@pytest.mark.parametrize(
    "rows, match",
    [
        ("[ { window = 3, max_z4 = 1.0 } ]", r"fault_window_limits\[0\]\.window: no fault window 3 \(mission has 2\)"),
        ("[ { window = 1 } ]", r"fault_window_limits\[0\]: needs max_z3_m, max_z4 or both"),
        ("[ { window = 1, max_z4 = 1.0 }, { window = 1, max_z3_m = 1.0 } ]", r"\[1\]\.window: .* already has a row"),
        ("[ { window = 1, max_z4 = -1.0 } ]", r"fault_window_limits\[0\]\.max_z4: must be > 0"),
        ("[ { window = 1, z4 = 1.0 } ]", r"fault_window_limits\[0\]\.z4: unknown key"),
    ],
)
def test_window_limits_are_validated(rows, match):
    from conftest import mission_variant

    from quadmodel.schema import ConfigError

    old = ("fault_window_limits = [\n  { window = 1, max_z3_m = 0.2, max_z4 = 0.45 },\n"
           "  { window = 2, max_z3_m = 1e-3, max_z4 = 4e-3 },\n]")
    with mission_variant(PAPER, old, f"fault_window_limits = {rows}", "window_limits") as bad:
        with pytest.raises(ConfigError, match=match):
            load_mission(bad)


def test_collision_is_detected_when_flying_into_an_obstacle():
    """The plant's collision events (with the per-interval reach shortcut) catch a vehicle
    driven straight through a collision cylinder."""
    from quadmodel.dynamics import PlantState, QuadrotorPlant
    from quadmodel.faults import DisturbanceSchedule, FaultSchedule
    from quadmodel.world import Obstacle, World

    ms = load_mission(PAPER)
    plant = QuadrotorPlant(ms.vehicle)
    world = World((Obstacle(3.0, 0.0, 5.0, 2.0, 0.5),))
    s = PlantState.at_rest((0.0, 0.0, 2.0))
    s.x[3] = 5.0  # 5 m/s toward +x, hovering thrust
    s.landed = False
    hover = [ms.vehicle.m * ms.vehicle.g / 4.0] * 4
    for k in range(300):
        s, _, _ = plant.advance(s, hover, 1e-3, 4, 4 * k, FaultSchedule(), DisturbanceSchedule(), world)
    assert len(world.collisions) == 1
    c = world.collisions[0]
    assert 2.5 <= c.position[0] <= 2.6 and 0.45 < c.t < 0.55


def test_paper_at_1khz_meets_the_papers_z3_and_reaches_6e_4_in_z4():
    """paper-1khz.toml: the FTC at 1 kHz with doubled gains. The paper's |z3| ≤ 1e-3 m in
    [30, 35] s holds (2.1e-4 m); its |z4| ≤ 1e-4 is not reached (6.2e-4, the file says why),
    and the wrench estimate's row in [5, 20] s fails at this rate: the only two failures."""
    r, m = flown(ROOT / "configs" / "missions" / "paper-1khz.toml", "improved")
    late = m["fault_windows"][1]
    assert late["max_z3_m"] <= 2.5e-4 and late["max_z4"] < 7e-4, late
    assert late["max_z4"] < 0.25 * flown(PAPER, "improved")[1]["fault_windows"][1]["max_z4"]  # 250 Hz: 2.96e-3
    assert _failed(r, m) == ["estimate within 0.05 of ρ from 0.5 s after 5 s", "max |z4| ≤ 0.0001 in [30, 35] s"]
