"""Artificial potential fields (SPEC §5): planar repulsion = −∇R_i, switching
regions, the trap test, the height factor forms and the clamped singularity."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.apf import attraction, khatib_repulsion, planar_repulsion, repulsion
from quadmodel.params import IMPROVED, LITERAL_HEIGHT, REPULSION_FORMS, TRADITIONAL, APFGains
from quadmodel.world import Obstacle

SETTINGS = settings(max_examples=200, deadline=None)
GAINS = APFGains()


def R(dx: float, dy: float, ob: Obstacle, k_rep: float) -> float:
    """R_i = k_rep ((r_p² − d²)/(d² − r_c²))² — the potential planar_i is −∇ of."""
    d2 = dx * dx + dy * dy
    return k_rep * ((ob.r_p**2 - d2) / (d2 - ob.r_c**2)) ** 2


@st.composite
def obstacle_and_point(draw):
    """An obstacle and a point with r_c < d < r_p, beyond the singular floor (margin ×1.5)."""
    r_c = draw(st.floats(min_value=0.2, max_value=3.0))
    r_p = r_c + draw(st.floats(min_value=0.2, max_value=3.0))
    ob = Obstacle(draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), 10.0, r_p, r_c)
    floor = GAINS.singular_floor * (r_p**2 - r_c**2)
    d_lo = math.sqrt(r_c**2 + 1.5 * floor)
    frac = draw(st.floats(min_value=0.0, max_value=0.995))
    d = d_lo + frac * (r_p - d_lo)
    ang = draw(st.floats(min_value=-math.pi, max_value=math.pi))
    k_rep = draw(st.floats(min_value=0.1, max_value=10.0))
    return ob, d * math.cos(ang), d * math.sin(ang), k_rep


@SETTINGS
@given(obstacle_and_point())
def test_planar_repulsion_is_minus_gradient(case):
    ob, dx, dy, k_rep = case
    gains = APFGains(k_rep=k_rep)
    fx, fy = planar_repulsion(dx, dy, ob, gains)
    d = math.hypot(dx, dy)
    # step well below the length scale of R near the floor ((d² − r_c²)/2d) and near r_p
    h = 1e-4 * min((d * d - ob.r_c**2) / (2 * d), ob.r_p - d + 1e-3, 1.0)
    gx = (R(dx + h, dy, ob, k_rep) - R(dx - h, dy, ob, k_rep)) / (2 * h)
    gy = (R(dx, dy + h, ob, k_rep) - R(dx, dy - h, ob, k_rep)) / (2 * h)
    mag = math.hypot(fx, fy)
    tol = 1e-5 * mag + 1e-9
    assert abs(fx - (-gx)) <= tol
    assert abs(fy - (-gy)) <= tol
    # points away from the obstacle axis (R decreases outward)
    assert fx * dx + fy * dy > 0.0


@SETTINGS
@given(
    st.sampled_from(REPULSION_FORMS),
    st.floats(min_value=1.0 + 1e-9, max_value=100.0),  # distance factor d / r_p > 1 (beyond rounding)
    st.floats(min_value=-math.pi, max_value=math.pi),
    st.floats(min_value=-5.0, max_value=30.0),  # z
    st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(0, 20)),  # target
)
def test_repulsion_zero_outside_safety_radius(form, k, ang, z, p_t):
    ob = Obstacle(1.0, -2.0, 12.0, 2.0, 1.0)
    d = ob.r_p * k
    p = (ob.x + d * math.cos(ang), ob.y + d * math.sin(ang), z)
    res = repulsion(p, p_t, (ob,), GAINS, form)
    assert res.force == (0.0, 0.0, 0.0)
    assert res.active == 0 and res.trapped is False


@SETTINGS
@given(
    st.floats(min_value=1.05, max_value=1.95),  # d inside (r_c, r_p)
    st.floats(min_value=-math.pi, max_value=math.pi),
    st.floats(min_value=0.0, max_value=12.9),  # z below z_o + r_c
    st.floats(min_value=0.0, max_value=12.0),  # |p_xy − p_target,xy|
    st.floats(min_value=-math.pi, max_value=math.pi),
)
def test_trap_branch_switches_at_twice_r_p(d, ang, z, zxy, ang_t):
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    p = (d * math.cos(ang), d * math.sin(ang), z)
    p_t = (p[0] + zxy * math.cos(ang_t), p[1] + zxy * math.sin(ang_t), 9.0)
    actual = math.hypot(p[0] - p_t[0], p[1] - p_t[1])
    if abs(actual - 2 * ob.r_p) < 1e-9:
        return  # the boundary itself is measure-zero; rounding decides it
    res = repulsion(p, p_t, (ob,), GAINS, IMPROVED)
    if actual > 2 * ob.r_p:
        assert res.trapped is True
        assert res.force[2] > 0.0  # the height factor lifts it over
    else:
        assert res.trapped is False
        assert res.force[2] == 0.0
        # not trapped: planar only and only while z ≤ z_o
        assert (res.active == 1) == (z <= ob.z_o)


@pytest.mark.parametrize("form", REPULSION_FORMS)
def test_repulsion_exactly_at_r_p_is_zero(form):
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    for p in ((2.0, 0.0, 5.0), (0.0, -2.0, 5.0)):
        for p_t in ((0.0, 0.0, 9.0), (0.0, 30.0, 9.0)):
            res = repulsion(p, p_t, (ob,), GAINS, form)
            assert res.force == (0.0, 0.0, 0.0) and res.active == 0
    # and just inside it is on (and tiny: the planar field vanishes at r_p)
    res = repulsion((1.999, 0.0, 5.0), (0.0, 0.0, 9.0), (ob,), GAINS, form)
    assert res.active == 1 and res.force[0] > 0.0


def test_trap_threshold_concrete():
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    p = (0.0, -1.5, 5.0)
    assert repulsion(p, (0.0, p[1] + 3.99, 9.0), (ob,), GAINS).trapped is False
    assert repulsion(p, (0.0, p[1] + 4.0, 9.0), (ob,), GAINS).trapped is False  # strict >
    assert repulsion(p, (0.0, p[1] + 4.01, 9.0), (ob,), GAINS).trapped is True
    # in the trapped branch the field stays on up to z_o + r_c, off beyond
    assert repulsion((0.0, -1.5, 12.5), (0.0, 10.0, 9.0), (ob,), GAINS).trapped is True
    off = repulsion((0.0, -1.5, 13.0), (0.0, 10.0, 9.0), (ob,), GAINS)
    assert off.trapped is False and off.force == (0.0, 0.0, 0.0)
    # not trapped: off above z_o
    assert repulsion((0.0, -1.5, 12.01), (0.0, 0.0, 9.0), (ob,), GAINS).force == (0.0, 0.0, 0.0)


def test_height_factor_at_obstacle_top():
    """IMPROVED (z_o + r_c − z) still lifts at z = z_o; LITERAL (z_o − z) is ≈ 0 there
    (the paper's form stalls at the obstacle's top)."""
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    p = (0.0, -1.5, ob.z_o)
    p_t = (0.0, 10.0, 9.0)
    zxy = 11.5
    imp = repulsion(p, p_t, (ob,), GAINS, IMPROVED)
    lit = repulsion(p, p_t, (ob,), GAINS, LITERAL_HEIGHT)
    assert imp.trapped and lit.trapped
    expected = GAINS.k_h * 2.0 * (1.0 + zxy / (2.0 * ob.r_p)) * ob.r_c
    assert imp.force[2] == pytest.approx(expected, rel=1e-12)
    assert imp.force[2] > 0.0
    assert abs(lit.force[2]) < 1e-12
    # the planar parts agree
    assert imp.force[:2] == pytest.approx(lit.force[:2], rel=1e-12)


@SETTINGS
@given(st.floats(min_value=-5.0, max_value=12.99), st.floats(min_value=0.1, max_value=5.0))
def test_improved_height_force_positive_below_clearance(z, k_h):
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    res = repulsion((1.5, 0.0, z), (20.0, 0.0, 9.0), (ob,), APFGains(k_h=k_h), IMPROVED)
    assert res.trapped
    zxy = 18.5
    assert res.force[2] == pytest.approx(k_h * 2.0 * (1.0 + zxy / 4.0) * (13.0 - z), rel=1e-9)
    assert res.force[2] > 0.0


@pytest.mark.parametrize("d_over_rc", [1.0, 0.999999, 0.9, 0.5, 1e-6, 0.0])
@pytest.mark.parametrize("form", REPULSION_FORMS)
def test_clamped_singularity_is_finite_and_pushes_out(d_over_rc, form):
    ob = Obstacle(3.0, 4.0, 12.0, 2.0, 1.0)
    d = d_over_rc * ob.r_c
    dx, dy = d * 0.6, d * 0.8
    px, py = planar_repulsion(dx, dy, ob, GAINS)
    kx, ky = khatib_repulsion(dx, dy, ob, GAINS)
    for v in (px, py, kx, ky):
        assert math.isfinite(v)
    if d > 0.0:
        assert px * dx + py * dy > 0.0
        assert kx * dx + ky * dy > 0.0
    else:
        assert px > 0.0 and py == 0.0  # deterministic +x push on the axis
        assert kx > 0.0 and ky == 0.0
    # whole field, trapped and not trapped
    for p_t in ((3.0, 4.0, 9.0), (3.0, 30.0, 9.0)):
        res = repulsion((ob.x + dx, ob.y + dy, 5.0), p_t, (ob,), GAINS, form)
        assert all(math.isfinite(c) for c in res.force)
        assert res.active == 1


def test_clamp_is_continuous_at_the_floor():
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    floor = GAINS.singular_floor * (ob.r_p**2 - ob.r_c**2)
    d_f = math.sqrt(ob.r_c**2 + floor)
    a = planar_repulsion(d_f * (1 + 1e-9), 0.0, ob, GAINS)[0]
    b = planar_repulsion(d_f * (1 - 1e-9), 0.0, ob, GAINS)[0]
    assert a == pytest.approx(b, rel=1e-6)
    # outside the floor the field decays monotonically towards r_p
    xs = [d_f + i * (ob.r_p - d_f) / 50 for i in range(1, 50)]
    vals = [planar_repulsion(x, 0.0, ob, GAINS)[0] for x in xs]
    assert all(v1 > v2 > 0.0 for v1, v2 in zip(vals, vals[1:]))
    assert vals[0] < a


@SETTINGS
@given(
    st.floats(min_value=0.0, max_value=1.999),
    st.floats(min_value=-math.pi, max_value=math.pi),
    st.floats(min_value=0.1, max_value=10.0),
)
def test_khatib_repulsion_finite_and_away(d, ang, k_zeta):
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    dx, dy = d * math.cos(ang), d * math.sin(ang)
    fx, fy = khatib_repulsion(dx, dy, ob, APFGains(k_zeta=k_zeta))
    assert math.isfinite(fx) and math.isfinite(fy)
    if d > 1e-9:
        # along +p_xy (radial, outward), magnitude ≥ 0
        assert fx * dx + fy * dy >= 0.0
        assert abs(fx * dy - fy * dx) <= 1e-9 * (abs(fx) + abs(fy)) * d + 1e-300
    rs = ob.r_p - ob.r_c
    if d > ob.r_c + GAINS.singular_floor * rs:  # beyond the clamp: the textbook magnitude
        rho = d - ob.r_c
        assert math.hypot(fx, fy) == pytest.approx(k_zeta * (1 / rho - 1 / rs) / rho**2, rel=1e-9, abs=1e-12)


def test_traditional_form_acts_only_below_obstacle_top():
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    below = repulsion((1.5, 0.0, 11.0), (30.0, 0.0, 9.0), (ob,), GAINS, TRADITIONAL)
    above = repulsion((1.5, 0.0, 12.5), (30.0, 0.0, 9.0), (ob,), GAINS, TRADITIONAL)
    assert below.force[0] > 0.0 and below.force[2] == 0.0 and not below.trapped
    assert above.force == (0.0, 0.0, 0.0)


def test_forces_sum_over_obstacles():
    a = Obstacle(-1.0, 2.0, 12.0, 2.0, 1.0)
    b = Obstacle(1.0, 2.0, 12.0, 2.0, 1.0)
    p, p_t = (0.2, 1.0, 5.0), (0.0, 0.0, 9.0)
    both = repulsion(p, p_t, (a, b), GAINS)
    fa = repulsion(p, p_t, (a,), GAINS).force
    fb = repulsion(p, p_t, (b,), GAINS).force
    assert both.active == 2
    assert both.force == pytest.approx(tuple(x + y for x, y in zip(fa, fb)), rel=1e-12)


def test_attraction_hover_at_target_is_weight():
    m, g, K = 0.55, 9.81, (0.01, 0.01, 0.01)
    f = attraction((1.0, 2.0, 9.0), (0.0, 0.0, 0.0), (1.0, 2.0, 9.0), (0, 0, 0), (0, 0, 0), m, K, g, GAINS)
    assert f == pytest.approx((0.0, 0.0, m * g), abs=1e-12)
    # displaced below the target: pulled up; ahead in x: pulled back
    f = attraction((2.0, 2.0, 8.0), (0.0, 0.0, 0.0), (1.0, 2.0, 9.0), (0, 0, 0), (0, 0, 0), m, K, g, GAINS)
    assert f[0] < 0.0 and f[2] > m * g


def test_rc_margin_moves_the_singularity_out_by_delta():
    """With rc_margin_m = δ the planar field is the SPEC's field of a cylinder of radius
    r_c + δ: equal at the same point, and clamped (its largest value) already at r_c + δ."""
    ob = Obstacle(0.0, 0.0, 12.0, 2.0, 1.0)
    wide = Obstacle(0.0, 0.0, 12.0, 2.0, 1.3)
    g = APFGains(rc_margin_m=0.3)
    for d in (1.35, 1.5, 1.9):
        assert planar_repulsion(d, 0.0, ob, g) == pytest.approx(planar_repulsion(d, 0.0, wide, GAINS), rel=1e-12)
    # at r_c + δ the margin's field is already at its clamp, far above the SPEC's field there
    at = planar_repulsion(1.3, 0.0, ob, g)[0]
    assert at > 100.0 * planar_repulsion(1.3, 0.0, ob, GAINS)[0] > 0.0
    # δ is capped at half of r_p − r_c: a huge margin still leaves a finite field band
    assert planar_repulsion(1.6, 0.0, ob, APFGains(rc_margin_m=5.0)) == pytest.approx(
        planar_repulsion(1.6, 0.0, Obstacle(0.0, 0.0, 12.0, 2.0, 1.5), GAINS), rel=1e-12)
    assert planar_repulsion(1.6, 0.0, ob, APFGains()) == planar_repulsion(1.6, 0.0, ob, GAINS)
