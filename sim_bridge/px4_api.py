"""PX4 simulator MAVLink API messages built from the engine's state (pure: no sockets).

HIL_SENSOR (IMU as specific force and rates in body FRD, mag in gauss, baro in hPa),
HIL_GPS (degE7, mm, cm/s), HIL_STATE_QUATERNION (truth, w-x-y-z), plus the estimator-like
LOCAL_POSITION_NED / ATTITUDE_QUATERNION that carry the companion's control state at
float32 precision (the same values as companion.wire).

Each message has two forms: `*_args` gives the arguments of its pymavlink class, for
the lockstep server to pack straight to bytes (companion.mavfast, via `lockstep_batch`);
the plain function builds the message object from those same arguments.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # type: ignore[import-untyped]  # noqa: E402

from companion import frames  # noqa: E402
from companion.mavfast import codec_for  # noqa: E402
from companion.state import VehicleState  # noqa: E402
from companion.wire import StateFields, encode_state  # noqa: E402

# Home of the local frame (PX4 SITL's default, Zürich) and the Earth field there (gauss, NED).
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0
MAG_NED_GAUSS = (0.21523, 0.00771, 0.42741)

# HIL_SENSOR fields_updated: accel 0b111, gyro 0b111000, mag 0b111000000, baro bits 9, 11, 12
FIELDS_UPDATED = 0b111 | 0b111000 | 0b111000000 | (1 << 9) | (1 << 11) | (1 << 12)


HOME = (HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)
_MAG_ENU_GAUSS = frames.ned_to_enu(MAG_NED_GAUSS)

# the codecs that pack the `*_args` forms (all numeric messages)
HIL_SENSOR = codec_for(mavlink.MAVLINK_MSG_ID_HIL_SENSOR)
HIL_GPS = codec_for(mavlink.MAVLINK_MSG_ID_HIL_GPS)
HIL_STATE_QUATERNION = codec_for(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
LOCAL_POSITION_NED = codec_for(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
ATTITUDE_QUATERNION = codec_for(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


def local_to_global(p_enu: tuple[float, float, float]) -> tuple[float, float, float]:
    """ENU metres about the simulator's home → (lat deg, lon deg, alt m AMSL)."""
    return frames.local_enu_to_global(p_enu, HOME)


def pressure_pa(alt_amsl_m: float) -> float:
    """ISA barometric pressure (troposphere)."""
    return 101325.0 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def hil_sensor(time_usec: int, q_enu_flu, omega_flu, acc_world_enu, alt_amsl_m: float, g: float):
    """IMU from the truth: specific force f = Rᵀ(a + g e3) and rates, in body FRD."""
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_args(time_usec, q_enu_flu, omega_flu, acc_world_enu,
                                                                alt_amsl_m, g))  # fmt: skip


def hil_sensor_args(time_usec: int, q_enu_flu, omega_flu, acc_world_enu, alt_amsl_m: float, g: float) -> tuple:
    qc = frames.quat_conj(q_enu_flu)
    f_flu = frames.quat_rotate(qc, (acc_world_enu[0], acc_world_enu[1], acc_world_enu[2] + g))
    f_frd = frames.flu_to_frd(f_flu)
    w_frd = frames.flu_to_frd(omega_flu)
    mag_flu = frames.quat_rotate(qc, _MAG_ENU_GAUSS)
    mag_frd = frames.flu_to_frd(mag_flu)
    p_hpa = frames.pa_to_hpa(pressure_pa(alt_amsl_m))
    return (time_usec, *f_frd, *w_frd, *mag_frd, p_hpa, 0.0, alt_amsl_m, 15.0, FIELDS_UPDATED, 0)


def hil_gps(time_usec: int, p_enu, v_enu) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_hil_gps_message(*hil_gps_args(time_usec, p_enu, v_enu))


