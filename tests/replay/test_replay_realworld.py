"""Replay on real-world logs (issue 16): reboots and logs copied together, a foreign vehicle
with a mission that does not fit it, ArduPilot DataFlash, a real PX4's offboard session
(its published live estimate re-run), and the one-line refusals. The logs are real SITL
sessions (tests/data/logs/PROVENANCE.md); reboots and concatenations are made from them by
re-stamping or joining whole records, never by editing packets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.logs.tlog_reader import TlogFile, read_tlog_all
from companion.replay.session import replay, summary, wrench_along

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / "tests" / "data" / "logs"
ARDU_REAL = LOGS / "ardupilot_copter_real_cmac_2015_dronekit.tlog"
PX4_CLEAN = LOGS / "px4_sitl_offboard_no_fault.tlog"
PX4_FAULT = LOGS / "px4_sitl_offboard_motor3_fault.tlog"
PX4_SESSION = LOGS / "px4_sitl_offboard_session_motor3.tlog"  # paper-px4, ρ3 = 0.6 from mission t = 15 s
ARDU_BIN = LOGS / "arducopter_sitl_guided_first_24s.bin"
PAPER = ROOT / "configs" / "missions" / "paper.toml"
PAPER_PX4 = ROOT / "configs" / "missions" / "paper-px4.toml"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=300)


def _records(log: TlogFile, shift_us: int = 0) -> list[bytes]:
    return [(r[0] + shift_us).to_bytes(8, "big") + log.data[r[1] : r[2]] for r in log.scan.records]


@pytest.fixture(scope="module")
def rebooted(tmp_path_factory) -> Path:
    """Two boots of a real PX4 SITL in one file: its 39-46 s, then (the tlog clock going on 3 s
    later) a flight whose clock reads 21-29 s, as a reboot mid-log gives."""
    a, b = TlogFile(PX4_CLEAN), TlogFile(PX4_FAULT)
    shift = a.scan.records[-1][0] + 3_000_000 - b.scan.records[0][0]
    p = tmp_path_factory.mktemp("reboot") / "reboot.tlog"
    p.write_bytes(b"".join(_records(a) + _records(b, shift)))
    return p


def test_a_reboot_mid_log_gives_two_monotonic_boots_and_no_event_outside_the_data(rebooted):
    ((log, _),) = read_tlog_all(rebooted)
    assert len(log.boots) == 2 and any("clock restarts 1 time" in w for w in log.warnings)
    b1, b2 = log.boots
    assert (round(b1.clock_start_s, 1), round(b2.clock_start_s, 1)) == (39.0, 21.1)  # each its own clock
    assert b1.t_end <= b2.t_start  # never interleaved
    for series in (log.state.t, log.motors.t, log.imu.t):
        assert np.all(np.diff(series) >= 0)
    span = log.state.t[-1] - log.state.t[0]
    assert abs((b1.t_end - b1.t_start) + (b2.t_end - b2.t_start) - span) < 0.1  # measured: 0.012 s
    lo, hi = log.boots[0].t_start, log.boots[-1].t_end
    assert log.events and all(lo <= t <= hi for t, _ in log.events)
    assert [f.boot for f in log.flights] == [1, 2]


def test_estimates_run_per_flight_after_a_reboot(rebooted):
    r = replay(rebooted, str(ROOT / "configs" / "missions" / "paper-realistic.toml"))
    absolute = {e.flight: e for e in r.per_flight if e.mode == "absolute"}
    assert set(absolute) == {1, 2}
    assert all(abs(x - 1.0) < 0.05 for x in absolute[1].rho), absolute[1].rho  # the fault-free flight
    s = summary(r)
    assert [b["boot"] for b in s["boots"]] == [1, 2] and len(s["flights"]) == 2
    assert all(e["sd"] is not None and e["windows"] > 0 and e["samples"] > 0 for e in s["per_flight_estimates"])
    # the online estimator starts afresh at the reboot: nothing from boot 1 is booked in boot 2
    # before its flight arms. Without the reset, boot 1's dip at its thrust cut (6.52 s) was
    # booked as recovering at 7.10 s, in boot 2 (here without the foreign-log rule, which drops that dip)
    L, vehicle = r.log, r.mission.vehicle
    b2, f2 = L.boots[1], L.flights[1]
    carried = [t for t, _ in wrench_along(L.state, L.motors, vehicle).events if b2.t_start <= t < f2.t_start]
    assert carried  # what the reset is for
    fresh = wrench_along(L.state, L.motors, vehicle, L.boots).events
    assert not [t for t, _ in fresh if b2.t_start <= t < f2.t_start]


def test_two_real_logs_copied_together_are_two_logs_each_with_its_own_vehicle(tmp_path):
    """A real ArduCopter (2015, MAVLink 1) and a real PX4 SITL session (2026, MAVLink 2) in one file."""
    a, b = TlogFile(ARDU_REAL), TlogFile(PX4_SESSION)
    p = tmp_path / "joined.tlog"
    p.write_bytes(a.data[: a.scan.records[-1][2]] + b.data)  # the first without its partial tail
    out = _cli("replay", str(p), "--json", str(tmp_path / "j.json"), "--quiet")
    assert out.returncode == 0, out.stderr
    warnings = [w for w in out.stderr.splitlines() if "warning:" in w]
    assert len(warnings) <= 6, warnings  # measured: 4 (2 logs, a reboot in the first, its stale-CRC packets)
    assert "implausible timestamp" not in out.stderr
    s = json.loads((tmp_path / "j.json").read_text())
    other = s["other_logs"][0]
    assert (s["logs_in_file"], s["vehicle"]["autopilot"], other["vehicle"]["autopilot"]) == (2, "ArduPilot", "PX4")
    assert "k = 0.65" in s["relative"]["note"] and "k = 0" in other["relative"]["note"]  # each its own thrust curve
    assert sum(s["messages"].values()) + sum(other["messages"].values()) == len(a.scan.records) + len(
        b.scan.records
    )
    assert "log 1 of 2" in out.stdout and "log 2 of 2" in out.stdout


def test_many_damaged_regions_are_one_summary_line(tmp_path):
    a = TlogFile(PX4_CLEAN)
    recs = _records(a)
    for k in range(5, len(recs), 40):  # 52 records cut to their stamp and half a packet
        recs[k] = recs[k][: 8 + (len(recs[k]) - 8) // 2]
    p = tmp_path / "holes.tlog"
    p.write_bytes(b"".join(recs))
    out = _cli("replay", str(p), "--quiet")
    assert out.returncode == 0, out.stderr
    lines = [w for w in out.stderr.splitlines() if "damaged region" in w]
    assert len(lines) == 1 and lines[0].split("warning: ")[1].split(" damaged")[0].isdigit(), lines


def test_a_ground_station_heartbeat_alone_exits_2_with_one_line(tmp_path):
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    p = tmp_path / "gcs.tlog"
    p.write_bytes((1_700_000_000_000_000).to_bytes(8, "big") + hb.pack(mav))
    assert p.stat().st_size < 40
    out = _cli("replay", str(p))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no vehicle telemetry" in lines[0] and str(p) in lines[0]


def test_a_mismatched_mission_on_a_real_arducopter_gives_a_warning_and_no_fault(tmp_path):
    """ArduCopter SITL's own quad (3 kg) flown fault-free, replayed with paper.toml's 0.55 kg ideal vehicle."""
    out = _cli("replay", str(ARDU_BIN), "--mission", str(PAPER), "--json", str(tmp_path / "b.json"), "--quiet")
    assert out.returncode == 0, out.stderr
    assert "the vehicle model does not fit this log" in out.stderr
    s = json.loads((tmp_path / "b.json").read_text())
    assert s["format"] == "dataflash" and s["model_fit"]["fits"] is False
    assert "wrench" not in s and not any(e["mode"] == "absolute" for e in s["per_flight_estimates"])
    assert not s["truth_from_mission"]
    assert "effectiveness" not in out.stdout + out.stderr  # no fault event text anywhere
    (rel,) = [e for e in s["per_flight_estimates"] if e["mode"] == "relative"]
    assert min(rel["rho"]) > 0.95 and rel["weakest_motor"] is None  # four alike motors, no weakest


def test_an_offboard_session_rerun_agrees_with_what_it_published():
    """A real PX4 SITL flying sim-bridge (paper-px4, ρ3 = 0.6 from 15 s): the live estimator re-run on the
    recorded telemetry gives what the session published, and the passive estimates find motor 3."""
    r = replay(PX4_SESSION, str(PAPER_PX4))
    lv = r.live
    assert lv is not None and len(lv.t) > 300
    assert lv.max_abs_diff < 1e-6  # measured: 0 (the same code on the same messages, in the same order)
    assert [t for _, t in lv.events] == [t for _, t in lv.published_events] and len(lv.events) == 1
    assert not r.truth  # without its run's metrics.json the mission's clock is unknown: no truth from it
    for e in r.per_flight:
        assert abs(e.rho[2] - 0.6) < 0.1 and all(abs(e.rho[i] - 1.0) < 0.05 for i in (0, 1, 3)), e
        assert e.weakest == 3
    ev = summary(r)["wrench"]["fault_events"]
    assert len(ev) == 1 and ev[0][1].startswith("motor 3")


ARDU_ON_BRIDGE = LOGS / "arducopter_on_sim_bridge_motor3.bin"  # paper-ardupilot, ρ3 = 0.6 from 38.2 s (log time)


def test_arducopter_dataflash_on_sim_bridge_finds_motor_3_and_flags_no_other():
    r = replay(ARDU_ON_BRIDGE, str(ROOT / "configs" / "missions" / "paper-ardupilot.toml"))
    assert r.log.format == "dataflash" and r.fit is not None and r.fit.fits
    s = summary(r)
    wr = s["wrench"]
    assert abs(wr["final"][2] - 0.6) < 0.1 and all(abs(wr["final"][i] - 1.0) < 0.05 for i in (0, 1, 3))
    assert [text.split()[1] for _, text in wr["fault_events"]] == ["3"]  # measured: one event, motor 3
    for e in r.per_flight:
        assert e.weakest == 3 and abs(e.rho[2] - 0.6) < 0.1, e  # measured 0.64-0.65 (flight median)
        assert all(abs(e.rho[i] - 1.0) < 0.05 for i in (0, 1, 3))


def test_a_log_that_never_armed_says_so(tmp_path):
    log = TlogFile(PX4_SESSION)
    recs = _records(log)
    # the records before PX4's first armed heartbeat
    hb = [k for k, r in enumerate(log.scan.records) if r[3] == 0 and r[4] == 5 and log.decode(r).base_mode & 128]
    p = tmp_path / "ground.tlog"
    p.write_bytes(b"".join(recs[: hb[0]]))
    out = _cli("replay", str(p), "--mission", str(PAPER_PX4), "--json", str(tmp_path / "g.json"), "--quiet")
    assert out.returncode == 0, out.stderr
    assert "the vehicle never armed" in out.stdout and "weakest motor None" not in out.stdout
    s = json.loads((tmp_path / "g.json").read_text())
    assert s["flights"] == [] and s["no_estimate"].startswith("no armed flight")
    assert "estimate" not in s and "wrench" not in s


ARDU_CLEAN = LOGS / "arducopter_on_sim_bridge_no_fault.bin"  # the same vehicle and flight, no fault


def test_a_fault_free_arducopter_flight_mismatched_warns_and_with_its_own_model_reads_1(tmp_path):
    bad = replay(ARDU_CLEAN, str(PAPER))
    assert bad.fit is not None and not bad.fit.fits and bad.wrench is None
    assert any("does not fit" in w for w in bad.log.warnings)
    assert not any(e.mode == "absolute" for e in bad.per_flight)
    own = replay(ARDU_CLEAN, str(ROOT / "configs" / "missions" / "paper-ardupilot.toml"))
    assert own.fit.fits and not own.truth  # a foreign log (no record of this companion): checked, fits
    assert own.wrench is not None and own.wrench.events == []
    assert np.all(np.abs(own.wrench.rho[len(own.wrench.rho) // 2 :] - 1.0) < 0.05)
    (ab,) = [e for e in own.per_flight if e.mode == "absolute"]
    assert all(abs(x - 1.0) < 0.05 for x in ab.rho) and ab.weakest is None  # measured: 1.000 each


def test_the_offboard_run_directory_names_its_mission_and_its_clock(tmp_path):
    """`companion replay DIR/session.tlog` as `mission run --autopilot px4 --out DIR` left it: the mission
    comes from metrics.json, and its fault schedule is truth on the mission's clock (t = 0 at PX4 13.264 s)."""
    (tmp_path / "session.tlog").write_bytes(PX4_SESSION.read_bytes())
    (tmp_path / "metrics.json").write_text(json.dumps({"mission": "paper-px4", "mission_epoch_s": 13.264}))
    out = _cli("replay", str(tmp_path / "session.tlog"), "--json", str(tmp_path / "s.json"), "--quiet")
    assert out.returncode == 0, out.stderr
    assert "mission paper-px4" in out.stdout and "named by" in out.stdout
    assert "live estimator re-run: 336 published ρ̂ compared, max |Δ| 0" in out.stdout
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["truth_from_mission"]
    (conv,) = s["wrench"]["estimate_convergence"]
    assert conv["t_s"] == 15.0 and conv["settle_s"] < 2.0  # measured: 0.268 s
    assert s["planner"]["goal"].startswith("the recorded path")  # PX4's clock is not the mission's target clock


