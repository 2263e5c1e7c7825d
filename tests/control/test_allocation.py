"""Control allocation with saturation priority (SPEC §6): thrusts in [0, f_max];
exact when the demand fits; yaw given up first, then roll/pitch, lift kept."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.allocation import Allocator
from quadmodel.vehicle import VehicleParams, effectiveness_matrix

SETTINGS = settings(max_examples=200, deadline=None)
P = VehicleParams()
L = effectiveness_matrix(P)
F_MAX = 4.0
ALLOC = Allocator(L, F_MAX)

rho_s = st.lists(st.floats(min_value=0.1, max_value=1.0), min_size=4, max_size=4)


def wrench(f, rho):
    """L · diag(ρ̂) · f."""
    g = [r * fi for r, fi in zip(rho, f)]
    return [sum(L[i][j] * g[j] for j in range(4)) for i in range(4)]


@SETTINGS
@given(
    st.tuples(
        st.floats(min_value=-1e6, max_value=1e6),
        st.floats(min_value=-1e4, max_value=1e4),
        st.floats(min_value=-1e4, max_value=1e4),
        st.floats(min_value=-1e4, max_value=1e4),
    ),
    rho_s,
)
def test_thrusts_always_within_limits(w, rho):
    a = ALLOC.allocate(w, rho)
    assert len(a.f) == 4
    for fi in a.f:
        assert math.isfinite(fi)
        assert 0.0 <= fi <= F_MAX
    assert 0.0 <= a.yaw_scale <= 1.0 and 0.0 <= a.rp_scale <= 1.0


@SETTINGS
@given(st.lists(st.floats(min_value=0.05, max_value=F_MAX - 0.05), min_size=4, max_size=4), rho_s)
def test_feasible_demand_is_reproduced(f0, rho):
    w = wrench(f0, rho)
    a = ALLOC.allocate(w, rho)
    assert not a.saturated and a.yaw_scale == 1.0 and a.rp_scale == 1.0
    assert a.f == pytest.approx(f0, rel=1e-9, abs=1e-9)
    assert wrench(a.f, rho) == pytest.approx(w, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("rho", [[1.0] * 4, [0.7, 0.5, 0.8, 0.5], [1.0, 0.4, 1.0, 1.0]])
@pytest.mark.parametrize("tz", [0.5, -0.5, 5.0, -50.0])
def test_large_yaw_is_given_up_first(rho, tz):
    u = P.m * P.g  # hover lift
    tx, ty = 0.01, -0.02  # small roll/pitch demand that fits on its own
    a = ALLOC.allocate((u, tx, ty, tz), rho)
    assert a.saturated
    assert 0.0 <= a.yaw_scale < 1.0
    assert a.rp_scale == 1.0
    out = wrench(a.f, rho)
    assert out[0] == pytest.approx(u, rel=1e-9)  # lift kept
    assert out[1] == pytest.approx(tx, rel=1e-9, abs=1e-12)  # roll kept
    assert out[2] == pytest.approx(ty, rel=1e-9, abs=1e-12)  # pitch kept
    assert out[3] == pytest.approx(a.yaw_scale * tz, rel=1e-9, abs=1e-12)  # yaw scaled, same sign
    # as much yaw as fits: some motor sits on a limit
    assert any(fi <= 1e-9 or fi >= F_MAX - 1e-9 for fi in a.f)


def test_yaw_kept_as_far_as_it_fits():
    u = P.m * P.g
    a = ALLOC.allocate((u, 0.0, 0.0, 1.0), [1.0] * 4)
    # hover at 1.35 N per motor; yaw pattern ±1/(4c): CW pair rises until 0 on the CCW pair
    kept = a.yaw_scale * 1.0
    assert kept == pytest.approx(4 * P.c * (u / 4), rel=1e-9)
    assert min(a.f) == pytest.approx(0.0, abs=1e-12)


def test_roll_pitch_given_up_before_lift():
    u = P.m * P.g
    a = ALLOC.allocate((u, 5.0, 0.0, 0.3), [1.0] * 4)
    assert a.saturated and a.yaw_scale == 0.0 and 0.0 < a.rp_scale < 1.0
    out = wrench(a.f, [1.0] * 4)
    assert out[0] == pytest.approx(u, rel=1e-9)
    assert out[1] == pytest.approx(a.rp_scale * 5.0, rel=1e-9)
    assert out[1] > 0.0  # same sign as the demand


def test_lift_beyond_capacity_is_clipped_to_full_thrust():
    a = ALLOC.allocate((100.0, 0.0, 0.0, 0.0), [1.0] * 4)
    assert a.saturated and a.f == pytest.approx([F_MAX] * 4)
    a = ALLOC.allocate((100.0, 0.0, 0.0, 0.0), [1.0, 0.5, 1.0, 1.0])
    assert max(a.f) == pytest.approx(F_MAX)
    assert all(0.0 <= fi <= F_MAX for fi in a.f)


def test_negative_lift_gives_zero_thrust():
    a = ALLOC.allocate((-3.0, 0.1, 0.1, 0.01), [1.0] * 4)
    assert a.saturated and a.f == [0.0, 0.0, 0.0, 0.0]


def test_unbounded_allocator_is_exact_inverse():
    al = Allocator(L, math.inf)
    rho = [0.7, 0.5, 0.8, 0.5]
    w = (P.m * P.g, 0.05, -0.03, 0.004)
    a = al.allocate(w, rho)
    assert not a.saturated
    assert wrench(a.f, rho) == pytest.approx(list(w), rel=1e-12, abs=1e-15)


def test_lift_that_does_not_fit_a_weak_motor_keeps_the_torque_free_maximum():
    # ρ̂₂ = 0.3: torque-free lift needs equal ρ̂_i f_i, so at most 4 · 0.3 · f_max = 4.8 N
    rho = [1.0, 0.3, 1.0, 1.0]
    a = ALLOC.allocate((P.m * P.g, 0.0, 0.0, 0.2), rho)
    out = wrench(a.f, rho)
    assert a.saturated
    assert out[0] == pytest.approx(4 * 0.3 * F_MAX, rel=1e-9)
    assert out[1:3] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert out[3] == pytest.approx(a.yaw_scale * 0.2, rel=1e-9) and 0.0 < a.yaw_scale < 1.0
    assert all(0.0 <= fi <= F_MAX for fi in a.f)
