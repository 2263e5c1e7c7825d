"""Replay (issue #4): real logs, a recorded simulated fault found by the passive estimator,
the deterministic re-run, damaged logs, and the CLI's exit codes and progress output."""

from __future__ import annotations

import collections
import io
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import mission_variant
from pymavlink import mavutil

from companion.cli import _Bar
from companion.logs.tlog_reader import LogError, TlogFile, read_tlog
from companion.mission.udp_runner import run_mission_udp
from companion.replay.session import replay, summary
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
LOGS = Path(__file__).parents[1] / "data" / "logs"
ARDU = LOGS / "ardupilot_copter_real_cmac_2015_dronekit.tlog"
ULG = LOGS / "px4_quad_sitl_takeoff_pyulog_events.ulg"
HOVER = ROOT / "configs" / "missions" / "hover-cruise-fault.toml"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=300)


# --- the real ArduCopter log -------------------------------------------------------------


@pytest.fixture(scope="module")
def ardu():
    return read_tlog(ARDU)


def test_counts_equal_pymavlinks_own_read_of_the_file(ardu):
    flight, _ = ardu
    m = mavutil.mavlink_connection(str(ARDU))
    ref = collections.Counter()
    while (msg := m.recv_msg()) is not None:
        ref[msg.get_type()] += 1
    m.close()
    bad = ref.pop("BAD_DATA")
    assert flight.counts == dict(sorted(ref.items()))
    assert flight.valid_messages == 75477 and len(flight.counts) == 35
    assert bad == sum(flight.bad_crc.values()) == 1314


def test_vehicle_damage_and_partial_record_are_reported_not_fatal(ardu):
    flight, _ = ardu
    v = flight.vehicle
    assert (v.system, v.mav_type, v.autopilot, v.type_name, v.autopilot_name) == (1, 2, 3, "quadrotor", "ArduPilot")
    assert flight.bad_crc == {142: 1314}
    assert flight.partial_tail == 19
    assert flight.damaged == []
    assert any("1314 packets of message id 142" in w for w in flight.warnings)
    assert any("incomplete last record: 19 bytes" in w for w in flight.warnings)
    # the ground station's heartbeats (system 255) did not win
    assert flight.state is not None and 12.0 < flight.state.p[:, 2].max() < 14.5  # climbs to about 13 m
    assert any(text == "armed" for _, text in flight.events)


def test_relative_estimator_on_the_real_log_per_flight_with_sigma_and_reasons():
    """Per armed flight: ρ with σ and counts, or why not, and no motor called the weakest without a
    difference over 2σ."""
    r = replay(ARDU)
    e = r.estimate
    assert e is not None and e.mode == "relative" and "relative" in r.estimator_note
    flights = [f for f in r.per_flight if f.mode == "relative"]
    assert len(flights) == len(r.log.flights) == 7
    long = [f for f in flights if f.windows >= 10]
    assert len(long) >= 3
    for f in long:
        assert min(f.rho) > 0.75, (f.flight, f.rho)  # measured 0.79-1
        assert all(0.0 < s < 0.05 for s in f.sd) and f.samples >= f.windows * 3
        assert f.weakest is None or sorted(f.rho)[1] - min(f.rho) > 0.02
    short = [f for f in flights if f.rho is None]
    assert short and all("samples of steady flight" in f.why_empty for f in short)  # the 4-5 s hops


def test_relative_estimate_after_a_recorded_fault_reads_the_weak_motor(session):
    """Behaviour, not range: ρ3 = 0.6 from 10 s; the commands alone say motor 3 is at 0.6 of the others."""
    r = replay(session, estimator="relative")
    e = r.relative
    after = (e.t > 13.0) & np.all(np.isfinite(e.rho), axis=1)
    assert after.sum() > 1000
    # measured (lockstep: every run the same): 4.9e-3 from 0.6 on motor 3, 1.2e-2 from 1 on the
    # others, lowest 0.9907 before the fault; the bounds leave 2–3×
    assert np.nanmax(np.abs(e.rho[after, 2] - 0.6)) < 0.015
    assert np.nanmax(np.abs(e.rho[after][:, [0, 1, 3]] - 1.0)) < 0.03
    before = (e.t > 3.0) & (e.t < 10.0) & np.all(np.isfinite(e.rho), axis=1)
    assert np.nanmin(e.rho[before]) > 0.98


