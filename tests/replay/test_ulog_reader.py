"""read_ulog on a real PX4 SITL log (pyulog's sample_px4_events.ulg): a quadrotor that arms,
takes off to about 2.2 m, returns and lands in 31 s. The numbers below were measured on it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import pyulog

from companion.logs.flightlog import FlightLog
from companion.logs.ulog_reader import normalize_outputs, read_ulog

ULG = Path(__file__).parents[1] / "data" / "logs" / "px4_quad_sitl_takeoff_pyulog_events.ulg"


@pytest.fixture(scope="module")
def ulog() -> pyulog.ULog:
    return pyulog.ULog(str(ULG))


@pytest.fixture(scope="module")
def log() -> FlightLog:
    return read_ulog(ULG)


def event_time(log: FlightLog, text: str) -> float:
    return next(t for t, e in log.events if text in e)


def test_counts_match_pyulog(log: FlightLog, ulog: pyulog.ULog) -> None:
    for topic in ("vehicle_local_position", "vehicle_attitude", "actuator_outputs"):
        assert log.counts[topic] == len(ulog.get_dataset(topic).data["timestamp"])
    assert (log.counts["vehicle_local_position"], log.counts["vehicle_attitude"]) == (313, 622)
    assert log.counts["actuator_outputs"] == 313
    assert log.counts["telemetry_status#3"] == 31  # instances past the first are told apart
    assert len(log.counts) == len(ulog.data_list) == 69  # 65 topics, some with several instances
    assert log.format == "ulog" and log.path == str(ULG)


def test_vehicle_is_a_px4_quadrotor(log: FlightLog) -> None:
    v = log.vehicle
    assert (v.mav_type, v.type_name) == (2, "quadrotor")  # MAV_TYPE parameter
    assert (v.autopilot, v.autopilot_name) == (12, "PX4")
    assert (v.system, v.component) == (1, 1)


def test_flight_profile(log: FlightLog) -> None:
    s = log.state
    assert s is not None
    # 313 local-position samples, the first 2 logged before the first attitude sample
    assert len(s) == 311 and s.p.shape == (311, 3) and s.q.shape == (311, 4) and s.omega.shape == (311, 3)
    assert s.t[0] == 0.0 and np.all(np.diff(s.t) > 0)
    assert 25.0 < log.duration_s < 35.0  # measured: 31.0 s
    height = s.p[:, 2].max() - s.p[0, 2]
    assert 1.8 < height < 2.6  # measured: 2.16 m (ENU z up)
    assert np.abs(s.p[:, :2]).max() < 0.2  # straight up and down
    assert np.allclose(np.linalg.norm(s.q, axis=1), 1.0, atol=1e-9)
    assert log.warnings == [] and log.partial_tail == 0
    # SITL logs on the host clock; GPS UTC says the same: 2024-03-18 14:49 UTC
    assert log.t0_unix == pytest.approx(1710773350.454, abs=1e-3)


def test_state_frames_on_the_ground(log: FlightLog, ulog: pyulog.ULog) -> None:
    """Level on the ground before arming, heading north: in ENU/FLU that is a yaw-only rotation
    of +90° (FLU x along ENU y), whatever NED heading PX4 logged, turned by π/2 − ψ_NED."""
    s = log.state
    pre = s.t < event_time(log, "armed")
    assert pre.sum() > 100
    assert np.abs(s.q[pre, 1:3]).max() < 0.01  # measured 0.0035: roll and pitch are near 0
    yaw_enu = 2.0 * np.arctan2(s.q[pre, 3], s.q[pre, 0])
    att = ulog.get_dataset("vehicle_attitude").data
    qw, qz = att["q[0]"][0], att["q[3]"][0]
    yaw_ned = 2.0 * math.atan2(qz, qw)
    assert abs(yaw_enu[0] - (math.pi / 2 - yaw_ned)) < 0.01
    assert np.all(np.abs(yaw_enu - math.pi / 2) < 0.03)  # measured 1.546..1.572 rad
    # up is minus down
    lp = ulog.get_dataset("vehicle_local_position").data
    assert np.allclose(s.p[:, 2], -lp["z"][2:], atol=1e-6)
    assert np.allclose(s.p[:, 0], lp["y"][2:], atol=1e-6)


def test_motors(log: FlightLog) -> None:
    m = log.motors
    assert m is not None and m.source == "actuator_motors (normalized 0..1)"
    assert m.u.shape == (313, 4) and m.raw.shape == (313, 4)
    assert m.u.min() >= 0.0 and m.u.max() <= 1.0
    assert m.u.max() == pytest.approx(0.5555, abs=1e-3)
    t_arm, t_takeoff = event_time(log, "armed"), event_time(log, "Takeoff detected")
    before = m.u[m.t < t_arm].mean()
    flying = m.u[(m.t > t_takeoff + 1.0) & (m.t < t_takeoff + 4.0)].mean()
    assert before < 0.01 < 0.4 < flying  # measured: 0.001 and 0.489


def test_pwm_outputs_normalize_like_the_allocator(log: FlightLog, ulog: pyulog.ULog) -> None:
    """actuator_outputs (PWM µs, 900 disarmed) normalized agree with actuator_motors to a count."""
    ao = ulog.get_dataset("actuator_outputs").data
    raw = np.stack([ao[f"output[{i}]"] for i in range(4)], axis=1)
    assert raw.min() == 900.0 and raw.max() == 1556.0
    u, units = normalize_outputs(raw)
    assert units == "PWM 1000-2000 µs"
    assert u.min() == 0.0 and np.abs(u - log.motors.u).max() < 0.004  # measured 0.0029
    u01, units01 = normalize_outputs(log.motors.u)
    assert units01 == "normalized 0..1" and np.array_equal(u01, log.motors.u)
    assert normalize_outputs(np.full((3, 4), 50.0)) is None


def test_events(log: FlightLog) -> None:
    texts = [e for _, e in log.events]
    times = [t for t, _ in log.events]
    assert times == sorted(times)
    assert texts.count("armed") == 1 and texts.count("disarmed") == 1
    assert "INFO: [commander] Takeoff detected" in texts  # colour codes and tabs stripped
    assert "INFO: [commander] Ready for takeoff!" in texts
    t_arm, t_takeoff = event_time(log, "armed"), event_time(log, "Takeoff detected")
    assert t_arm == pytest.approx(14.828) and t_takeoff == pytest.approx(16.640)
    assert event_time(log, "mode: AUTO_TAKEOFF") == t_arm
    assert t_takeoff < event_time(log, "mode: AUTO_RTL") < event_time(log, "disarmed")
    assert log.events[0] == (pytest.approx(-0.328), "mode: AUTO_LOITER")  # status before the first state


def test_progress_is_reported() -> None:
    calls: list[float] = []
    read_ulog(str(ULG), progress=calls.append)
    assert calls == sorted(calls) and calls[-1] == 1.0 and len(calls) >= 2


def test_not_a_ulog(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.ulg"
    bad.write_bytes(b"this is not a ULog file\x00\x01\x02" * 20)
    with pytest.raises(ValueError, match="garbage.ulg.*not a readable ULog"):
        read_ulog(bad)
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.ulg"):
        read_ulog(empty)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="nowhere.ulg.*cannot read"):
        read_ulog(tmp_path / "nowhere.ulg")


def test_ulog_without_state_topics(tmp_path: Path) -> None:
    header_only = tmp_path / "header.ulg"
    header_only.write_bytes(ULG.read_bytes()[:3000])  # definitions, no data
    with pytest.raises(ValueError, match="header.ulg.*no vehicle_local_position or vehicle_attitude"):
        read_ulog(header_only)


def test_truncated_log_keeps_what_it_has(tmp_path: Path, log: FlightLog) -> None:
    data = ULG.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    short = read_ulog(cut)
    assert len(short.state) == 179 < len(log.state)  # measured: 17.8 s of 31
    assert short.duration_s == pytest.approx(17.8)
    assert short.counts["vehicle_local_position"] == 181
    assert short.partial_tail == 8  # pyulog drops the cut record without a word
    assert any("cut short" in w for w in short.warnings)
    assert np.array_equal(short.state.p, log.state.p[:179])  # the same samples, just fewer


def test_nan_positions_and_missing_topics(tmp_path: Path) -> None:
    """PX4 publishes NaN before the estimator is valid; older logs lack vehicle_angular_velocity
    and actuator_motors. A rewritten copy of the log has all three."""
    u = pyulog.ULog(str(ULG))
    u.get_dataset("vehicle_local_position").data["x"][:5] = np.nan  # 2 of them precede attitude
    u.data_list[:] = [d for d in u.data_list if d.name not in ("vehicle_angular_velocity", "actuator_motors")]
    path = tmp_path / "old.ulg"
    u.write_ulog(str(path))
    old = read_ulog(path)
    assert len(old.state) == 308 and np.isfinite(old.state.p).all()
    assert any("skipped 3 state samples with NaN position" in w for w in old.warnings)
    assert any("no body rates" in w for w in old.warnings) and not old.state.omega.any()
    assert old.motors.source == "actuator_outputs (PWM 1000-2000 µs)"
    assert 0.4 < old.motors.u.max() < 0.6


def test_corrupt_middle_is_skipped_with_a_warning(tmp_path: Path, log: FlightLog) -> None:
    data = bytearray(ULG.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 200] = b"\xff" * 200
    bad = tmp_path / "scratched.ulg"
    bad.write_bytes(bytes(data))
    scratched = read_ulog(bad)
    assert len(scratched.state) == 306 < len(log.state)  # pyulog resyncs past the damage
    assert any("corrupt" in w for w in scratched.warnings)
    assert scratched.partial_tail == 0  # not claimed after a resync