def test_a_real_px4_ulog_with_a_mismatched_mission_warns_and_judges_nothing():
    """pyulog's sample: a stock PX4 SITL quad (its own iris model) taking off; paper-px4's 0.55 kg vehicle
    would need 1.41× the thrust the commands give: a mismatch, not four weak motors."""
    r = replay(LOGS / "px4_quad_sitl_takeoff_pyulog_events.ulg", str(PAPER_PX4))
    assert r.fit is not None and not r.fit.fits and 1.2 < 1.0 / r.fit.thrust_ratio < 1.6
    assert r.wrench is None and not any(e.mode == "absolute" for e in r.per_flight)
    (rel,) = [e for e in r.per_flight if e.mode == "relative"]
    assert min(rel.rho) > 0.95 and rel.weakest is None and rel.windows >= 5


def test_px4s_own_ulog_of_the_session_finds_motor_3_and_flags_no_other():
    r = replay(LOGS / "px4_sitl_offboard_session_motor3_filtered.ulg", str(PAPER_PX4))
    assert r.log.format == "ulog" and r.fit.fits
    s = summary(r)
    wr = s["wrench"]
    assert abs(wr["final"][2] - 0.6) < 0.1 and all(abs(wr["final"][i] - 1.0) < 0.05 for i in (0, 1, 3))
    assert [text.split()[1] for _, text in wr["fault_events"]] == ["3"]  # measured: one, at 26.37 s (PX4 time)
    for e in r.per_flight:
        assert e.weakest == 3 and abs(e.rho[2] - 0.6) < 0.1 and all(abs(e.rho[i] - 1.0) < 0.05 for i in (0, 1, 3))


