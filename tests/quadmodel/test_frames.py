"""Frames and units (SPEC §3): property-tested round trips between the internal
ENU/FLU conventions and MAVLink's NED/FRD, Euler ↔ quaternion, and unit scaling."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from quadmodel import frames as fr

SETTINGS = settings(max_examples=100, deadline=None)

coord = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(coord, coord, coord)
unit_coord = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


@st.composite
def unit_quats(draw) -> fr.Quat:
    q = draw(st.tuples(unit_coord, unit_coord, unit_coord, unit_coord))
    n = math.sqrt(sum(c * c for c in q))
    if n < 1e-3:
        q, n = (1.0, 0.0, 0.0, 0.0), 1.0
    return tuple(c / n for c in q)  # type: ignore[return-value]


def close_vec(a, b, tol=1e-9) -> bool:
    scale = max(1.0, *(abs(x) for x in a), *(abs(x) for x in b))
    return all(abs(x - y) <= tol * scale for x, y in zip(a, b))


def same_rotation(q1, q2, tol=1e-9) -> bool:
    """q and −q are the same rotation."""
    return close_vec(q1, q2, tol) or close_vec(q1, tuple(-c for c in q2), tol)


def angle_close(a: float, b: float, tol: float) -> bool:
    return abs(fr.wrap_pi(a - b)) <= tol


# --- vectors -------------------------------------------------------------------


@SETTINGS
@given(vec3)
def test_enu_ned_round_trip(v):
    assert fr.ned_to_enu(fr.enu_to_ned(v)) == v
    assert fr.enu_to_ned(fr.ned_to_enu(v)) == v


@SETTINGS
@given(vec3)
def test_flu_frd_round_trip(v):
    assert fr.frd_to_flu(fr.flu_to_frd(v)) == v
    assert fr.flu_to_frd(fr.frd_to_flu(v)) == v


def test_vector_conventions_concrete():
    # east, north, up in ENU → NED (north, east, down)
    assert fr.enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)  # east
    assert fr.enu_to_ned((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)  # north
    assert fr.enu_to_ned((0.0, 0.0, 1.0)) == (0.0, 0.0, -1.0)  # up is −down
    # left in FLU is −right in FRD, up is −down
    assert fr.flu_to_frd((0.0, 1.0, 0.0)) == (0.0, -1.0, -0.0)
    assert fr.flu_to_frd((0.0, 0.0, 1.0)) == (0.0, -0.0, -1.0)


# --- quaternions -------------------------------------------------------------------


@SETTINGS
@given(unit_quats())
def test_attitude_conversion_round_trip(q):
    q_ned = fr.quat_enu_flu_to_ned_frd(q)
    assert abs(sum(c * c for c in q_ned) - 1.0) < 1e-12
    assert same_rotation(fr.quat_ned_frd_to_enu_flu(q_ned), q)
    assert same_rotation(fr.quat_enu_flu_to_ned_frd(fr.quat_ned_frd_to_enu_flu(q)), q)


@SETTINGS
@given(
    st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6),
    st.floats(min_value=-1.5, max_value=1.5),
    st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6),
)
def test_euler_quat_round_trip(phi, theta, psi):
    q = fr.euler_to_quat(phi, theta, psi)
    assert abs(sum(c * c for c in q) - 1.0) < 1e-12
    p2, t2, y2 = fr.quat_to_euler(q)
    # near θ = ±1.5 the φ/ψ split is ill-conditioned (gimbal lock at ±π/2): ~1/cos θ
    tol = 1e-9 / math.cos(theta)
    assert angle_close(p2, phi, tol)
    assert abs(t2 - theta) <= 1e-9 / math.cos(theta) ** 0.5 + 1e-12
    assert angle_close(y2, psi, tol)


@SETTINGS
@given(
    st.floats(min_value=-3.0, max_value=3.0),
    st.floats(min_value=-1.5, max_value=1.5),
    st.floats(min_value=-3.0, max_value=3.0),
)
def test_euler_quat_matches_zyx_rotation(phi, theta, psi):
    """q rotates like R = Rz(ψ) Ry(θ) Rx(φ) (checked column by column)."""
    q = fr.euler_to_quat(phi, theta, psi)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, s_t = math.cos(theta), math.sin(theta)
    cy, sy = math.cos(psi), math.sin(psi)
    R = (
        (cy * ct, cy * s_t * sf - sy * cf, cy * s_t * cf + sy * sf),
        (sy * ct, sy * s_t * sf + cy * cf, sy * s_t * cf - cy * sf),
        (-s_t, ct * sf, ct * cf),
    )
    for j, e in enumerate(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))):
        col = fr.quat_rotate(q, e)
        assert close_vec(col, (R[0][j], R[1][j], R[2][j]), 1e-12)


def test_positive_theta_tilts_thrust_toward_body_forward():
    # frames.py docstring / SPEC §4 Ω expansion: Ω1 = u cφ sθ cψ + … > 0 for θ > 0, ψ = 0
    up = fr.quat_rotate(fr.euler_to_quat(0.0, 0.3, 0.0), (0.0, 0.0, 1.0))
    assert up[0] > 0.29 and abs(up[1]) < 1e-15


@SETTINGS
@given(unit_quats(), vec3)
def test_ned_frd_attitude_rotates_to_same_world_vector(q, v_flu):
    """The same physical vector, seen in either convention, lands on the same world vector."""
    q_ned = fr.quat_enu_flu_to_ned_frd(q)
    w_enu = fr.quat_rotate(q, v_flu)
    w_ned = fr.quat_rotate(q_ned, fr.flu_to_frd(v_flu))
    assert close_vec(w_ned, fr.enu_to_ned(w_enu), 1e-9)


@SETTINGS
@given(
    st.floats(min_value=-3.0, max_value=3.0),
    st.floats(min_value=-1.4, max_value=1.4),
    st.floats(min_value=-3.0, max_value=3.0),
)
def test_euler_angles_map_to_mavlink_convention(phi, theta, psi):
    """ENU/FLU (φ, θ, ψ) ↔ NED/FRD (φ, −θ, π/2 − ψ): roll right-side-down is positive in
    both, θ > 0 is nose-down in FLU (nose-up positive in FRD), yaw is CCW from east vs CW
    from north."""
    q_ned = fr.quat_enu_flu_to_ned_frd(fr.euler_to_quat(phi, theta, psi))
    pn, tn, yn = fr.quat_to_euler(q_ned)
    tol = 1e-9 / math.cos(theta)
    assert angle_close(pn, phi, tol)
    assert abs(tn + theta) < tol
    assert angle_close(yn, math.pi / 2 - psi, tol)


def test_level_east_facing_is_yaw_90_in_ned():
    q_ned = fr.quat_enu_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0))
    phi, theta, psi = fr.quat_to_euler(q_ned)
    assert abs(phi) < 1e-12 and abs(theta) < 1e-12
    assert abs(psi - math.pi / 2) < 1e-12


@SETTINGS
@given(st.floats(min_value=-50.0, max_value=50.0))
def test_wrap_pi_range_and_equivalence(a):
    w = fr.wrap_pi(a)
    assert -math.pi <= w < math.pi
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


# --- units ---------------------------------------------------------------------------

metres = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False)


@SETTINGS
@given(metres)
def test_m_mm_round_trip(x):
    mm = fr.m_to_mm(x)
    assert isinstance(mm, int)
    assert abs(fr.mm_to_m(mm) - x) <= 0.5e-3 + 1e-12 * abs(x)


@SETTINGS
@given(st.integers(min_value=-(10**8), max_value=10**8))
def test_mm_m_round_trip_exact(n):
    assert fr.m_to_mm(fr.mm_to_m(n)) == n


@SETTINGS
@given(st.floats(min_value=-180.0, max_value=180.0))
def test_degE7_round_trip(deg):
    e7 = fr.deg_to_degE7(deg)
    assert isinstance(e7, int)
    assert abs(fr.degE7_to_deg(e7) - deg) <= 0.5e-7 + 1e-15


@SETTINGS
@given(st.integers(min_value=-1_800_000_000, max_value=1_800_000_000))
def test_degE7_integer_round_trip_exact(n):
    assert fr.deg_to_degE7(fr.degE7_to_deg(n)) == n


@SETTINGS
@given(st.floats(min_value=-300.0, max_value=300.0))
def test_cmps_round_trip(v):
    cm = fr.mps_to_cmps(v)
    assert isinstance(cm, int)
    assert abs(fr.cmps_to_mps(cm) - v) <= 0.005 + 1e-12
    assert fr.mps_to_cmps(fr.cmps_to_mps(cm)) == cm


@SETTINGS
@given(st.floats(min_value=1.0, max_value=2e5), st.floats(min_value=-1e-3, max_value=1e-3))
def test_pressure_and_field_round_trip(pa, tesla):
    assert math.isclose(fr.hpa_to_pa(fr.pa_to_hpa(pa)), pa, rel_tol=1e-12)
    assert math.isclose(fr.gauss_to_tesla(fr.tesla_to_gauss(tesla)), tesla, rel_tol=1e-12, abs_tol=1e-20)


def test_unit_scales_concrete():
    assert fr.m_to_mm(1.2346) == 1235
    assert fr.m_to_mm(-0.0004) == 0
    assert fr.m_to_mm(2.0) == 2000
    assert fr.deg_to_degE7(47.3977419) == 473977419
    assert fr.mps_to_cmps(-1.25) == -125
    assert fr.pa_to_hpa(101325.0) == 1013.25
    assert fr.tesla_to_gauss(5e-5) == 0.5


@given(
    st.tuples(*[st.floats(-1e3, 1e3) for _ in range(6)]),
    st.tuples(*[st.floats(-1.0, 1.0) for _ in range(4)]).filter(lambda q: sum(c * c for c in q) > 1e-3),
    st.tuples(*[st.floats(-50.0, 50.0) for _ in range(3)]),
)
@settings(max_examples=150, deadline=None)
def test_whole_state_maps_agree_with_the_piecewise_ones(pv, q, w):
    from quadmodel.frames import enu_to_ned, flu_to_frd, quat_rotate, state_enu_flu_to_ned_frd, state_ned_frd_to_enu_flu

    p, v = pv[:3], pv[3:]
    flat = state_enu_flu_to_ned_frd(p, v, q, w)
    assert flat[:3] == enu_to_ned(p) and flat[3:6] == enu_to_ned(v) and flat[10:] == flu_to_frd(w)
    qn = flat[6:10]
    # same rotation as the piecewise map: rotate a body vector both ways
    n = math.sqrt(sum(c * c for c in q))
    qu = tuple(c / n for c in q)
    qnn = tuple(c / n for c in qn)
    b = (0.3, -0.2, 0.9)
    a1 = enu_to_ned(quat_rotate(qu, b))
    a2 = quat_rotate(qnn, flu_to_frd(b))
    assert all(abs(x - y) < 1e-9 for x, y in zip(a1, a2, strict=True))
    back = state_ned_frd_to_enu_flu(flat)
    assert all(abs(x - y) < 1e-12 for x, y in zip(back[2], q, strict=True))
    assert back[0] == tuple(p) and back[1] == tuple(v) and back[3] == tuple(w)
