"""Issue #7: the wrench-based effectiveness estimate: converges in seconds, says how sure
it is, raises fault events; the FTC's ρ̂ source is selectable; replay gives the same."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import mission_variant

from companion.control.controller import Controller
from companion.estimation.fault_monitor import FaultMonitor
from companion.estimation.wrench import WrenchEstimator
from companion.mission.metrics import compute_metrics, evaluate
from companion.mission.runner import run_mission
from companion.mission.udp_runner import run_mission_udp
from companion.replay.session import replay, summary
from quadmodel.schema import ConfigError, load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "configs" / "missions"
PAPER, REALISTIC = MISSIONS / "paper.toml", MISSIONS / "paper-realistic.toml"


def _flown(path: Path, source: str | None = None):
    ms = load_mission(path)
    if source is not None:
        ms = replace(ms, controller=replace(ms.controller, rho_source=source))
    r = run_mission(ms)
    return ms, r, compute_metrics(r)


@pytest.fixture(scope="module", params=[PAPER, REALISTIC], ids=["paper", "realistic"])
def flown(request):
    return _flown(request.param)


def test_estimate_settles_within_2_s_of_every_onset_and_clearing(flown):
    ms, _, m = flown
    conv = m["estimate_convergence"]
    assert [c["t_s"] for c in conv] == [5.0, 20.0, 30.0, 35.0]
    for c in conv:  # within 0.05 of the new ρ and staying there until the next change
        assert c["settle_s"] is not None and c["settle_s"] <= 2.0, c
    assert max(c["settle_s"] for c in conv) < 0.5  # measured: 0.19–0.42 s


def test_fault_events_come_within_half_a_second_and_name_the_right_motors(flown):
    ms, _, m = flown
    ev = m["fault_events"]
    for w in ms.faults.windows:
        weak = {i + 1 for i, r in enumerate(w.rho) if r < 0.85}  # here: all four
        onset = [(t, text) for t, text in ev if w.start_s <= t <= w.start_s + 0.5 and "recovered" not in text]
        assert {int(text.split()[1]) for _, text in onset} == weak
        back = [(t, text) for t, text in ev if w.end_s <= t <= w.end_s + 2.0 and "recovered" in text]
        assert {int(text.split()[1]) for _, text in back} == weak
    assert len(ev) == 4 * 4  # nothing else: 4 motors × (2 onsets + 2 recoveries)
    text = next(t for _, t in ev if t.startswith("motor 2 "))
    assert text.startswith("motor 2 effectiveness 0.5") and " +/- " in text


@pytest.mark.slow  # a 600 s mission (≈ 40 s): run by `make sitl` and `make test-all`
def test_ten_minutes_without_a_fault_raise_no_event():
    ms, r, m = _flown(MISSIONS / "fault-free-10min.toml")
    assert m["fault_events"] == [] and all(ok for _, ok, _ in evaluate(m, r))
    t, rho_w = r.log["t"], r.log["rho_w"]
    airborne = r.log["p"][:, 2] > 0.5
    assert airborne[t > 5.0].all()
    assert np.abs(rho_w[t > 5.0] - 1.0).max() < 0.05, np.abs(rho_w[t > 5.0] - 1.0).max()


def test_every_source_flies_both_missions_and_the_default_is_adaptive():
    assert load_mission(PAPER).controller.rho_source == "adaptive"
    for path in (PAPER, REALISTIC):
        for src in ("wrench", "fused"):
            _, r, m = _flown(path, src)
            failed = [name for name, ok, _ in evaluate(m, r) if not ok]
            if path == PAPER:
                # the paper's own bound in its second fault window (|z3| ≤ 1e-3 m, and |z4| at
                # the 250 Hz figure) is the adaptive law's: the wrench-driven ρ̂ reaches 1.15e-3 m
                # and the fused one 1.07e-3 m; every other criterion holds for both
                assert failed and all("in [30, 35] s" in name for name in failed), (src, failed)
            else:
                assert failed == [], (path.name, src, failed)
    # the wrench-driven FTC returns to ρ̂ = 1 after the faults; the paper's law does not
    assert _flown(PAPER, "wrench")[2]["rho_hat_final"] == [1.0, 1.0, 1.0, 1.0]
    assert max(_flown(PAPER, "adaptive")[2]["rho_hat_final"]) < 0.8


def test_rho_source_is_validated():
    with mission_variant(PAPER, "[criteria]", '[estimator]\nrho_source = "magic"\n\n[criteria]', "bad_source") as bad:
        with pytest.raises(ConfigError, match="estimator.rho_source"):
            load_mission(bad)


def test_monitor_needs_the_hold_time_and_a_band_clear_of_1():
    mon = FaultMonitor()
    assert mon.update(0.0, [0.5, 1, 1, 1], [0.01] * 4) == []
    assert mon.update(0.1, [0.5, 1, 1, 1], [0.01] * 4) == []
    (ev,) = mon.update(0.2, [0.5, 1, 1, 1], [0.01] * 4)
    assert ev[:2] == ("fault", 0)
    mon2 = FaultMonitor()
    for k in range(100):  # below the threshold but unsure: the band reaches 1
        assert mon2.update(0.01 * k, [0.8, 1, 1, 1], [0.2, 0, 0, 0]) == []


def test_estimator_stays_put_on_the_ground():
    ms = load_mission(PAPER)
    est = WrenchEstimator(ms.vehicle, 0.004)
    for _ in range(100):
        e = est.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, [0.0] * 4)
    assert not e.active and e.rho == [1.0] * 4


@pytest.mark.slow  # ≈ 30 s of CPU: `make test-slow` (CI runs it after make sitl)
def test_replay_of_a_session_gives_the_same_figures(tmp_path):
    ms = load_mission(REALISTIC)
    tlog = tmp_path / "s.tlog"
    r = run_mission_udp(ms, tlog_path=str(tlog))
    m = compute_metrics(r)
    s = summary(replay(tlog))["rerun"]
    assert s["identical"]
    assert s["estimate_convergence"] == m["estimate_convergence"]
    assert [(round(t, 6), x) for t, x in s["fault_events"]] == [(round(t, 6), x) for t, x in m["fault_events"]]


def test_controller_rejects_an_unknown_source():
    ms = load_mission(PAPER)
    with pytest.raises(ValueError, match="rho_source"):
        Controller(ms.vehicle, replace(ms.controller, rho_source="x"), ms.obstacles)
