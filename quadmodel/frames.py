"""Frames and units: the only place that converts between conventions (SPEC §3).

Internal world frame: the paper's, z up (x east, y north, z height above ground
— ENU). Internal body frame: forward-left-up (FLU). Euler angles are Z-Y-X
(yaw ψ, pitch θ, roll φ) of the body FLU frame in the ENU world, as in the
paper's Ω expansion: a positive θ tilts the thrust toward +x_body.

MAVLink uses NED world and FRD body frames and its own units; every conversion
to or from them lives here so that nothing else has to think about it.

Quaternions are tuples (w, x, y, z), Hamilton convention, rotating body vectors
into the world: v_world = q ⊗ v_body ⊗ q*.
"""

from __future__ import annotations

import math
from typing import Final

from quadmodel.xmath import clamp

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_S: Final = math.sqrt(0.5)
# ENU → NED is a rotation by π about (1,1,0)/√2, i.e. the quaternion (0, s, s, 0);
# FRD → FLU is π about x, (0, 1, 0, 0). The attitude maps below are their products.


# --- vectors ---------------------------------------------------------------


def enu_to_ned(v: Vec3) -> Vec3:
    """World vector ENU (x east, y north, z up) → NED."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Vec3) -> Vec3:
    """World vector NED → ENU (the same swap, its own inverse)."""
    return (v[1], v[0], -v[2])


def flu_to_frd(v: Vec3) -> Vec3:
    """Body vector forward-left-up → forward-right-down."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    """Body vector FRD → FLU (the same flip, its own inverse)."""
    return (v[0], -v[1], -v[2])


# --- quaternions -------------------------------------------------------------


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalize quaternion {q!r}")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector v into the world by unit quaternion q."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_enu_flu_to_ned_frd(q: Quat) -> Quat:
    """Attitude of body FLU in ENU → attitude of body FRD in NED (MAVLink).

    q_ned_frd = q_NE ⊗ q ⊗ q_FB with q_NE = (0, s, s, 0), q_FB = (0, 1, 0, 0), s = 1/√2,
    multiplied out (and negated, the same rotation): s·(w + z, x + y, x − y, w − z).
    """
    w, x, y, z = q
    return (_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z))


def quat_ned_frd_to_enu_flu(q: Quat) -> Quat:
    """Attitude of body FRD in NED (MAVLink) → attitude of body FLU in ENU (the inverse map)."""
    w, x, y, z = q
    return (_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z))


def state_enu_flu_to_ned_frd(p: Vec3, v: Vec3, q: Quat, w: Vec3) -> tuple[float, ...]:
    """A whole state (position, velocity, attitude, body rates) ENU/FLU → NED/FRD, flat:
    (x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r). The per-piece maps above, in one call."""
    qw, qx, qy, qz = q
    return (
        p[1], p[0], -p[2], v[1], v[0], -v[2],
        _S * (qw + qz), _S * (qx + qy), _S * (qx - qy), _S * (qw - qz),
        w[0], -w[1], -w[2],
    )  # fmt: skip


def state_ned_frd_to_enu_flu(s: tuple[float, ...]) -> tuple[Vec3, Vec3, Quat, Vec3]:
    """The inverse of state_enu_flu_to_ned_frd: flat NED/FRD → (p, v, q, ω) in ENU/FLU."""
    x, y, z, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr = s
    return (
        (y, x, -z), (vy, vx, -vz),
        (_S * (qw + qz), _S * (qx + qy), _S * (qx - qy), _S * (qw - qz)),
        (wp, -wq, -wr),
    )  # fmt: skip


def euler_to_quat(phi: float, theta: float, psi: float) -> Quat:
    """Z-Y-X Euler angles (rad) → quaternion: R = Rz(ψ) Ry(θ) Rx(φ)."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Quat) -> Vec3:
    """Quaternion → Z-Y-X Euler angles (φ, θ, ψ) in rad; θ clamped at ±π/2."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    theta = math.asin(clamp(s, -1.0, 1.0))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (phi, theta, psi)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --- local ENU ↔ geodetic (flat Earth about a home point; fine for a few km) -------

EARTH_RADIUS_M: Final = 6378137.0


def local_enu_to_global(p: Vec3, home: Vec3) -> Vec3:
    """ENU metres about home (lat°, lon°, alt m) → (lat°, lon°, alt m)."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(p[1] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(p[0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return (lat, lon, alt0 + p[2])


def global_to_local_enu(g: Vec3, home: Vec3) -> Vec3:
    """(lat°, lon°, alt m) → ENU metres about home (the inverse of local_enu_to_global)."""
    lat0, lon0, alt0 = home
    return (
        math.radians(g[1] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)),
        math.radians(g[0] - lat0) * EARTH_RADIUS_M,
        g[2] - alt0,
    )


# --- units at the MAVLink boundary -----------------------------------------

G0: Final = 9.80665  # standard gravity for accelerometer units (m/s²)


def m_to_mm(x: float) -> int:
    return int(round(x * 1000.0))


def mm_to_m(x: float) -> float:
    return x / 1000.0


def mps_to_cmps(x: float) -> int:
    return int(round(x * 100.0))


def cmps_to_mps(x: float) -> float:
    return x / 100.0


def deg_to_degE7(x: float) -> int:
    return int(round(x * 1e7))


def degE7_to_deg(x: float) -> float:
    return x / 1e7


def pa_to_hpa(x: float) -> float:
    return x / 100.0


def hpa_to_pa(x: float) -> float:
    return x * 100.0


def tesla_to_gauss(x: float) -> float:
    return x * 1e4


def gauss_to_tesla(x: float) -> float:
    return x / 1e4


def mg_to_mps2(x: float) -> float:
    """Accelerometer milli-g (SCALED_IMU) → m/s²."""
    return x * G0 / 1000.0


def mrad_to_rad(x: float) -> float:
    return x / 1000.0