def hil_gps_args(time_usec: int, p_enu, v_enu) -> tuple:
    lat, lon, alt = local_to_global(p_enu)
    vn, ve, vd = frames.enu_to_ned(v_enu)
    speed = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) if speed > 0.05 else 65535
    return (
        time_usec, 3, frames.deg_to_degE7(lat), frames.deg_to_degE7(lon), frames.m_to_mm(alt), 100, 100,
        frames.mps_to_cmps(speed), frames.mps_to_cmps(vn), frames.mps_to_cmps(ve), frames.mps_to_cmps(vd),
        cog, 10, 0, 0,
    )  # fmt: skip


def _i16(x: int) -> int:
    return max(-32768, min(32767, x))


def hil_state_quaternion(time_usec: int, p_enu, v_enu, q_enu_flu, omega_flu, acc_world_enu) -> mavlink.MAVLink_message:
    """The truth, as PX4's simulator API defines it (attitude w-x-y-z, FRD in NED)."""
    args = hil_state_quaternion_args(time_usec, p_enu, v_enu, q_enu_flu, omega_flu, acc_world_enu)
    return mavlink.MAVLink_hil_state_quaternion_message(*args)


def hil_state_quaternion_args(time_usec: int, p_enu, v_enu, q_enu_flu, omega_flu, acc_world_enu) -> tuple:
    q = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    w = frames.flu_to_frd(omega_flu)
    lat, lon, alt = local_to_global(p_enu)
    vn, ve, vd = frames.enu_to_ned(v_enu)
    an, ae, ad = frames.enu_to_ned(acc_world_enu)
    mg = 1000.0 / frames.G0
    return (
        time_usec, list(q), *w, frames.deg_to_degE7(lat), frames.deg_to_degE7(lon), frames.m_to_mm(alt),
        _i16(frames.mps_to_cmps(vn)), _i16(frames.mps_to_cmps(ve)), _i16(frames.mps_to_cmps(vd)),
        0, 0, _i16(int(round(an * mg))), _i16(int(round(ae * mg))), _i16(int(round(ad * mg))),
    )  # fmt: skip


def local_position_ned(f: StateFields) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_local_position_ned_message(*local_position_ned_args(f))


def local_position_ned_args(f: StateFields) -> tuple:
    n = f.ned
    return (f.time_usec // 1000, n[0], n[1], n[2], n[3], n[4], n[5])


def attitude_quaternion(f: StateFields) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_attitude_quaternion_message(*attitude_quaternion_args(f))


def attitude_quaternion_args(f: StateFields) -> tuple:
    n = f.ned
    return (f.time_usec // 1000, n[6], n[7], n[8], n[9], n[10], n[11], n[12], [0.0, 0.0, 0.0, 0.0])


def acceleration(v, v_prev, dt: float) -> tuple[float, float, float]:
    """The world acceleration over the last interval, from two velocities dt apart."""
    return ((v[0] - v_prev[0]) / dt, (v[1] - v_prev[1]) / dt, (v[2] - v_prev[2]) / dt)


def lockstep_batch(time_usec: int, truth: VehicleState, measured: VehicleState, acc_world_enu, g: float, gps: bool):
    """One lockstep interval's batch as (codec, message arguments): HIL_SENSOR, HIL_GPS
    (when `gps`), the measured state as LOCAL_POSITION_NED and ATTITUDE_QUATERNION, and
    the truth as HIL_STATE_QUATERNION, which closes the batch."""
    tr = truth
    batch: list = [(HIL_SENSOR, hil_sensor_args(time_usec, tr.q, tr.omega, acc_world_enu, HOME_ALT_M + tr.p[2], g))]
    if gps:
        batch.append((HIL_GPS, hil_gps_args(time_usec, tr.p, tr.v)))
    fields = encode_state(measured, time_usec)
    batch.append((LOCAL_POSITION_NED, local_position_ned_args(fields)))
    batch.append((ATTITUDE_QUATERNION, attitude_quaternion_args(fields)))
    batch.append((HIL_STATE_QUATERNION, hil_state_quaternion_args(time_usec, tr.p, tr.v, tr.q, tr.omega,
                                                                  acc_world_enu)))  # fmt: skip
    return batch