def test_cli_replays_the_real_log_with_warnings_and_exit_0(tmp_path):
    out = _cli("replay", str(ARDU), "--json", str(tmp_path / "s.json"), "--csv", str(tmp_path / "s.csv"))
    assert out.returncode == 0, out.stderr
    assert "warning: 1314 packets of message id 142" in out.stderr
    assert "incomplete last record" in out.stderr
    assert "\r" not in out.stderr  # not a terminal: no progress bar
    assert "quadrotor, autopilot ArduPilot" in out.stdout
    rows = np.loadtxt(tmp_path / "s.csv", delimiter=",", skiprows=1)
    # one row per state sample; the vehicle reboots in this log, and 2 samples of its two boots share a
    # vehicle time (one of them was lost while the boots were keyed by vehicle time alone)
    assert rows.shape[0] == len(read_tlog(ARDU)[0].state) == 4989


def test_px4_ulog_replays_with_the_same_outputs(tmp_path):
    out = _cli("replay", str(ULG), "--json", str(tmp_path / "u.json"))
    assert out.returncode == 0, out.stderr
    import json

    s = json.loads((tmp_path / "u.json").read_text())
    assert s["format"] == "ulog" and s["vehicle"]["autopilot"] == "PX4" and s["vehicle"]["type"] == "quadrotor"
    # the relative estimate is min/median per sample, in (0, 1] by construction; on this healthy
    # SITL take-off every motor's is within 1 % of the strongest (0.9966–0.9999) and none is
    # singled out as the weakest
    est = s["estimate"]
    assert est["mode"] == "relative" and min(est["median_last_third"]) > 0.99 and est["weakest_motor"] is None


# --- a simulated fault, recorded and replayed ------------------------------------------


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """hover-cruise-fault.toml over MAVLink (sim-bridge lockstep): ρ3 = 0.6 from t = 10 s."""
    tlog = tmp_path_factory.mktemp("session") / "session.tlog"
    r = run_mission_udp(load_mission(HOVER), tlog_path=str(tlog))
    assert r.completed and not r.collisions
    return tlog


def test_passive_estimator_alone_finds_the_weak_motor_within_3_s(session):
    r = replay(session, str(HOVER), estimator="passive")
    assert r.rerun is None  # the passive estimator alone
    e = r.estimate
    assert e.mode == "absolute"
    after = e.t >= 13.0  # fault at 10 s
    assert after.sum() > 4000
    err3 = np.abs(e.rho[after, 2] - 0.6)
    err_other = np.abs(e.rho[after][:, [0, 1, 3]] - 1.0)
    # measured: 5.8e-3 (motor 3), 9.6e-3 (the others), 5.3e-3 before the fault; 2.5–3× margin
    assert np.nanmax(err3) < 0.015 and np.nanmax(err_other) < 0.025, (np.nanmax(err3), np.nanmax(err_other))
    before = (e.t > 3.0) & (e.t < 10.0)  # flying, healthy
    assert np.nanmax(np.abs(e.rho[before] - 1.0)) < 0.015
    assert r.relative.weakest() == 2  # motor 3 (0-based 2) is the weakest in relative mode
    assert summary(r)["relative"]["weakest_motor"] == 3
    # the online wrench estimator over the same recording: the fault event and its ρ
    wr = summary(r)["wrench"]
    ((t_ev, text),) = wr["fault_events"]
    assert 10.0 < t_ev < 10.5 and text.startswith("motor 3 effectiveness 0.6")
    # measured: final 0.604, settled within 0.05 of ρ 0.132 s after the onset; 3× margin
    assert abs(wr["final"][2] - 0.6) < 0.012 and wr["estimate_convergence"][0]["settle_s"] < 0.4