def test_decoding_every_message_is_at_least_twice_pymavlinks_rate():
    """Issue 16: replay's reader at ≥ 2× pymavlink's rate, both decoding every message of the same real
    tlogs (bench/bench_replay_decode.py's two readers). Pairs interleaved, the median ratio per log, so
    that the machine's load weighs on both sides alike."""
    import statistics
    import time

    sys.path.insert(0, str(ROOT / "bench"))
    import bench_replay_decode as bench

    from companion.logs.tlog_reader import OK

    for path in (ARDU_REAL, PX4_SESSION):
        log = TlogFile(path)
        known = sum(r[6] == OK for r in log.scan.records)  # records of an id the dialect defines
        ratios = []
        for _ in range(3):
            t0 = time.perf_counter()
            n_ref = bench.pymavlink_all(path)
            t1 = time.perf_counter()
            n_mine = bench.companion_all(path)
            t2 = time.perf_counter()
            ratios.append((n_mine / (t2 - t1)) / (n_ref / (t1 - t0)))
        # the same messages: every record decoded where its id is known (pymavlink's UNKNOWN_n the rest)
        print(
            f"{path.name}: companion / pymavlink, both decoding every message: "
            + ", ".join(f"×{x:.2f}" for x in ratios)
        )
        assert n_ref == len(log.scan.records) and n_mine == known, (path.name, n_ref, n_mine, known)
        assert statistics.median(ratios) >= 2.0, (path.name, ratios)  # measured ×5.6-7.4 (load 2-5.8)


