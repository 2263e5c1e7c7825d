"""PX4 simulator MAVLink API messages built from the engine's state (pure: no sockets).

HIL_SENSOR (IMU as specific force and rates in body FRD, mag in gauss, baro in hPa),
HIL_GPS (degE7, mm, cm/s), HIL_STATE_QUATERNION (truth, w-x-y-z), plus the estimator-like
LOCAL_POSITION_NED / ATTITUDE_QUATERNION that carry the companion's control state at
float32 precision (the same values as mavio.wire).

Each message has two forms: `*_args` gives the arguments of its pymavlink class, for
the lockstep server to pack straight to bytes (mavio.mavfast, via `lockstep_batch`);
the plain function builds the message object from those same arguments.

These builders give the true values. The raw sensors' noise, bias and quantisation, for
an autopilot's estimator, come from a `sim_bridge.hil_sensors.HilSensors` handed to
`lockstep_batch` (it builds HIL_SENSOR and HIL_GPS through `hil_sensor_fields` and
`hil_gps_fields` below).

Every integer field goes out clamped to its MAVLink type's range (`sat`): a value out of
range (a vehicle climbing away at 400 m/s, a NaN) never raises, it is clamped (NaN → 0)
and counted per message field; `saturation_counts()` reads the counts of this process.
"""

from __future__ import annotations

import math
import os
from typing import Final

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # type: ignore[import-untyped]  # noqa: E402

from mavio.mavfast import codec_for  # noqa: E402
from mavio.wire import StateFields, encode_state  # noqa: E402
from quadmodel import frames  # noqa: E402
from quadmodel.state import Quat, Vec3, VehicleState  # noqa: E402

# Home of the local frame (PX4 SITL's default, Zürich) and the Earth field there (gauss, NED).
HOME_LAT_DEG: Final = 47.397742
HOME_LON_DEG: Final = 8.545594
HOME_ALT_M: Final = 488.0
MAG_NED_GAUSS = (0.21523, 0.00771, 0.42741)

# HIL_SENSOR fields_updated: accel 0b111, gyro 0b111000, mag 0b111000000, baro bits 9, 11, 12
FIELDS_UPDATED: Final = 0b111 | 0b111000 | 0b111000000 | (1 << 9) | (1 << 11) | (1 << 12)


HOME = (HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)
_MAG_ENU_GAUSS = frames.ned_to_enu(MAG_NED_GAUSS)