def test_rerun_reproduces_the_sessions_commands_and_rho_hat_bit_for_bit(session):
    r = replay(session)  # the mission comes from the session's .json record
    assert "from the session record" in r.mission_note
    rr = r.rerun
    assert rr is not None and rr.identical
    assert rr.actuator_compared >= 7499 and rr.actuator_max_abs_diff == 0.0
    assert rr.rho_compared >= 1200 and rr.rho_max_abs_diff == 0.0
    assert abs(rr.rho_hat[-1][2] - 0.6) < 0.02


def test_a_changed_controller_is_caught_by_the_rerun(session, tmp_path):
    with mission_variant(HOVER, '"../gains/realistic.toml"', '"../gains/paper-ideal.toml"', "other_gains") as other:
        r = replay(session, str(other))
    assert r.rerun is not None and not r.rerun.identical and r.rerun.actuator_mismatches > 0


def test_planner_replay_reports_clearance_and_collisions(session):
    r = replay(session, str(HOVER))
    pl = r.planner
    assert pl.goal == "the mission's target path" and pl.collisions == []
    assert 1.5 < np.min(pl.clearance[:, 0]) < 1.8  # the obstacle beside the cruise leg
    # the same recorded path against an obstacle placed on it: a collision, with its time
    with mission_variant(HOVER, "x = 2.5\ny = 10.0", "x = 0.0\ny = 10.0", "blocked") as blocked:
        r2 = replay(session, str(blocked))
    (c,) = r2.planner.collisions
    assert c["obstacle"] == 1 and 24.0 < c["t_start_s"] < 25.5 and c["min_clearance_m"] < -0.7


# --- damaged logs ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> tuple[Path, TlogFile]:
    """The first ~400 kB of the real log, cut at a record boundary."""
    full = TlogFile(ARDU)
    end = next(r[2] for r in full.scan.records if r[2] > 400_000)
    p = tmp_path_factory.mktemp("logs") / "small.tlog"
    p.write_bytes(full.data[:end])
    return p, TlogFile(p)


def _record_spans(log: TlogFile) -> list[tuple[int, int]]:
    return [(r[1] - 8, r[2]) for r in log.scan.records]


def test_cut_mid_packet(small_log, tmp_path):
    p, log = small_log
    last = log.scan.records[-1]
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(log.data[: last[1] + 7])  # 8-byte stamp + 7 bytes of the last packet
    got = TlogFile(cut)
    assert len(got.scan.records) == len(log.scan.records) - 1
    assert got.scan.partial_tail == 15
    out = _cli("replay", str(cut))
    assert out.returncode == 0 and f"incomplete last record: 15 bytes at byte {last[1] - 8}" in out.stderr


def test_flipped_bytes_lose_only_the_records_they_hit(small_log, tmp_path):
    p, log = small_log
    data = bytearray(log.data)
    rng = random.Random(4)
    flips = sorted(rng.sample(range(len(data)), 25))
    for i in flips:
        data[i] ^= 1 << rng.randrange(8)
    bad = tmp_path / "flipped.tlog"
    bad.write_bytes(bytes(data))
    got = TlogFile(bad)
    untouched = {a + 8 for a, b in _record_spans(log) if not any(a <= f < b for f in flips)}
    read = {r[1] for r in got.scan.records}
    assert untouched <= read  # every record no flip touched is still read
    assert len(read) >= len(log.scan.records) - 25
    reported = sum(got.scan.bad_crc.values()) + len(got.scan.damaged)
    assert reported >= 1
    for d in got.scan.damaged:  # offsets point at or before a flipped byte
        assert any(d.offset <= f < d.offset + d.length + 300 for f in flips)
    out = _cli("replay", str(bad))
    assert out.returncode == 0 and "warning:" in out.stderr


