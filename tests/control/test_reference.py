"""Reference generator (SPEC §5): feasible-force projection and the virtual point mass."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.control.reference import ReferenceGenerator, project_force, speed_limit, top_guard_lift
from quadmodel.params import APFGains, FeasibleForce
from quadmodel.world import Obstacle

SETTINGS = settings(max_examples=200, deadline=None)
REL = 1e-9  # float slack on the inequalities

force = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def limits_case(draw):
    m = draw(st.floats(min_value=0.05, max_value=10.0))
    g = 9.81
    lim = FeasibleForce(
        lift_floor_frac=draw(st.floats(min_value=0.0, max_value=1.0)),
        tilt_max_deg=draw(st.floats(min_value=0.5, max_value=89.0)),
        thrust_frac=draw(st.floats(min_value=0.05, max_value=1.0)),
    )
    if draw(st.booleans()):
        f_total_max = math.inf
    else:
        # a feasible set: the thrust cap is above the lift floor
        t_min = lim.lift_floor_frac * m * g
        f_total_max = (t_min + draw(st.floats(min_value=1e-3, max_value=500.0))) / lim.thrust_frac
    return m, g, lim, f_total_max


@SETTINGS
@given(st.tuples(force, force, force), limits_case())
def test_projection_lands_in_feasible_set(F, case):
    m, g, lim, ftm = case
    (fx, fy, fz), cut = project_force(F, m, g, lim, ftm)
    assert all(math.isfinite(c) for c in (fx, fy, fz))
    t_min = lim.lift_floor_frac * m * g
    assert fz >= t_min * (1 - REL)
    hxy = math.hypot(fx, fy)
    assert hxy <= fz * math.tan(math.radians(lim.tilt_max_deg)) * (1 + REL) + 1e-12
    if math.isfinite(ftm):
        cap = lim.thrust_frac * ftm
        assert math.sqrt(fx * fx + fy * fy + fz * fz) <= cap * (1 + REL)
    # nothing cut ⇔ the input was returned unchanged
    if not cut:
        assert (fx, fy, fz) == F


@SETTINGS
@given(st.tuples(force, force, force), limits_case())
def test_projection_is_idempotent_and_keeps_direction(F, case):
    m, g, lim, ftm = case
    P1, _ = project_force(F, m, g, lim, ftm)
    P2, cut2 = project_force(P1, m, g, lim, ftm)
    assert P2 == pytest.approx(P1, rel=1e-9, abs=1e-9)
    # the horizontal part is only scaled, never turned or flipped
    h0, h1 = math.hypot(F[0], F[1]), math.hypot(P1[0], P1[1])
    if h0 > 1e-6 and h1 > 1e-9 * h0:
        assert F[0] * P1[0] + F[1] * P1[1] >= (1 - 1e-9) * h0 * h1


@SETTINGS
@given(
    limits_case(),
    st.floats(min_value=0.0, max_value=0.99),
    st.floats(min_value=-math.pi, max_value=math.pi),
    st.floats(min_value=0.0, max_value=0.99),
)
def test_feasible_forces_pass_through_uncut(case, s_lift, ang, s_tilt):
    m, g, lim, ftm = case
    t_min = lim.lift_floor_frac * m * g
    cap = lim.thrust_frac * ftm
    hi = min(cap, 10.0 * m * g + t_min)
    assume(hi > t_min * 1.01 + 1e-6)
    fz = t_min * 1.01 + 1e-6 + s_lift * (hi - t_min * 1.01 - 1e-6)
    hmax = fz * math.tan(math.radians(lim.tilt_max_deg))
    if math.isfinite(cap):
        hmax = min(hmax, math.sqrt(max(cap * cap - fz * fz, 0.0)))
    h = s_tilt * hmax
    F = (h * math.cos(ang), h * math.sin(ang), fz)
    P, cut = project_force(F, m, g, lim, ftm)
    assert not cut and P == F


def test_projection_concrete_cases():
    m, g = 0.55, 9.81
    lim = FeasibleForce()
    # pulling down → lifted to the floor
    (fx, fy, fz), cut = project_force((0.0, 0.0, -10.0), m, g, lim, math.inf)
    assert cut and fz == pytest.approx(0.5 * m * g) and fx == fy == 0.0
    # a purely horizontal demand is tilted to the 35° limit at the floor
    (fx, fy, fz), cut = project_force((10.0, 0.0, 0.0), m, g, lim, math.inf)
    assert cut and fx == pytest.approx(0.5 * m * g * math.tan(math.radians(35.0))) and fy == 0.0
    # total cap: 0.8 · 16 N = 12.8 N
    (fx, fy, fz), cut = project_force((0.0, 0.0, 100.0), m, g, lim, 16.0)
    assert cut and fz == pytest.approx(12.8) and fx == 0.0
    # NaN vertical is treated as infeasible (floor)
    (fx, fy, fz), cut = project_force((0.0, 0.0, math.nan), m, g, lim, math.inf)
    assert cut and fz == pytest.approx(0.5 * m * g)


def test_reference_generator_hover_stays_put():
    m, g, K = 0.55, 9.81, (0.01, 0.01, 0.01)
    rg = ReferenceGenerator(m, K, g, (), APFGains())
    p = (1.0, 2.0, 9.0)
    for _ in range(50):
        rg.force_update(p, (0.0, 0.0, 0.0), p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.inf)
        rg.propagate(0.004)
    out = rg.output()
    assert out.p_d == pytest.approx(p, abs=1e-9)
    assert out.F_ref == pytest.approx((0.0, 0.0, m * g), abs=1e-9)


def test_reference_generator_leash_reanchors():
    m, g, K = 0.55, 9.81, (0.01, 0.01, 0.01)
    rg = ReferenceGenerator(m, K, g, (Obstacle(0.0, 5.0, 12.0, 2.0, 1.0),), APFGains(), leash_m=2.0)
    rg.force_update((0.0, 0.0, 9.0), (0, 0, 0), (0.0, 0.0, 9.0), (0, 0, 0), (0, 0, 0), math.inf)
    assert rg.force_update((0.0, 0.0, 12.0), (0, 0, 0), (0.0, 0.0, 9.0), (0, 0, 0), (0, 0, 0), math.inf) is True
    assert rg.reanchor_count == 1
    assert rg.output().p_d == pytest.approx((0.0, 0.0, 12.0))
    assert rg.force_update((0.0, 0.0, 12.5), (0, 0, 0), (0.0, 0.0, 9.0), (0, 0, 0), (0, 0, 0), math.inf) is False


# --- issue-6 planner options (all off by default: the SPEC's reference) ------------------

M, G, KD = 0.55, 9.81, (0.01, 0.01, 0.01)
OB = Obstacle(0.0, 0.0, 11.0, 2.0, 1.0)


def _fly(rg: ReferenceGenerator, p0, v0, p_t, v_t, seconds: float, dt: float = 0.004):
    """Propagate the virtual mass from (p0, v0) toward a target moving at v_t; the path of
    p_d, the real state following it exactly (no leash breaks)."""
    rg.anchor(p0, v0)
    path = []
    for k in range(int(seconds / dt)):
        pt = (p_t[0] + v_t[0] * k * dt, p_t[1] + v_t[1] * k * dt, p_t[2])
        out = rg.output()
        rg.force_update(out.p_d, out.v_d, pt, v_t, (0.0, 0.0, 0.0), 16.0)
        rg.propagate(dt)
        path.append((rg.output().p_d, rg.output().v_d))
    return path


def test_top_guard_lift_off_by_default_and_binds_only_over_the_top():
    g = APFGains(top_guard_height_m=0.8)
    over, fast_down = (0.5, 0.0, 12.5), (0.0, 0.0, -3.0)
    assert top_guard_lift(over, fast_down, (OB,), APFGains(), M, 0.01, G) == -math.inf  # off: the SPEC
    assert top_guard_lift(over, fast_down, (OB,), g, M, 0.01, G) > M * G  # brakes the descent
    assert top_guard_lift(over, (0.0, 0.0, 0.5), (OB,), g, M, 0.01, G) == -math.inf  # climbing: free
    assert top_guard_lift((2.0, 0.0, 12.5), fast_down, (OB,), g, M, 0.01, G) == -math.inf  # clear of r_c + 0.5
    assert top_guard_lift((0.5, 0.0, 9.0), fast_down, (OB,), g, M, 0.01, G) == -math.inf  # side: planar's job
    # a fast horizontal approach widens the footprint by the distance covered while braking
    assert top_guard_lift((3.0, 0.0, 12.5), (-2.0, 0.0, -3.0), (OB,), g, M, 0.01, G) > M * G


def test_top_guard_stops_a_descending_reference_above_the_obstacle():
    """After an escape the reference comes down at 3 m/s toward the 9 m follow height while
    over an 11 m obstacle: with the guard it stops 0.8 m over the top (the SPEC's reference
    goes straight through it), then rejoins once the target has led it off the footprint."""
    kw = dict(m=M, K=KD, g=G, obstacles=(OB,))
    spec = _fly(ReferenceGenerator(gains=APFGains(), **kw), (0.3, 0.0, 13.5), (0.0, 0.0, -3.0),
                (0.3, 0.0, 9.0), (0.0, 0.0, 0.0), 3.0)  # fmt: skip
    assert min(p[2] for p, _ in spec) < OB.z_o  # the SPEC's reference enters the cylinder
    guarded = _fly(ReferenceGenerator(gains=APFGains(top_guard_height_m=0.8), **kw), (0.3, 0.0, 13.5),
                   (0.0, 0.0, -3.0), (0.3, 0.0, 9.0), (0.0, 0.0, 0.0), 6.0)  # fmt: skip
    z_low = min(p[2] for p, _ in guarded)
    assert OB.z_o + 0.7 < z_low < OB.z_o + 0.9  # held at z_o + 0.8 (no undershoot into the top)
    moving = _fly(ReferenceGenerator(gains=APFGains(top_guard_height_m=0.8), **kw), (0.3, 0.0, 13.5),
                  (0.0, 0.0, -3.0), (0.3, 0.0, 9.0), (0.0, 1.0, 0.0), 20.0)  # fmt: skip
    for p, _ in moving:  # never inside the cylinder, and down at the follow height at the end
        assert not (math.hypot(p[0], p[1]) < OB.r_c and p[2] < OB.z_o)
    assert moving[-1][0][2] == pytest.approx(9.0, abs=0.05)


def test_speed_limits_cap_descent_and_horizontal_speed():
    g = APFGains(v_down_max_mps=1.5, v_xy_max_mps=2.0)
    path = _fly(ReferenceGenerator(M, KD, G, (), g), (0.0, 0.0, 20.0), (0.0, 0.0, 0.0), (15.0, 0.0, 9.0),
                (0.0, 0.0, 0.0), 6.0)  # fmt: skip
    assert min(v[2] for _, v in path) > -1.5 - 0.05
    assert max(math.hypot(v[0], v[1]) for _, v in path) < 2.0 + 0.05
    free = _fly(ReferenceGenerator(M, KD, G, (), APFGains()), (0.0, 0.0, 20.0), (0.0, 0.0, 0.0),
                (15.0, 0.0, 9.0), (0.0, 0.0, 0.0), 6.0)  # fmt: skip
    assert min(v[2] for _, v in free) < -2.5 and max(math.hypot(v[0], v[1]) for _, v in free) > 3.0
    # the cap acts only along the velocity: a sideways force passes unchanged
    F = speed_limit((0.0, 3.0, M * G), (0.0, 0.0, 9.0), (3.0, 0.0, 0.0), (), M, KD, G, g)
    assert F[1] == 3.0 and F[0] < 0.0 and F[2] == M * G


def test_approach_braking_keeps_the_reference_outside_r_c_plus_delta():
    """Flying at a cylinder at 2.5 m/s (target behind it): with approach braking the
    reference slows on the √(2 a d) profile and stays outside r_c + δ; the field alone
    lets it reach deep into the margin band."""
    ob = Obstacle(4.0, 0.0, 12.0, 2.0, 1.0)

    def closest(gains: APFGains) -> float:
        path = _fly(ReferenceGenerator(M, KD, G, (ob,), gains), (0.0, 0.0, 9.0), (2.5, 0.0, 0.0),
                    (4.0, 0.0, 9.0), (0.0, 0.0, 0.0), 4.0)  # fmt: skip
        return min(math.hypot(p[0] - ob.x, p[1] - ob.y) for p, _ in path)

    delta = 0.3
    braked = closest(APFGains(rc_margin_m=delta, approach_brake_mps2=2.0))
    assert braked > ob.r_c + delta
    assert closest(APFGains(rc_margin_m=delta)) < braked - 0.05


def test_approach_braking_on_the_vehicle_backs_the_reference_away_from_an_intruding_vehicle():
    """An autopilot flew 0.7 m past its reference toward a cylinder: with approach_vehicle_gain
    the profile is taken at the nearer of the two, and a vehicle inside r_c + δ makes the
    reference back away; without it (or with the vehicle behind) the force is unchanged."""
    ob = Obstacle(4.0, 0.0, 12.0, 2.0, 1.0)
    on = APFGains(rc_margin_m=0.3, approach_brake_mps2=2.0, approach_vehicle_gain=2.0)
    off = APFGains(rc_margin_m=0.3, approach_brake_mps2=2.0)
    F0, p_r, v_r = (3.0, 0.0, M * G), (1.5, 0.0, 9.0), (0.5, 0.0, 0.0)  # 2.5 m from the axis, closing at 0.5
    # the reference's own profile allows 0.5 m/s here: no cap, with or without a vehicle behind it
    assert speed_limit(F0, p_r, v_r, (ob,), M, KD, G, off) == F0
    assert speed_limit(F0, p_r, v_r, (ob,), M, KD, G, on, (1.0, 0.0, 9.0)) == F0
    # the vehicle 0.2 m inside r_c + δ: the reference is pushed back (force away from the axis)
    back = speed_limit(F0, p_r, v_r, (ob,), M, KD, G, on, (2.9, 0.0, 9.0))
    assert back[0] < 0.0 and back[1] == 0.0 and back[2] == M * G
    assert speed_limit(F0, p_r, v_r, (ob,), M, KD, G, off, (2.9, 0.0, 9.0)) == F0
    # a vehicle just outside r_c + δ: the profile at its distance binds before the reference's
    near = speed_limit(F0, p_r, v_r, (ob,), M, KD, G, on, (2.65, 0.0, 9.0))
    assert near[0] < 0.0 and near[0] > back[0]


def test_reference_tilt_limit_applies_to_the_reference_only():
    lim = FeasibleForce(tilt_max_deg=35.0)
    rg = ReferenceGenerator(M, KD, G, (), APFGains(reference_tilt_max_deg=25.0), limits=lim)
    assert rg.limits.tilt_max_deg == 25.0 and lim.tilt_max_deg == 35.0
    rg.force_update((0.0, 0.0, 9.0), (0.0, 0.0, 0.0), (50.0, 0.0, 9.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 16.0)
    fx, _, fz = rg.output().F_ref
    assert math.degrees(math.atan2(fx, fz)) == pytest.approx(25.0)
    # a limit above the position loop's is no limit (never widens the SPEC's projection)
    assert ReferenceGenerator(M, KD, G, (), APFGains(reference_tilt_max_deg=60.0), limits=lim).limits is lim