def test_a_flight_the_log_does_not_have_is_a_usage_error_with_or_without_figures(rebooted, tmp_path):
    for extra in ((), ("--plots", str(tmp_path / "p"))):
        out = _cli("replay", str(rebooted), "--flight", "9", "--quiet", *extra)
        assert out.returncode == 2 and out.stdout == "", out.stdout
        assert out.stderr.strip().splitlines() == ["companion: error: --flight 9: the log has 2 armed flight(s)"]


def test_every_motor_dropping_at_once_on_a_foreign_log_is_a_mismatch_not_four_faults():
    """A fault-free PX4 SITL flight with a mission whose model fits it in steady flight: at the
    thrust cut before landing (a 44 ms telemetry gap, 6.52 s) the online estimate dips on all
    four motors at once. That is one warning, no fault event (it was four events and two
    recoveries); the same rule leaves a single motor's fault alone (motor 3, below)."""
    r = replay(PX4_CLEAN, str(ROOT / "configs" / "missions" / "paper-realistic.toml"))
    assert r.fit.fits and not r.truth and r.wrench is not None
    assert r.wrench.events == []
    (note,) = [w for w in r.log.warnings if "every motor dropped together" in w]
    assert note.startswith("wrench estimator at 6.52 s")
    one = replay(PX4_FAULT, str(PAPER_PX4))
    assert one.wrench is not None and not one.wrench.notes
    assert [text.split(" effectiveness")[0] for _, text in one.wrench.events if "recovered" not in text] == ["motor 3"]