def test_garbage_prefix_is_one_damaged_region_at_offset_0(small_log, tmp_path):
    p, log = small_log
    junk = random.Random(7).randbytes(1000)
    bad = tmp_path / "prefixed.tlog"
    bad.write_bytes(junk + log.data)
    got = TlogFile(bad)
    assert len(got.scan.records) == len(log.scan.records)
    (d,) = got.scan.damaged
    assert d.offset == 0 and d.length == 1000
    out = _cli("replay", str(bad))
    assert out.returncode == 0 and "damaged region at byte 0 (1000 bytes)" in out.stderr


def test_zero_length_and_non_log_files_exit_2_with_one_line(tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_text("this is not a telemetry log\n" * 200)
    png = tmp_path / "picture.tlog"
    png.write_bytes((ROOT / "README.md").read_bytes())
    for f, what in ((empty, "empty file"), (text, "no valid MAVLink records"), (png, "no valid MAVLink records")):
        with pytest.raises(LogError, match=what):
            TlogFile(f)
        out = _cli("replay", str(f))
        assert out.returncode == 2
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and str(f) in lines[0] and what in lines[0]
    out = _cli("replay", str(tmp_path / "missing.tlog"))
    assert out.returncode == 2 and "no such file" in out.stderr


# --- report and progress ---------------------------------------------------------------


def test_report_of_a_run_directory(session, tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "session.tlog").write_bytes(session.read_bytes())
    (run_dir / "session.tlog.json").write_bytes(Path(str(session) + ".json").read_bytes())
    (run_dir / "metrics.json").write_text('{"final_tracking_error_m": 0.01}')
    out = _cli("report", str(run_dir))
    assert out.returncode == 0, out.stderr
    html = (run_dir / "report.html").read_text()
    assert html.count("<img") == 5 and "adaptive law" in html and "run: final_tracking_error_m" in html


def test_progress_bar_on_a_terminal_only(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    monkeypatch.setattr(sys, "stderr", tty)
    bar = _Bar("reading x")
    bar(0.5)
    bar(1.0)
    bar.done()
    assert "50 %" in tty.getvalue() and "100 %" in tty.getvalue() and "\r" in tty.getvalue()
    monkeypatch.setattr(sys, "stderr", pipe)
    bar = _Bar("reading x")
    bar(0.5)
    bar.done()
    assert pipe.getvalue() == ""


def test_imu_is_extracted_in_si_body_flu(ardu):
    flight, _ = ardu
    imu = flight.imu
    assert imu is not None and imu.source.startswith("SCALED_IMU2") and len(imu.t) == 2852
    g = np.median(np.linalg.norm(imu.accel, axis=1))
    assert 9.5 < g < 10.1 and np.median(imu.accel[:, 2]) > 9.0  # at rest: +g along FLU z


def test_mixed_mavlink_1_and_2_log_reads_every_record(small_log, session, tmp_path):
    """ArduCopter's MAVLink 1 records interleaved with this companion's MAVLink 2 ones.
    (pymavlink's own log reader loses a few of these: 196 BAD_DATA "bad prefix" here.)"""
    _, v1 = small_log
    v2 = TlogFile(session)
    parts, expected = [], collections.Counter()
    for a, b in zip(v1.scan.records[:3000], v2.scan.records[:3000]):
        for rec, src in ((a, v1), (b, v2)):
            parts.append(a[0].to_bytes(8, "big") + src.data[rec[1] : rec[2]])  # one clock for both
            expected[src.decode(rec).get_type()] += 1
    mixed = tmp_path / "mixed.tlog"
    mixed.write_bytes(b"".join(parts))
    got = TlogFile(mixed)
    assert got.counts() == dict(sorted(expected.items()))
    assert len(got.scan.records) == 6000 and not got.scan.damaged and not got.scan.bad_crc
    versions = {got.data[r[1]] for r in got.scan.records}
    assert versions == {0xFE, 0xFD}
