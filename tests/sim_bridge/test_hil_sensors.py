"""The raw sensors sim-bridge gives an autopilot (sim_bridge/hil_sensors.py), the ground
contact an IMU sees at touchdown (quadmodel/dynamics.py), integer saturation in every
message built (sim_bridge/px4_api.py, vehicle_face.py), and the vehicle face's identity."""

from __future__ import annotations

import math
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mavio.link import mavlink
from quadmodel.dynamics import GEAR_DAMPING, PlantState, QuadrotorPlant
from quadmodel.faults import DisturbanceSchedule, FaultSchedule
from quadmodel.mission import Sensors
from quadmodel.schema import ConfigError, load_mission
from quadmodel.state import VehicleState
from sim_bridge import px4_api
from sim_bridge.batch import BatchPlant
from sim_bridge.engine import SimEngine
from sim_bridge.hil_sensors import HilSensors
from sim_bridge.vehicle_face import TRUTH_COMPONENT, VehicleFace

ROOT = Path(__file__).resolve().parents[2]
REALISTIC = ROOT / "configs" / "missions" / "paper-realistic.toml"
DT = 0.004  # 250 Hz, the realistic mission's lockstep interval
G = 9.81
LEVEL = (1.0, 0.0, 0.0, 0.0)


def rest(t: float = 0.0, p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(t, p, v, LEVEL, (0.0, 0.0, 0.0))


def samples(hs: HilSensors, n: int, state=rest) -> np.ndarray:
    """n HIL_SENSOR argument tuples of a vehicle at rest, as rows of floats."""
    return np.array([hs.hil_sensor_args(k * 4000, state(k * DT), (0.0, 0.0, 0.0), G)[1:14] for k in range(n)])


# --- noise, bias, quantisation ------------------------------------------------------------


def test_imu_noise_is_in_a_pixhawk_class_range_and_the_resting_accel_reads_plus_g():
    hs = HilSensors(Sensors(), seed=1, imu_dt=DT)
    s = samples(hs, 5000)
    acc, gyro, mag, p_hpa, alt = s[:, 0:3], s[:, 3:6], s[:, 6:9], s[:, 9], s[:, 11]
    assert abs(acc[:, 2].mean() + G) < 0.1  # FRD z: specific force +g up, i.e. −9.81
    assert np.all(np.abs(acc[:, :2].mean(axis=0)) < 0.1)
    # white σ per sample from the first differences (the biases walk far slower)
    sd = np.diff(s, axis=0).std(axis=0) / math.sqrt(2.0)
    assert np.all((0.03 <= sd[0:3]) & (sd[0:3] <= 0.05)), sd[0:3]
    assert np.all((0.003 <= sd[3:6]) & (sd[3:6] <= 0.005)), sd[3:6]
    assert np.all((0.002 <= sd[6:9]) & (sd[6:9] <= 0.005)), sd[6:9]
    alt_sd = np.diff(alt).std() / math.sqrt(2.0)
    assert 0.05 <= alt_sd <= 0.1, alt_sd
    # pressure altitude and pressure agree; the pressure is ISA's at home within the drift
    assert np.allclose([px4_api.pressure_altitude_m(p * 100.0) for p in p_hpa[:50]], alt[:50], atol=0.02)
    assert abs(alt.mean() - px4_api.HOME_ALT_M) < 0.5
    assert np.all(np.abs(gyro.mean(axis=0)) < 0.01) and np.all(np.abs(mag.std(axis=0)) < 0.01)


def test_quantised_to_a_16_bit_imu_and_never_stale():
    cfg = Sensors()
    hs = HilSensors(cfg, seed=3, imu_dt=DT)
    s = samples(hs, 2000)
    for cols, lsb in ((slice(0, 3), hs.accel_lsb), (slice(3, 6), hs.gyro_lsb),
                      (slice(6, 9), cfg.mag_resolution_gauss)):  # fmt: skip
        steps = s[:, cols] / lsb
        assert np.abs(steps - np.round(steps)).max() < 1e-6
    assert hs.accel_lsb == pytest.approx(2 * 16 * 9.80665 / 65536) and hs.gyro_lsb == pytest.approx(
        2 * math.radians(2000) / 65536
    )
    pa = s[:, 9] * 100.0 / cfg.baro_resolution_pa
    assert np.abs(pa - np.round(pa)).max() < 1e-6
    # PX4 flags a sensor whose value repeats over many samples: no run of equal values here
    for col in (6, 7, 8, 9, 12):
        same = np.diff(s[:, col]) == 0.0
        run = max((len(r) for r in "".join("1" if x else "0" for x in same).split("0")), default=0)
        assert run < 8, (col, run)
    # an accelerometer clips at its full scale
    hit = hs.hil_sensor_args(0, rest(), (0.0, 0.0, 400.0), G)
    assert hit[3] == pytest.approx(-hs.accel_range, abs=hs.accel_lsb)


def test_gps_noise_drift_and_reported_accuracy():
    hs = HilSensors(Sensors(), seed=4, imu_dt=DT)
    rows = [hs.hil_gps_args(k * 100_000, rest(k * 0.1)) for k in range(3000)]  # 300 s at 10 Hz
    lat0 = px4_api.HOME_LAT_DEG * 1e7
    north = (np.array([r[2] for r in rows]) - lat0) * 1e-7 * math.pi / 180 * 6378137.0
    alt = np.array([r[4] for r in rows]) * 1e-3 - px4_api.HOME_ALT_M
    vel = np.array([r[8:11] for r in rows]) * 0.01
    assert 0.1 <= north.std() <= 0.6 and abs(north.mean()) < 1.0  # white 0.1 m + drift 0.3 m (τ 300 s)
    assert 0.07 <= np.diff(north).std() / math.sqrt(2) <= 0.15  # the white part, sample to sample
    assert 0.15 <= alt.std() <= 1.0
    assert np.all((0.04 <= vel.std(axis=0)) & (vel.std(axis=0) <= 0.1))
    eph, epv, sats = (np.array([r[i] for r in rows]) for i in (5, 6, 12))
    assert 15 <= eph.min() and eph.max() <= 80 and eph.std() > 1  # cm, about the 0.45 m it makes
    assert 15 <= epv.min() and epv.max() <= 80
    assert 5 <= sats.min() and sats.max() <= 19 and len(set(sats.tolist())) > 2
    assert all(r[1] == 3 for r in rows)  # 3D fix


def test_seeded_bit_for_bit_and_apart_from_the_estimator_noise():
    a, b, c = (HilSensors(Sensors(), seed=s, imu_dt=DT) for s in (7, 7, 8))
    for k in range(300):
        st = rest(k * DT, p=(0.1 * k, 0.0, 2.0), v=(1.0, 0.5, -0.2))
        ra, rb, rc = (h.hil_sensor_args(k * 4000, st, (0.1, 0.0, 0.0), G) for h in (a, b, c))
        assert ra == rb and ra != rc
        if k % 25 == 0:
            ga, gb = a.hil_gps_args(k * 4000, st), b.hil_gps_args(k * 4000, st)
            assert ga == gb and ga != c.hil_gps_args(k * 4000, st)
    # the companion's estimator noise (NoisySensor, same mission seed) draws the same values
    ms = load_mission(REALISTIC)
    e1, e2 = SimEngine.for_rate(ms, 250.0), SimEngine.for_rate(ms, 250.0)
    hs = HilSensors.for_mission(ms, e2.interval_us * 1e-6)
    assert hs is not None
    for k in range(200):
        m1 = e1.measured()
        hs.hil_sensor_args(k * 4000, e2.truth(), (0.0, 0.0, 0.0), G)
        assert e2.measured() == m1


def test_sensors_section_parses_and_rejects_bad_values_in_one_line(tmp_path):
    base = REALISTIC.read_text().replace('"../', f'"{REALISTIC.parent}/../')
    p = tmp_path / "m.toml"
    p.write_text(base + "\n[sensors]\naccel_noise_density = 0.004\nimu_bits = 14\nenabled = true\n")
    ms = load_mission(p)
    assert ms.sensors.accel_noise_density == 0.004 and ms.sensors.imu_bits == 14
    assert load_mission(REALISTIC).sensors == Sensors()
    p.write_text(base + "\n[sensors]\nenabled = false\n")
    assert HilSensors.for_mission(load_mission(p), DT) is None
    for bad, why in (("accel_noise_density = -1.0", "sensors.accel_noise_density: must be ≥ 0"),
                     ("imu_bits = 40", "sensors.imu_bits: must be between 8 and 32"),
                     ("gps_satellites = 2.5", "sensors.gps_satellites: must be an integer"),
                     ("baro_drift_tau_s = 0.0", "sensors.baro_drift_tau_s: must be > 0"),
                     ("enabled = 1", "sensors.enabled: must be true or false"),
                     ("mag_noise = 0.1", "sensors.mag_noise: unknown key")):  # fmt: skip
        p.write_text(base + f"\n[sensors]\n{bad}\n")
        with pytest.raises(ConfigError) as e:
            load_mission(p)
        assert why in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_the_batch_packs_to_the_bytes_pymavlink_reads():
    ms = load_mission(REALISTIC)
    hs = HilSensors.for_mission(ms, DT)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    st = rest(p=(1.0, 2.0, 3.0), v=(0.3, -0.2, 0.1))
    batch = px4_api.lockstep_batch(100_000, st, st, (0.0, 0.0, 0.0), G, True, sensors=hs)
    assert [c.name for c, _ in batch] == ["HIL_SENSOR", "HIL_GPS", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION",
                                          "HIL_STATE_QUATERNION"]  # fmt: skip
    for codec, args in batch[:2]:
        got = ref.decode(bytearray(codec.frame_args(args, 0, 1, 1)))
        want = codec.cls(*args)
        for name in want.fieldnames:
            w = getattr(want, name)
            assert getattr(got, name) == pytest.approx(w, rel=1e-6), name


# --- ground contact -----------------------------------------------------------------------


def _touchdown(plant: QuadrotorPlant, s: PlantState, thrust, n: int):
    """Fly n lockstep intervals (4 physics steps of 1 ms) with thrust(k) per motor; returns
    the noise-free HIL_SENSOR z specific force per interval, heights and impacts."""
    fz, z, impacts, v_prev = [], [], [], s.x[3:6]
    for k in range(n):
        s, hits, _ = plant.advance(s, [thrust(k)] * 4, 1e-3, 4, 4 * k, FaultSchedule(), DisturbanceSchedule())
        impacts += hits
        v = s.x[3:6]
        acc = px4_api.acceleration(v, v_prev, DT)
        v_prev = v
        q = (s.x[6], s.x[7], s.x[8], s.x[9])
        fz.append(px4_api.hil_sensor_args(0, q, tuple(s.x[10:13]), acc, 488.0, G)[3])
        z.append(s.x[2])
    return np.array(fz), np.array(z), impacts, s


@pytest.mark.parametrize("descent", [0.3, 0.7, 1.5])
def test_a_gentle_touchdown_is_a_bump_not_a_spike_and_the_vehicle_then_rests_at_plus_g(descent):
    """PX4 lands at 0.7 m/s (MPC_LAND_SPEED). The old dead stop gave a one-sample spike of
    v/interval (175 m/s² from 0.7 m/s at 250 Hz); the gear spreads it: no sample further
    than c·v + 1 m/s² from +g (1.8 g over it from 0.7 m/s), no sample standing off its
    neighbours by a tenth of that, and once settled the vehicle reads +g at z = 0, steady."""
    ms = load_mission(REALISTIC)
    P = ms.vehicle
    plant = QuadrotorPlant(P)
    hover = P.m * P.g / 4
    s = PlantState.at_rest((0.0, 0.0, 0.1))
    s.x[5] = -descent
    s.f = [0.97 * hover] * 4
    fz, z, impacts, s = _touchdown(plant, s, lambda k: hover * (0.97 if k < 150 else 0.2), 1500)
    assert len(impacts) == 1 and impacts[0][1] == pytest.approx(descent, rel=0.3)
    bound = GEAR_DAMPING * impacts[0][1] + 1.0
    assert np.abs(fz + G).max() < bound, (np.abs(fz + G).max(), bound)
    # a one-sample spike stands off both its neighbours on one side (by v/interval, 175 m/s²
    # from 0.7 m/s, in the old model); the gear's bump rises over a sample or two and decays
    # over a second
    d1, d2 = fz[1:-1] - fz[:-2], fz[1:-1] - fz[2:]
    spike = np.where(d1 * d2 > 0.0, np.minimum(np.abs(d1), np.abs(d2)), 0.0)
    assert spike.max() < 0.1 * bound, spike.max()
    assert -0.06 < z.min() < 0.0  # the gear compresses a few centimetres at most
    assert s.landed and s.x[2] == 0.0 and s.x[3:6] == [0.0, 0.0, 0.0]
    settled = int(np.flatnonzero(z != 0.0).max()) + 1
    assert settled * DT < 6.0  # still within a few seconds of the touchdown
    assert np.abs(fz[settled + 1 :] + G).max() < 1e-12  # resting: +g up, steady (noise comes from HilSensors only)


def test_at_hover_thrust_the_gear_gives_back_little():
    """Nothing holds a vehicle whose thrust equals its weight on the ground: the gear's
    return leaves it rising, at an eighth of the touchdown speed at most (restitution)."""
    ms = load_mission(REALISTIC)
    P = ms.vehicle
    hover = P.m * P.g / 4
    s = PlantState.at_rest((0.0, 0.0, 0.05))
    s.x[5] = -0.7
    s.f = [hover] * 4
    plant = QuadrotorPlant(P)
    v_up = 0.0
    for k in range(200):
        s, _, _ = plant.advance(s, [hover] * 4, 1e-3, 4, 4 * k, FaultSchedule(), DisturbanceSchedule())
        v_up = max(v_up, s.x[5])
    assert 0.0 < v_up < 0.7 / 8


def test_a_crash_still_stops_dead_and_a_resting_vehicle_lifts_off_as_before():
    ms = load_mission(REALISTIC)
    P = ms.vehicle
    plant = QuadrotorPlant(P)
    s = PlantState.at_rest((0.0, 0.0, 0.05))
    s.x[5] = -4.0
    _, z, impacts, s = _touchdown(plant, s, lambda k: 0.0, 20)
    assert len(impacts) == 1 and impacts[0][1] > 3.9 and s.landed and z.min() == 0.0
    hover = P.m * P.g / 4
    fz, z, impacts, s = _touchdown(plant, PlantState.at_rest(), lambda k: hover * (0.5 if k < 50 else 1.2), 100)
    assert np.abs(fz[:50] + G).max() < 1e-12 and np.all(z[:50] == 0.0) and z[-1] > 0.0 and not impacts


def test_the_batch_plant_touches_down_bit_for_bit_like_the_single_one():
    ms = load_mission(REALISTIC)
    mss = [replace(ms, start=(0.0, 0.0, h), faults=FaultSchedule(), disturbances=DisturbanceSchedule())
           for h in (0.02, 0.1, 2.0)]  # fmt: skip
    hover = ms.vehicle.m * ms.vehicle.g / 4
    thrust = [0.4 * hover, 0.8 * hover, 0.3 * hover]
    bp = BatchPlant(mss, 4)
    plant = QuadrotorPlant(ms.vehicle)
    singles = [PlantState.at_rest(m.start) for m in mss]
    impacts: list[list] = [[] for _ in mss]
    for k in range(1250):  # 5 s: touch down, settle on the gear
        bp.step([np.array(thrust)] * 4)
        for i, m in enumerate(mss):
            singles[i], hits, _ = plant.advance(singles[i], [thrust[i]] * 4, 1e-3, 4, 4 * k, m.faults,
                                                m.disturbances)  # fmt: skip
            impacts[i] += hits
            assert [float(c[i]) for c in bp.x] == singles[i].x, (k, i)
            assert bool(bp.landed[i]) == singles[i].landed
    assert bp.impacts == impacts and all(len(i) == 1 for i in impacts)
    assert 1.5 < impacts[2][0][1] and all(s.landed for s in singles)  # 2 m: a crash; the others the gear


# --- saturation ---------------------------------------------------------------------------


def test_a_vehicle_16_km_up_at_300_m_s_packs_and_the_clamps_are_counted():
    """The issue's vehicle climbing away: every message still packs; each clamped value counts."""
    px4_api.reset_saturation_counts()
    hs = HilSensors(Sensors(), seed=1, imu_dt=DT)
    st = VehicleState(100.0, (3000.0, 2000.0, 16000.0), (300.0, 0.0, 400.0), LEVEL, (0.0, 0.0, 0.0))
    for us, acc in ((0, (0.0, 0.0, 50.0)), (100_000, (0.0, 0.0, 400.0))):
        for sensors in (None, hs):
            batch = px4_api.lockstep_batch(us, st, st, acc, G, True, sensors=sensors)
            frames = [codec.frame_args(args, 0, 1, 1) for codec, args in batch]
            assert len(frames) == 5
    counts = px4_api.saturation_counts()
    assert counts["HIL_GPS.vd"] == 4 and counts["HIL_STATE_QUATERNION.vz"] == 4
    assert counts["HIL_STATE_QUATERNION.zacc"] == 2  # 400 m/s² is 40.8 g > 32.767 g
    gps = dict(zip(mavlink.MAVLink_hil_gps_message.fieldnames, px4_api.hil_gps_args(0, st.p, st.v), strict=True))
    assert gps["vd"] == -32768 and gps["ve"] == 30000 and gps["vn"] == 0 and gps["alt"] == 16_488_000
    # nothing finite or not is an error: NaN and inf clamp (NaN to 0) and count
    px4_api.reset_saturation_counts()
    bad = VehicleState(0.0, (math.nan, math.inf, -math.inf), (math.nan, 1e9, -1e9), LEVEL, (0.0, 0.0, 0.0))
    for codec, args in px4_api.lockstep_batch(0, bad, st, (math.nan, 0.0, 0.0), G, True, sensors=hs):
        codec.frame_args(args, 0, 1, 1)
    counts = px4_api.saturation_counts()
    assert counts["HIL_GPS.lat"] == 1 and counts["HIL_GPS.vel"] == 1 and counts["HIL_STATE_QUATERNION.lon"] == 1
    assert px4_api.sat(math.nan, -5, 5, "x") == 0 and px4_api.sat(4.4, -5, 5, "x") == 4
    assert px4_api.pressure_pa(50_000.0) == 0.0  # above the formula's reach: no complex number


def test_the_vehicle_face_saturates_its_telemetry(face_rx):
    rx, addr = face_rx
    px4_api.reset_saturation_counts()
    face = VehicleFace(addr)
    try:
        st = VehicleState(0.0, (0.0, 0.0, 3e6), (400.0, math.nan, 0.0), LEVEL, (0.0, 0.0, 0.0))
        face.tick(0, st, (1.0, 1.0, 1.0, 1.0), True)
        face.tick(100_000, VehicleState(0.0, (0.0, 0.0, 1.0), (0.0,) * 3, (math.nan,) * 4, (0.0,) * 3),
                  (1.0,) * 4, True)  # fmt: skip
    finally:
        face.close()
    c = px4_api.saturation_counts()
    assert c["GLOBAL_POSITION_INT.vx"] == 1 and c["GLOBAL_POSITION_INT.vy"] == 1
    assert c["GLOBAL_POSITION_INT.relative_alt"] == 1 and c["GLOBAL_POSITION_INT.hdg"] == 1


# --- the vehicle face's identity ------------------------------------------------------------


@pytest.fixture
def face_rx():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    yield rx, rx.getsockname()
    rx.close()


def _received(rx) -> list:
    parser = mavlink.MAVLink(None)
    out = []
    while True:
        try:
            data = rx.recv(65535)
        except TimeoutError:
            return out
        out += parser.parse_buffer(data) or []


def _fly_face(face: VehicleFace, seconds: float = 2.0) -> None:
    st = rest(p=(1.0, 2.0, 3.0))
    for k in range(int(seconds * 250)):
        face.tick(k * 4000, st, (0.7, 0.5, 0.8, 0.5), True)


def test_without_an_autopilot_the_face_is_the_px4_vehicle(face_rx):
    rx, addr = face_rx
    face = VehicleFace(addr)
    try:
        _fly_face(face)
    finally:
        face.close()
    msgs = _received(rx)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(1, 1)}
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and all(h.type == mavlink.MAV_TYPE_QUADROTOR and h.autopilot == mavlink.MAV_AUTOPILOT_PX4 for h in hb)
    assert {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT"} <= {
        m.get_type() for m in msgs
    }


