"""Vehicle model (SPEC §4): the effectiveness matrix L derived from the PX4
"Quadrotor X" rotor table, its inverse, and the thrust curve."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.vehicle import (
    Rotor,
    VehicleParams,
    command_to_thrust,
    effectiveness_matrix,
    invert4,
    px4_quad_x,
    thrust_to_command,
)

SETTINGS = settings(max_examples=100, deadline=None)
P = VehicleParams()
L = effectiveness_matrix(P)
LIFT, ROLL, PITCH, YAW = 0, 1, 2, 3


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))] for i in range(len(a))]


def test_lift_row_is_all_ones():
    assert L[LIFT] == (1.0, 1.0, 1.0, 1.0)


def test_roll_row_rotors_2_and_3_roll_right_side_down():
    # positive roll about FLU x = right side down = pushed up by the LEFT rotors (2 rear-left, 3 front-left)
    r = L[ROLL]
    assert r[1] > 0 and r[2] > 0
    assert r[0] < 0 and r[3] < 0


def test_pitch_row_front_rotors_give_nose_up():
    # nose-up pitch is negative about FLU y (y points left): front rotors 1 and 3
    p = L[PITCH]
    assert p[0] < 0 and p[2] < 0
    assert p[1] > 0 and p[3] > 0


def test_yaw_row_from_spin_directions():
    # CCW rotors (1, 2) react CW on the body: −c about z-up; CW rotors (3, 4): +c
    assert L[YAW] == pytest.approx((-P.c, -P.c, P.c, P.c), rel=0, abs=1e-15)


def test_arm_magnitudes_are_l_over_sqrt2():
    a = P.l / math.sqrt(2.0)
    for row in (L[ROLL], L[PITCH]):
        for v in row:
            assert abs(abs(v) - a) < 1e-15


def test_rows_match_cross_product_of_rotor_positions():
    """Independent derivation: τ = r × (0, 0, f) in FLU, r_FLU = (x_FRD, −y_FRD, 0)."""
    for i, rot in enumerate(P.rotors):
        rx, ry = rot.x_frd_m, -rot.y_frd_m
        assert L[ROLL][i] == pytest.approx(ry, abs=1e-15)  # (r × f e3)_x = r_y f
        assert L[PITCH][i] == pytest.approx(-rx, abs=1e-15)  # (r × f e3)_y = −r_x f


def test_px4_quad_x_positions_and_order():
    rs = px4_quad_x(0.2)
    a = 0.2 * math.sqrt(0.5)
    # 1 front-right, 2 rear-left, 3 front-left, 4 rear-right, in FRD (y right)
    assert [(r.x_frd_m, r.y_frd_m, r.spin) for r in rs] == [
        (a, a, "ccw"),
        (-a, -a, "ccw"),
        (a, -a, "cw"),
        (-a, a, "cw"),
    ]
    for r in rs:
        assert math.hypot(r.x_frd_m, r.y_frd_m) == pytest.approx(0.2, rel=1e-14)


def test_effectiveness_follows_the_rotor_table_and_c():
    p2 = replace(P, c=0.02, rotors=px4_quad_x(0.3))
    L2 = effectiveness_matrix(p2)
    assert L2[YAW] == pytest.approx((-0.02, -0.02, 0.02, 0.02))
    assert abs(L2[ROLL][1]) == pytest.approx(0.3 / math.sqrt(2.0))
    # a custom (non-symmetric) table is used as given
    p3 = replace(
        P, rotors=(Rotor(0.1, 0.05, "cw"), Rotor(-0.1, -0.05, "cw"), Rotor(0.1, -0.05, "ccw"), Rotor(-0.1, 0.05, "ccw"))
    )
    L3 = effectiveness_matrix(p3)
    assert L3[ROLL] == pytest.approx((-0.05, 0.05, 0.05, -0.05))
    assert L3[PITCH] == pytest.approx((-0.1, 0.1, -0.1, 0.1))
    assert L3[YAW] == pytest.approx((P.c, P.c, -P.c, -P.c))


def test_invert4_gives_identity_for_L():
    Li = invert4(L)
    for prod in (matmul(Li, L), matmul(L, Li)):
        for i in range(4):
            for j in range(4):
                assert abs(prod[i][j] - (1.0 if i == j else 0.0)) < 1e-12


@SETTINGS
@given(st.lists(st.floats(min_value=-10.0, max_value=10.0), min_size=16, max_size=16))
def test_invert4_general_matrices(vals):
    a = [vals[4 * i : 4 * i + 4] for i in range(4)]
    for i in range(4):  # make it comfortably non-singular (diagonally dominant)
        a[i][i] += 50.0 * (1 if a[i][i] >= 0 else -1)
    prod = matmul(invert4(tuple(tuple(r) for r in a)), a)
    for i in range(4):
        for j in range(4):
            assert abs(prod[i][j] - (1.0 if i == j else 0.0)) < 1e-10


def test_invert4_rejects_singular_geometry():
    coplanar = replace(P, rotors=tuple(Rotor(0.1 * i, 0.0, "ccw") for i in range(4)))
    with pytest.raises(ValueError):
        invert4(effectiveness_matrix(coplanar))


def test_roll_sign_agrees_with_the_truth_model():
    """More thrust on rotors 2 and 3 (left side) rolls the plant right-side-down (p > 0);
    more on the front rotors 1 and 3 pitches it nose-up (q < 0 about FLU y)."""
    plant = QuadrotorPlant(P)
    s0 = PlantState.at_rest((0.0, 0.0, 10.0))
    hover = P.m * P.g / 4.0
    s = plant.step(s0, [hover - 0.1, hover + 0.1, hover + 0.1, hover - 0.1], 0.01)
    assert s.x[10] > 0.0 and abs(s.x[11]) < 1e-9
    s = plant.step(s0, [hover + 0.1, hover - 0.1, hover + 0.1, hover - 0.1], 0.01)
    assert s.x[11] < 0.0 and abs(s.x[10]) < 1e-9
    s = plant.step(s0, [hover + 0.1, hover + 0.1, hover - 0.1, hover - 0.1], 0.01)
    assert s.x[12] < 0.0  # CCW rotors push the body CW (negative about z-up)


# --- thrust curve -------------------------------------------------------------------


@pytest.mark.parametrize("k", [0.0, 1e-10, 0.1, 0.3, 0.5, 0.8, 1.0])
@pytest.mark.parametrize("u", [0.0, 0.01, 0.25, 0.5, 0.73, 0.99, 1.0])
def test_thrust_curve_round_trip(k, u):
    f_max = 4.0
    f = command_to_thrust(u, f_max, k)
    assert 0.0 <= f <= f_max + 1e-12
    assert thrust_to_command(f, f_max, k) == pytest.approx(u, abs=1e-9)


@SETTINGS
@given(
    # k = 0 or a realistic THR_MDL_FAC: for 1e-9 < k ≪ 1e-3 the quadratic-root form loses
    # ~eps/k of precision to cancellation (1e-9 at k = 4e-8; see report), not a usable range
    st.one_of(st.just(0.0), st.floats(min_value=1e-3, max_value=1.0)),
    st.floats(min_value=0.0, max_value=12.0),
    st.floats(min_value=0.1, max_value=20.0),
)
def test_thrust_curve_inverse_property(k, f_frac, f_max):
    f = f_frac * f_max / 12.0
    u = thrust_to_command(f, f_max, k)
    assert 0.0 <= u <= 1.0 + 1e-12  # the strict u ≤ 1 is test_full_thrust_command_never_exceeds_one
    assert command_to_thrust(u, f_max, k) == pytest.approx(f, abs=1e-9 * f_max)


def test_full_thrust_command_never_exceeds_one():
    """Documented range u ∈ [0, 1]. The quadratic-root form rounds to 1.0000000000000002 at
    full thrust for many k (e.g. 0.1, 0.3, 0.37)."""
    over = [
        (k, u)
        for k in (0.001, 0.02, 0.1, 0.3, 0.37, 0.5, 0.9)
        for f in (4.0, 100.0)
        if (u := thrust_to_command(f, 4.0, k)) > 1.0
    ]
    assert over == []


def test_thrust_curve_endpoints_and_clamping():
    for k in (0.0, 0.4, 1.0):
        assert command_to_thrust(1.0, 4.0, k) == pytest.approx(4.0)
        assert command_to_thrust(0.0, 4.0, k) == 0.0
        assert thrust_to_command(-1.0, 4.0, k) == 0.0
        assert thrust_to_command(9.0, 4.0, k) == pytest.approx(1.0)
        assert command_to_thrust(2.0, 4.0, k) == pytest.approx(4.0)
    # k = 1: pure quadratic, half thrust needs u = √½
    assert thrust_to_command(2.0, 4.0, 1.0) == pytest.approx(math.sqrt(0.5))
    assert thrust_to_command(2.0, 4.0, 0.0) == pytest.approx(0.5)


def test_normalized_commands_need_finite_f_max():
    with pytest.raises(ValueError):
        thrust_to_command(1.0, math.inf, 0.0)
