"""The batch simulator (sim_bridge/batch.py, companion/mission/batch_runner.py): N missions
stepped together give the trajectories of N single runs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.mission.batch_runner import run_batch
from companion.mission.runner import run_mission
from quadmodel.faults import FaultSchedule, FaultWindow
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "configs" / "missions"
COLUMNS = ("p", "v", "euler", "rho_hat", "rho_w", "rho_sd", "dbar_hat", "f_cmd", "f_act", "plant_saturated", "trapped")


def _assert_same(single, batched):
    for col in COLUMNS:
        a, b = single.log[col], batched.log[col]
        assert a.shape == b.shape, col
        assert np.abs(a - b).max() <= 1e-9, f"{col}: max |Δ| {np.abs(a - b).max():.3g}"
    assert single.ground_impacts == batched.ground_impacts
    assert [(c.t, c.obstacle) for c in single.collisions] == [(c.t, c.obstacle) for c in batched.collisions]
    assert single.events == batched.events


@pytest.mark.slow  # ≈ 30 s of CPU: `make test-slow` (CI runs it after make sitl)
def test_a_batch_of_paper_scenarios_flies_like_single_runs():
    """Four variations of the paper mission (ideal plant, its disturbance): other starts,
    other fault onsets (one between physics steps), other durations."""
    ms = load_mission(MISSIONS / "paper.toml")
    mss = [
        replace(ms, duration_s=7.0),
        replace(ms, duration_s=7.0, start=(0.5, -0.3, 0.0)),
        replace(ms, duration_s=6.0, faults=FaultSchedule((FaultWindow(2.0005, 5.0, (1.0, 0.55, 1.0, 0.9)),))),
        replace(ms, duration_s=7.0, seed=9, faults=FaultSchedule()),
    ]
    batch = run_batch(mss)
    assert len(batch) == 4
    for m, b in zip(mss, batch):
        _assert_same(run_mission(m), b)
    assert batch[2].log["t"][-1] == pytest.approx(6.0)  # the shorter one stopped on time


def test_a_batch_with_motor_lag_and_sensor_noise_flies_like_single_runs():
    ms = load_mission(MISSIONS / "paper-realistic.toml")
    mss = [replace(ms, duration_s=5.0, seed=s) for s in (1, 2, 3)]
    for m, b in zip(mss, run_batch(mss, "no-ftc")):
        _assert_same(run_mission(m, "no-ftc"), b)


def test_a_batch_refuses_missions_it_cannot_step_together():
    a = load_mission(MISSIONS / "paper.toml")
    b = load_mission(MISSIONS / "paper-realistic.toml")
    with pytest.raises(ValueError, match="batch_key"):
        run_batch([a, b])


@pytest.mark.slow  # ≈ 45 s of CPU: `make test-slow` (CI runs it after make sitl)
def test_campaign_scenarios_fly_bit_for_bit_like_single_runs():
    """Six scenarios of the acceptance sweep flown as one array (improved variant: obstacle
    fields of 2–7 cylinders with a trap pair, one to three target segments, a motor fault,
    the paper's disturbance in some): the same logs bit for bit, events, impacts and
    collisions included. The runs exercise the branches: a trap and fault reports."""
    from companion.campaign.runner import specs_for
    from companion.campaign.sweep import load_sweep

    sw = load_sweep(ROOT / "configs" / "campaigns" / "random-faults-1000.toml")
    specs = [s for s in specs_for(sw, 11, ("improved",)) if s.run in (0, 2, 4, 5, 7, 10)]
    mss = [replace(s.mission(), duration_s=10.0) for s in specs]
    batch = run_batch(mss)
    seen = []
    for m, b in zip(mss, batch):
        one = run_mission(m)
        for c in (c for c in one.log.slices if c != "tick_s"):  # tick_s: wall time
            assert np.array_equal(one.log[c], b.log[c]), c
        assert one.events == b.events and one.ground_impacts == b.ground_impacts and one.reanchors == b.reanchors
        assert [(c.t, c.obstacle, c.position) for c in one.collisions] == [(c.t, c.obstacle, c.position)
                                                                           for c in b.collisions]  # fmt: skip
        seen += [text for _, text in one.events]
    assert "trap detected" in seen and any(text.startswith("motor ") for text in seen)


def test_a_batch_keeps_only_the_log_columns_asked_for():
    ms = replace(load_mission(MISSIONS / "paper.toml"), duration_s=1.0)
    (full,) = run_batch([ms])
    (part,) = run_batch([ms], columns=("t", "rho_hat"))
    assert part.log.data.shape == (len(full.log["t"]), 4)  # ρ̂ as floats; t is one array for the whole batch
    assert np.array_equal(part.log["rho_hat"], full.log["rho_hat"]) and np.array_equal(part.log["t"], full.log["t"])
    with pytest.raises(KeyError, match="'p' was not recorded"):
        part.log["p"]


def test_batch_timings_are_labelled_the_batchs():
    """One controller update and one wall clock serve the whole batch: the metrics give them
    under "batch", not as a scenario's own tick time or real-time factor; a single run's
    metrics have no such entry."""
    from companion.mission.metrics import compute_metrics

    ms = load_mission(MISSIONS / "paper.toml")
    mss = [replace(ms, duration_s=3.0, seed=s) for s in (1, 2, 3)]
    batch = run_batch(mss)
    m = compute_metrics(batch[0])
    assert m["tick_mean_us"] is None and m["real_time_factor"] is None and m["wall_time_s"] is None
    b = m["batch"]
    assert b["scenarios"] == 3 and b["tick_mean_us"] > 0.0 and b["tick_max_us"] >= b["tick_mean_us"]
    assert b["wall_per_scenario_s"] == pytest.approx(b["wall_time_s"] / 3, rel=1e-3)
    # written to 2 decimals: equal to within half of the last one (0.41 for 0.4058 on a slow machine)
    assert b["real_time_factor"] == pytest.approx(3.0 / b["wall_time_s"], abs=0.005 + 1e-9)
    single = compute_metrics(run_mission(mss[0]))
    assert "batch" not in single and single["tick_mean_us"] > 0.0