def test_beside_an_attached_autopilot_the_face_is_only_a_truth_component(face_rx):
    """PX4 SITL instance 2 is system 3: the face joins it as component 25, no vehicle."""
    rx, addr = face_rx
    face = VehicleFace(addr, autopilot_attached=True, system=3)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        # a ground station asks everyone for AUTOPILOT_VERSION: only the autopilot answers
        req = mavlink.MAVLink_command_long_message(3, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        tx.sendto(req.pack(gcs), ("127.0.0.1", face.ep.port))
        _fly_face(face)
        ask = mavlink.MAVLink_command_long_message(3, TRUTH_COMPONENT, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0,
                                                   0, 0, 0, 0)  # fmt: skip
        tx.sendto(ask.pack(gcs), ("127.0.0.1", face.ep.port))
        _fly_face(face, 0.2)
    finally:
        face.close()
        tx.close()
    msgs = _received(rx)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(3, TRUTH_COMPONENT)}
    _check_truth_component(msgs, face)


def test_a_face_told_of_the_autopilot_late_switches_identity(face_rx):
    """The server learns PX4's system id from its first HEARTBEAT: attach() then."""
    rx, addr = face_rx
    face = VehicleFace(addr)
    try:
        _fly_face(face, 1.0)
        before = _received(rx)
        face.attach(3)
        face.next_slow = face.next_fast = 0
        _fly_face(face, 1.0)
    finally:
        face.close()
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in before} == {(1, 1)}
    after = _received(rx)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in after} == {(3, TRUTH_COMPONENT)}
    assert {m.get_type() for m in after} == {"HEARTBEAT", "NAMED_VALUE_FLOAT"}


def _check_truth_component(msgs, face):
    kinds = {m.get_type() for m in msgs}
    assert kinds == {"HEARTBEAT", "NAMED_VALUE_FLOAT", "COMMAND_ACK"}, kinds
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert all(h.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and h.autopilot == mavlink.MAV_AUTOPILOT_INVALID
               for h in hb)  # fmt: skip
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    names = {m.name for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert names == {"RHOT1", "RHOT2", "RHOT3", "RHOT4"}
    assert face.requests == 0