# the codecs that pack the `*_args` forms (all numeric messages)
HIL_SENSOR: Final = codec_for(mavlink.MAVLINK_MSG_ID_HIL_SENSOR)
HIL_GPS: Final = codec_for(mavlink.MAVLINK_MSG_ID_HIL_GPS)
HIL_STATE_QUATERNION: Final = codec_for(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
LOCAL_POSITION_NED: Final = codec_for(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
ATTITUDE_QUATERNION: Final = codec_for(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


# integer ranges of the MAVLink types
I16, U16, I32, U32, U8 = (-32768, 32767), (0, 65535), (-(2**31), 2**31 - 1), (0, 2**32 - 1), (0, 255)
U16_KNOWN = (0, 65534)  # a uint16 whose UINT16_MAX means "unknown" (HIL_GPS eph, epv, vel)
# the same bounds as plain constants: the per-interval builders pass them directly (compiled, a
# call spread from a tuple goes through the generic calling path, ~10× the cost of the call)
I16_LO: Final = -32768
I16_HI: Final = 32767
I32_LO: Final = -(2**31)
I32_HI: Final = 2**31 - 1
U16K_LO: Final = 0
U16K_HI: Final = 65534
U32_LO: Final = 0
U32_HI: Final = 2**32 - 1
U8_LO: Final = 0
U8_HI: Final = 255

_SATURATED: dict[str, int] = {}  # "MESSAGE.field" → values clamped so far in this process


def sat(x: float, lo: int, hi: int, key: str) -> int:
    """x rounded to an integer of [lo, hi]. Out of range it is clamped (NaN: 0) and counted
    under key; in range the result is int(round(x)), as the unit conversions give it."""
    if x >= lo and x <= hi:  # NaN fails both
        return int(round(x))
    _SATURATED[key] = _SATURATED.get(key, 0) + 1
    return lo if x < lo else hi if x > hi else 0


def sat_int(n: int, lo: int, hi: int, key: str) -> int:
    """An integer clamped to [lo, hi], counted when it had to be."""
    if lo <= n <= hi:
        return n
    _SATURATED[key] = _SATURATED.get(key, 0) + 1
    return lo if n < lo else hi


def saturation_counts() -> dict[str, int]:
    """How many values each integer field ("HIL_GPS.vd", …) had clamped in this process,
    only the fields that had any."""
    return dict(_SATURATED)


def reset_saturation_counts() -> None:
    _SATURATED.clear()


def local_to_global(p_enu: tuple[float, float, float]) -> tuple[float, float, float]:
    """ENU metres about the simulator's home → (lat deg, lon deg, alt m AMSL)."""
    return frames.local_enu_to_global(p_enu, HOME)


def pressure_pa(alt_amsl_m: float) -> float:
    """ISA barometric pressure (the troposphere's formula; 0 above its reach, ≈ 44 km)."""
    base = 1.0 - 2.25577e-5 * alt_amsl_m
    return 101325.0 * (base if base > 0.0 else 0.0) ** 5.25588


def pressure_altitude_m(p_pa: float) -> float:
    """The inverse of pressure_pa: the ISA altitude of a pressure (m AMSL)."""
    return (1.0 - (p_pa / 101325.0 if p_pa > 0.0 else 0.0) ** (1.0 / 5.25588)) / 2.25577e-5


def hil_sensor(time_usec: int, q_enu_flu, omega_flu, acc_world_enu, alt_amsl_m: float, g: float):
    """IMU from the truth: specific force f = Rᵀ(a + g e3) and rates, in body FRD."""
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_args(time_usec, q_enu_flu, omega_flu, acc_world_enu,
                                                                alt_amsl_m, g))  # fmt: skip


def imu_truth(q_enu_flu: Quat, omega_flu: Vec3, acc_world_enu: Vec3, g: float) -> tuple[Vec3, Vec3, Vec3]:
    """The true (specific force, rates, magnetic field), body FRD (m/s², rad/s, gauss)."""
    qc = frames.quat_conj(q_enu_flu)
    f_flu = frames.quat_rotate(qc, (acc_world_enu[0], acc_world_enu[1], acc_world_enu[2] + g))
    mag_flu = frames.quat_rotate(qc, _MAG_ENU_GAUSS)
    return frames.flu_to_frd(f_flu), frames.flu_to_frd(omega_flu), frames.flu_to_frd(mag_flu)


def hil_sensor_fields(time_usec: int, f_frd, w_frd, mag_frd, p_hpa: float, alt_amsl_m: float,
                      temp_c: float) -> tuple:  # fmt: skip
    """HIL_SENSOR's arguments from its values (all float fields: nothing to saturate)."""
    return (time_usec, f_frd[0], f_frd[1], f_frd[2], w_frd[0], w_frd[1], w_frd[2], mag_frd[0], mag_frd[1],
            mag_frd[2], p_hpa, 0.0, alt_amsl_m, temp_c, FIELDS_UPDATED, 0)


def hil_sensor_args(time_usec: int, q_enu_flu: Quat, omega_flu: Vec3, acc_world_enu: Vec3, alt_amsl_m: float,
                    g: float) -> tuple:  # fmt: skip
    f_frd, w_frd, mag_frd = imu_truth(q_enu_flu, omega_flu, acc_world_enu, g)
    p_hpa = frames.pa_to_hpa(pressure_pa(alt_amsl_m))
    return hil_sensor_fields(time_usec, f_frd, w_frd, mag_frd, p_hpa, alt_amsl_m, 15.0)


def hil_gps(time_usec: int, p_enu, v_enu) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_hil_gps_message(*hil_gps_args(time_usec, p_enu, v_enu))


def hil_gps_args(time_usec: int, p_enu: Vec3, v_enu: Vec3) -> tuple:
    return hil_gps_fields(time_usec, p_enu, frames.enu_to_ned(v_enu), 1.0, 1.0, 10)


def hil_gps_fields(time_usec: int, p_enu: Vec3, v_ned: Vec3, eph_m: float, epv_m: float, satellites: int) -> tuple:
    """HIL_GPS's arguments (a 3D fix) from a position (ENU about home), a NED velocity and
    the accuracies it reports; every integer saturated."""
    lat, lon, alt = local_to_global(p_enu)
    vn, ve, vd = v_ned
    speed = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000 if speed > 0.05 else 65535
    return (
        time_usec, 3,
        sat(lat * 1e7, I32_LO, I32_HI, "HIL_GPS.lat"), sat(lon * 1e7, I32_LO, I32_HI, "HIL_GPS.lon"),
        sat(alt * 1000.0, I32_LO, I32_HI, "HIL_GPS.alt"), sat(eph_m * 100.0, U16K_LO, U16K_HI, "HIL_GPS.eph"),
        sat(epv_m * 100.0, U16K_LO, U16K_HI, "HIL_GPS.epv"), sat(speed * 100.0, U16K_LO, U16K_HI, "HIL_GPS.vel"),
        sat(vn * 100.0, I16_LO, I16_HI, "HIL_GPS.vn"), sat(ve * 100.0, I16_LO, I16_HI, "HIL_GPS.ve"),
        sat(vd * 100.0, I16_LO, I16_HI, "HIL_GPS.vd"),
        cog, sat_int(satellites, U8_LO, U8_HI, "HIL_GPS.satellites_visible"), 0, 0,
    )  # fmt: skip


def hil_state_quaternion(time_usec: int, p_enu, v_enu, q_enu_flu, omega_flu, acc_world_enu) -> mavlink.MAVLink_message:
    """The truth, as PX4's simulator API defines it (attitude w-x-y-z, FRD in NED)."""
    args = hil_state_quaternion_args(time_usec, p_enu, v_enu, q_enu_flu, omega_flu, acc_world_enu)
    return mavlink.MAVLink_hil_state_quaternion_message(*args)


def hil_state_quaternion_args(time_usec: int, p_enu: Vec3, v_enu: Vec3, q_enu_flu: Quat, omega_flu: Vec3,
                              acc_world_enu: Vec3) -> tuple:  # fmt: skip
    q = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    w = frames.flu_to_frd(omega_flu)
    lat, lon, alt = local_to_global(p_enu)
    vn, ve, vd = frames.enu_to_ned(v_enu)
    an, ae, ad = frames.enu_to_ned(acc_world_enu)
    mg = 1000.0 / frames.G0
    return (
        time_usec, list(q), w[0], w[1], w[2],
        sat(lat * 1e7, I32_LO, I32_HI, "HIL_STATE_QUATERNION.lat"),
        sat(lon * 1e7, I32_LO, I32_HI, "HIL_STATE_QUATERNION.lon"),
        sat(alt * 1000.0, I32_LO, I32_HI, "HIL_STATE_QUATERNION.alt"),
        sat(vn * 100.0, I16_LO, I16_HI, "HIL_STATE_QUATERNION.vx"),
        sat(ve * 100.0, I16_LO, I16_HI, "HIL_STATE_QUATERNION.vy"),
        sat(vd * 100.0, I16_LO, I16_HI, "HIL_STATE_QUATERNION.vz"), 0, 0,
        sat(an * mg, I16_LO, I16_HI, "HIL_STATE_QUATERNION.xacc"),
        sat(ae * mg, I16_LO, I16_HI, "HIL_STATE_QUATERNION.yacc"),
        sat(ad * mg, I16_LO, I16_HI, "HIL_STATE_QUATERNION.zacc"),
    )  # fmt: skip


def local_position_ned(f: StateFields) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_local_position_ned_message(*local_position_ned_args(f))


def local_position_ned_args(f: StateFields) -> tuple:
    n = f.ned
    return (sat_int(f.time_usec // 1000, U32_LO, U32_HI, "LOCAL_POSITION_NED.time_boot_ms"), n[0], n[1], n[2], n[3],
            n[4], n[5])  # fmt: skip


def attitude_quaternion(f: StateFields) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_attitude_quaternion_message(*attitude_quaternion_args(f))


def attitude_quaternion_args(f: StateFields) -> tuple:
    n = f.ned
    return (sat_int(f.time_usec // 1000, U32_LO, U32_HI, "ATTITUDE_QUATERNION.time_boot_ms"), n[6], n[7], n[8], n[9],
            n[10], n[11], n[12], [0.0, 0.0, 0.0, 0.0])  # fmt: skip


def acceleration(v, v_prev, dt: float) -> tuple[float, float, float]:
    """The world acceleration over the last interval, from two velocities dt apart."""
    return ((v[0] - v_prev[0]) / dt, (v[1] - v_prev[1]) / dt, (v[2] - v_prev[2]) / dt)


def lockstep_batch(time_usec: int, truth: VehicleState, measured: VehicleState, acc_world_enu: Vec3, g: float,
                   gps: bool, sensors=None):  # fmt: skip
    """One lockstep interval's batch as (codec, message arguments): HIL_SENSOR, HIL_GPS
    (when `gps`), the measured state as LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the truth as HIL_STATE_QUATERNION, which closes the batch. With `sensors` (a
    sim_bridge.hil_sensors.HilSensors) HIL_SENSOR and HIL_GPS carry its noise, bias and
    quantisation (each call draws: one call per interval); without, the true values."""
    tr = truth
    if sensors is None:
        batch: list = [(HIL_SENSOR, hil_sensor_args(time_usec, tr.q, tr.omega, acc_world_enu, HOME_ALT_M + tr.p[2],
                                                    g))]  # fmt: skip
        if gps:
            batch.append((HIL_GPS, hil_gps_args(time_usec, tr.p, tr.v)))
    else:
        batch = [(HIL_SENSOR, sensors.hil_sensor_args(time_usec, tr, acc_world_enu, g))]
        if gps:
            batch.append((HIL_GPS, sensors.hil_gps_args(time_usec, tr)))
    fields = encode_state(measured, time_usec)
    batch.append((LOCAL_POSITION_NED, local_position_ned_args(fields)))
    batch.append((ATTITUDE_QUATERNION, attitude_quaternion_args(fields)))
    batch.append((HIL_STATE_QUATERNION, hil_state_quaternion_args(time_usec, tr.p, tr.v, tr.q, tr.omega,
                                                                  acc_world_enu)))  # fmt: skip
    return batch
