"""Report figures on real-world logs (issue 16): no line across a telemetry gap, arming and
mode changes labelled before pre-arm chatter, the motor-command label short enough for its axes,
and each figure saying which part of the log it shows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.replay.report import _gapped, _pick_labels, event_kind, render_figures
from companion.replay.session import replay, report_data

LOGS = Path(__file__).parents[1] / "data" / "logs"


def test_a_gap_in_the_telemetry_breaks_the_line():
    t = np.concatenate([np.arange(0.0, 10.0, 0.1), np.arange(25.0, 30.0, 0.1)])  # a 15 s silence
    y = np.ones((len(t), 2))
    t2, y2 = _gapped(t, y)
    assert len(t2) == len(t) + 1
    k = int(np.flatnonzero(np.isnan(y2[:, 0]))[0])
    assert t2[k - 1] < t2[k] < t2[k + 1] and t2[k + 1] - t2[k - 1] > 14.0
    even = np.arange(0.0, 10.0, 0.1)
    assert len(_gapped(even, np.ones((len(even), 1)))[0]) == len(even)  # no gap, nothing added


def test_arming_and_modes_are_labelled_before_pre_arm_messages():
    texts = [f"PreArm: Need 3D Fix {i}" for i in range(30)] + ["armed", "mode LOITER", "disarmed"]
    kinds = [event_kind(s) for s in texts]
    assert kinds[:30] == ["other"] * 30 and kinds[30:] == ["mode/arm"] * 3
    assert event_kind("Arm: Throttle too high") == "other"
    picked = _pick_labels(np.arange(len(texts), dtype=float), kinds, 5)
    assert {30, 31, 32} <= set(picked)


def test_figures_say_which_flight_they_show_and_keep_the_motor_label_short():
    r = replay(LOGS / "ardupilot_copter_real_cmac_2015_dronekit.tlog")
    whole = report_data(r)
    assert "all of the log (2 boot(s), 7 armed flight(s))" in whole.title
    one = report_data(r, flight=2)
    fl = r.log.flights[1]
    assert one.shows.startswith("flight 2 of 7 (boot 2") and one.motor_t.min() >= fl.t_start
    assert all(fl.t_start <= t <= fl.t_end for t, _ in one.events)
    figs = render_figures(one)
    assert figs and all("flight 2 of 7" in cap for _, cap, _ in figs)
    assert one.motor_label.partition(" from ")[0] == "motor command (0..1)"  # the y label; the source in the title
