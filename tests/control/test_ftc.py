"""Adaptive backstepping FTC (SPEC §6): estimator bounds on a faulted mission,
finite bounded thrusts for any finite state, and the Lyapunov function V3 along
a simulated fault + disturbance run."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.control.controller import Controller
from companion.control.ftc import AdaptiveFTC, CommandFilter, euler_rate_matrix, euler_rate_matrix_inv
from companion.mission.runner import run_mission
from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.faults import Disturbance
from quadmodel.frames import euler_to_quat, quat_mul, quat_normalize, quat_to_euler
from quadmodel.params import ControllerConfig, FTCGains
from quadmodel.schema import load_mission
from quadmodel.state import TargetState, VehicleState
from quadmodel.vehicle import VehicleParams, effectiveness_matrix
from quadmodel.world import Obstacle

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = settings(max_examples=150, deadline=None)

PAPER = VehicleParams()
LIMITED = replace(PAPER, f_max=4.0)
LAGGED = replace(PAPER, f_max=4.0, motor_tau=0.02)
L = effectiveness_matrix(PAPER)
PAPER_OBSTACLES = (
    Obstacle(-1.0, 2.0, 12.0, 2.0, 1.0),
    Obstacle(1.0, 2.0, 12.0, 2.0, 1.0),
    Obstacle(0.5, 15.0, 12.0, 2.0, 1.0),
)


# --- (a) ρ̂ bounds on the paper mission, faulted from t = 5 s ---------------------------


@pytest.fixture(scope="module")
def paper_run():
    ms = load_mission(ROOT / "configs" / "missions" / "paper.toml")
    return run_mission(replace(ms, duration_s=8.0))


def test_rho_hat_approaches_rho_from_above_far_off_the_projection_floor(paper_run):
    """ftc.py projects ρ̂ onto [ρ_min, 1], so that range on a flight holds by construction.
    What the law itself does here: before the fault the upper projection engages (5–6 % of
    the ticks sit on 1); after it ρ̂ comes down toward ρ without passing it (closest 0.124
    above ρ, motor 4, by 8 s) and stays far above the floor ρ_min = 0.1 (lowest 0.624)."""
    log = paper_run.log
    t, rh, rho = log["t"], log["rho_hat"], log["rho"]
    assert rh.shape == (2001, 4) and np.all(np.isfinite(rh))
    assert (rh[t < 5.0] == 1.0).any(axis=0).all()
    after = t > 5.0
    assert (rh[after] - rho[after]).min() > 0.0  # 0.124: no overshoot past the true ρ
    assert rh.min() > 0.55  # 0.624 (ρ_min = 0.1)


def test_rho_hat_reacts_to_the_fault(paper_run):
    log = paper_run.log
    t, rh, rho = log["t"], log["rho_hat"], log["rho"]
    assert np.all(rho[t < 5.0] == 1.0) and np.allclose(rho[t > 5.1], [0.7, 0.5, 0.8, 0.5])
    # before the fault the estimate stays at 1; after it the weakest motors (2, 4) are found
    assert np.all(rh[t < 4.9] > 0.99)
    assert rh[-1, 1] < 0.7 and rh[-1, 3] < 0.7  # 0.656 and 0.624 at 8 s (ρ = 0.5)
    # f ≥ 0 is the allocator's clip; what the flight shows is that after the take-off
    # (motors 2 and 3 touch 0 N before 0.5 s) no motor is driven to that floor: 0.739 N
    f = log["f_cmd"]
    assert np.all(np.isfinite(f)) and f[t > 0.5].min() > 0.6


# --- (b) finite, bounded thrusts for any finite state -------------------------------------

ang = st.floats(min_value=-1.0, max_value=1.0)
rate = st.floats(min_value=-20.0, max_value=20.0)
height = st.floats(min_value=0.0, max_value=50.0)
huge = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


def _check_thrusts(f):
    """Finite thrusts for any finite input. Their range [0, f_max] is the allocator's final
    clip (and the lag lead's), so it holds by construction and is not asserted here; the
    allocator's limits and priorities are test_allocation's."""
    assert len(f) == 4 and all(math.isfinite(fi) for fi in f)


@SETTINGS
@given(
    eta=st.tuples(height, ang, ang, st.floats(-math.pi, math.pi)),
    omega=st.tuples(st.floats(-10.0, 10.0), rate, rate, rate),
    eta_d=st.tuples(height, ang, ang, st.floats(-math.pi, math.pi)),
    params=st.sampled_from([LIMITED, LAGGED]),
    ticks=st.integers(min_value=1, max_value=4),
)
def test_ftc_thrusts_finite_and_bounded(eta, omega, eta_d, params, ticks):
    ftc = AdaptiveFTC(params, L, FTCGains(), 1.0 / 250.0)
    for k in range(ticks):
        out = ftc.update(k / 250.0, eta, omega, eta_d)
        _check_thrusts(out.f)
        assert all(math.isfinite(v) for v in out.z4 + out.z5 + out.e)
        # (their ranges [ρ_min, 1] and [0, D̄_max] are the projection's clamp: see
        # test_projection_puts_the_estimates_on_its_bounds)
        assert all(math.isfinite(v) for v in out.rho_hat + out.dbar_hat)


@SETTINGS
@given(
    eta=st.tuples(huge, huge, huge, huge),
    omega=st.tuples(huge, huge, huge, huge),
    eta_d=st.tuples(huge, huge, huge, huge),
    params=st.sampled_from([LIMITED, LAGGED]),
)
def test_ftc_extreme_finite_inputs_give_no_nan(eta, omega, eta_d, params):
    ftc = AdaptiveFTC(params, L, FTCGains(), 1.0 / 250.0)
    for k in range(3):
        out = ftc.update(k / 250.0, eta, omega, eta_d)
        _check_thrusts(out.f)
        assert all(math.isfinite(r) for r in out.rho_hat + out.dbar_hat)


@pytest.mark.parametrize("v", [1e6, -1e6])
def test_ftc_all_extreme_corners(v):
    for params in (LIMITED, LAGGED):
        ftc = AdaptiveFTC(params, L, FTCGains(), 1.0 / 250.0)
        for k in range(3):
            out = ftc.update(k / 250.0, (v,) * 4, (v,) * 4, (-v,) * 4)
            _check_thrusts(out.f)


@st.composite
def unit_quats(draw):
    c = st.floats(min_value=-1.0, max_value=1.0)
    q = draw(st.tuples(c, c, c, c))
    n = math.sqrt(sum(x * x for x in q))
    if n < 1e-3:
        return (1.0, 0.0, 0.0, 0.0)
    return tuple(x / n for x in q)


POSITIONS = st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(0.0, 50.0))
VELOCITIES = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-20, 20))


@SETTINGS
@given(
    p=POSITIONS,
    v=VELOCITIES,
    q=unit_quats(),
    w=st.tuples(rate, rate, rate),
    tp=st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(0.5, 20.0)),
    tv=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.just(0.0)),
    heading=st.sampled_from(["fixed", "target"]),
    params=st.sampled_from([LIMITED, LAGGED]),
)
def test_controller_update_finite_and_bounded(p, v, q, w, tp, tv, heading, params):
    ctrl = Controller(params, ControllerConfig(heading=heading), PAPER_OBSTACLES)
    s = VehicleState(0.0, p, v, q, w)
    target = TargetState(tp, tv, (0.0, 0.0, 0.0))
    for k in range(3):
        step = ctrl.update(replace(s, t=k / 250.0), target)
        _check_thrusts(step.f)
        assert all(math.isfinite(c) for c in step.ref.p_d + step.att.Omega)
        assert math.isfinite(step.att.phi_d) and math.isfinite(step.att.theta_d)


@SETTINGS
@given(
    p=POSITIONS,
    v=VELOCITIES,
    q=unit_quats(),
    w=st.tuples(rate, rate, rate),
)
def test_controller_update_unsaturated_paper_vehicle(p, v, q, w):
    ctrl = Controller(PAPER, ControllerConfig(), PAPER_OBSTACLES)
    step = ctrl.update(VehicleState(0.0, p, v, q, w), TargetState((0.0, 0.0, 9.0), (0.0, 0.5, 0.0), (0, 0, 0)))
    _check_thrusts(step.f)


def test_projection_puts_the_estimates_on_its_bounds():
    """The projection, exercised: with γ1 = γ2 = 1e4 one tick's raw update leaves [ρ_min, 1]
    on every motor (two each way) and passes D̄_max on every channel. The code's ρ̂ and D̄̂ are
    the SPEC transcription's clipped values, each on its bound (a missing or misplaced
    projection fails here)."""
    G = FTCGains(k3=(2.0, 3.0, 3.0, 2.0), k4=(3.0, 5.0, 5.0, 3.0), gamma1=(1e4,) * 4, gamma2=(1e4,) * 4)
    dt, eta_d, omega = 1.0 / 250.0, (5.0, 0.0, 0.0, 0.0), (0.1, 0.2, -0.1, 0.05)
    eta = (5.05, 0.02, -0.02, 0.01)
    _, _, _, rho_ref, dbar_ref = _spec_tick(PAPER, G, eta, omega, eta_d, [0.6] * 4, [0.2] * 4, dt)
    ftc = AdaptiveFTC(PAPER, L, G, dt)
    ftc.rho_hat, ftc.dbar_hat = [0.6] * 4, [0.2] * 4
    out = ftc.update(0.0, eta, omega, eta_d)
    assert not out.alloc.saturated
    assert out.rho_hat == list(rho_ref) == [G.rho_min, 1.0, 1.0, G.rho_min]
    assert out.dbar_hat == list(dbar_ref) == [G.dbar_max] * 4


# --- helpers of the FTC ------------------------------------------------------------------


@given(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4))
@settings(max_examples=50, deadline=None)
def test_euler_rate_matrix_inverse(phi, theta):
    W = np.array(euler_rate_matrix(phi, theta))
    Wi = np.array(euler_rate_matrix_inv(phi, theta))
    assert np.allclose(W @ Wi, np.eye(3), atol=1e-9 / math.cos(theta) ** 2)


def test_command_filter_tracks_a_step_with_its_derivative():
    dt = 1.0 / 1000.0
    cf = CommandFilter(1, 60.0, 1.0, dt)
    x, xd = cf.update([0.0])
    assert x == [0.0] and xd == [0.0]
    xs, xds = [], []
    for _ in range(500):
        x, xd = cf.update([1.0])
        xs.append(x[0])
        xds.append(xd[0])
    assert xs[-1] == pytest.approx(1.0, abs=1e-6)
    assert max(xs) <= 1.0 + 1e-9  # critically damped: no overshoot
    # the derivative output is the derivative of the output
    num = [(b - a) / dt for a, b in zip(xs, xs[1:])]
    mid = [(a + b) / 2 for a, b in zip(xds, xds[1:])]
    assert np.allclose(num, mid, atol=0.05 * max(xds))


# --- (c) Lyapunov function V3 along a faulted, disturbed run -----------------------------

RHO_TRUE = (0.7, 0.5, 0.8, 0.5)
D_AMP = 0.05  # paper disturbance D = 0.05 sin t on [ż, φ̇, θ̇, ψ̇]; D̄ = 0.05


def _lyapunov_run(dt: float, sat: str, T: float = 6.0):
    G = FTCGains(sat=sat)
    ftc = AdaptiveFTC(PAPER, L, G, dt)
    plant = QuadrotorPlant(PAPER)
    eta_d = (5.0, 0.05, -0.04, 0.1)  # hover at 5 m with a small attitude demand
    s = PlantState.at_rest((0.0, 0.0, 4.9))  # start near it: 10 cm low, level, heading 0
    s.x[6:10] = list(euler_to_quat(0.0, 0.0, 0.0))
    V3 = []
    for k in range(int(round(T / dt)) + 1):
        t = k * dt
        x = s.x
        phi, theta, psi = quat_to_euler((x[6], x[7], x[8], x[9]))
        out = ftc.update(t, (x[2], phi, theta, psi), (x[5], x[10], x[11], x[12]), eta_d)
        assert not out.alloc.saturated
        v = 0.5 * sum(z * z for z in out.z4) + 0.5 * sum(z * z for z in out.z5)
        v += sum((RHO_TRUE[i] - out.rho_hat[i]) ** 2 / (2.0 * G.gamma1[i]) for i in range(4))
        v += sum((D_AMP - out.dbar_hat[j]) ** 2 / (2.0 * G.gamma2[j]) for j in range(4))
        V3.append(v)
        d = D_AMP * math.sin(t)
        s = plant.step(s, out.f, dt, RHO_TRUE, Disturbance(D=(d, d, d, d)))
    return np.array(V3), out


@pytest.mark.parametrize("dt", [1.0 / 1000.0, 1.0 / 250.0])
@pytest.mark.parametrize("sat", ["tanh", "sgn"])
def test_lyapunov_V3_non_increasing(dt, sat):
    """V̇3 ≤ −k3|z4|² − k4|z5|² in continuous time (SPEC §6). Deviations in the code:
    the tanh boundary layer leaves a residual ≤ Σ a1_j D̄̂_j ε·0.28 ≈ 6e-3/s (ε = 0.01,
    D̄̂ ≤ 0.5), the command filters replace η̇_d, ω̇_d, and the loop is sampled (ZOH).
    Measured (this plant, these gains): the largest single-step increase is ≤ 0 for tanh
    and ≈ 1e-6·V3(0) (1 kHz) / 3e-5·V3(0) (250 Hz) for sgn (chattering); V3 falls from
    ≈ 8.2–8.4 to < 1 % of it in 6 s. Tolerance: no step may raise V3 by more than
    1e-4·V3(0), and no excursion above a running minimum may exceed 1e-3·V3(0) —
    two orders above what was measured, far below any real instability."""
    V3, out = _lyapunov_run(dt, sat)
    assert np.all(np.isfinite(V3))
    V0 = V3[0]
    assert V0 > 5.0  # dominated by the ρ̃ term: the estimator starts at ρ̂ = 1
    steps = np.diff(V3)
    assert steps.max() <= 1e-4 * V0, f"V3 rose by {steps.max():.3g} in one step (V3(0) = {V0:.3g})"
    rise = (V3 - np.minimum.accumulate(V3)).max()
    assert rise <= 1e-3 * V0, f"V3 rose by {rise:.3g} over its running minimum"
    assert V3[-1] < 0.02 * V0
    # the estimate converged to the true effectiveness (persistently excited by the disturbance)
    assert out.rho_hat == pytest.approx(RHO_TRUE, abs=0.05)  # from errors up to 0.5 at t = 0


# --- one tick against an independent transcription of SPEC §6 ---------------------------


def _spec_tick(P, G, eta, omega, eta_d, rho_hat, dbar_hat, dt):
    """First tick (filters just reset: η̇_d = ω̇_d = 0, ∫e = 0), written from the SPEC with numpy."""
    a1, a2, k3, k4 = (np.array(v) for v in (G.a1, G.a2, G.k3, G.k4))
    e = np.array(eta) - np.array(eta_d)
    e[3] = (e[3] + math.pi) % (2 * math.pi) - math.pi
    z4 = a1 * e
    sz = np.tanh(z4 / G.eps) if G.sat == "tanh" else np.sign(z4)
    phi, th = eta[1], eta[2]
    W = np.array(euler_rate_matrix(phi, th))
    H1 = np.eye(4)
    H1[1:, 1:] = W
    A1H1 = np.diag(a1) @ H1
    omega_d = np.linalg.solve(A1H1, -a1 * sz * np.array(dbar_hat) - a2 * e - k3 * z4)
    z5 = np.array(omega) - omega_d
    zd, p, q, r = omega
    h2 = np.array(
        [
            -P.g - P.K[2] * zd / P.m,
            (P.Jy - P.Jz) / P.Jx * q * r,
            (P.Jz - P.Jx) / P.Jy * p * r,
            (P.Jx - P.Jy) / P.Jz * p * q,
        ]
    )
    nu = -k4 * z5 - A1H1.T @ z4 - h2
    B = np.diag([math.cos(phi) * math.cos(th) / P.m, 1 / P.Jx, 1 / P.Jy, 1 / P.Jz]) @ np.array(L)
    f = np.linalg.solve(B @ np.diag(rho_hat), nu)
    rho_next = np.clip(np.array(rho_hat) + dt * np.array(G.gamma1) * (z5 @ B) * f, G.rho_min, 1.0)
    dbar_next = np.clip(np.array(dbar_hat) + dt * np.array(G.gamma2) * a1 * np.abs(z4), 0.0, G.dbar_max)
    return f, z4, z5, rho_next, dbar_next


small = st.floats(min_value=-0.03, max_value=0.03)


@settings(max_examples=100, deadline=None)
@given(
    de=st.tuples(st.floats(-0.2, 0.2), small, small, small),
    omega=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
    eta_d=st.tuples(st.floats(1.0, 20.0), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.0, 3.0)),
    rho_hat=st.lists(st.floats(0.5, 1.0), min_size=4, max_size=4),
    dbar_hat=st.lists(st.floats(0.0, 0.3), min_size=4, max_size=4),
    sat=st.sampled_from(["tanh", "sgn"]),
)
def test_ftc_tick_matches_the_spec_equations(de, omega, eta_d, rho_hat, dbar_hat, sat):
    G = FTCGains(sat=sat, k3=(2.0, 3.0, 3.0, 2.0), k4=(3.0, 5.0, 5.0, 3.0))  # mild gains: no saturation
    dt = 1.0 / 250.0
    eta = tuple(d + e for d, e in zip(eta_d, de))
    f_ref, z4_ref, z5_ref, rho_ref, dbar_ref = _spec_tick(PAPER, G, eta, omega, eta_d, rho_hat, dbar_hat, dt)
    assume(f_ref.min() > 0.0)
    ftc = AdaptiveFTC(PAPER, L, G, dt)
    ftc.rho_hat = list(rho_hat)
    ftc.dbar_hat = list(dbar_hat)
    out = ftc.update(0.0, eta, omega, eta_d)
    assert not out.alloc.saturated
    assert out.z4 == pytest.approx(list(z4_ref), rel=1e-9, abs=1e-12)
    assert out.z5 == pytest.approx(list(z5_ref), rel=1e-9, abs=1e-9)
    assert out.f == pytest.approx(list(f_ref), rel=1e-8, abs=1e-9)
    assert out.rho_hat == pytest.approx(list(rho_ref), rel=1e-9, abs=1e-12)
    assert out.dbar_hat == pytest.approx(list(dbar_ref), rel=1e-9, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.floats(-1.3, 1.3), st.floats(-1.3, 1.3), st.floats(-3.0, 3.0), st.integers(0, 2))
def test_euler_rate_matrix_matches_quaternion_kinematics(phi, theta, psi, axis):
    """Column j of W is the Euler-angle rate produced by a unit body rate about axis j."""
    q = euler_to_quat(phi, theta, psi)
    w = [0.0, 0.0, 0.0]
    w[axis] = 1.0
    h = 1e-6

    def euler_after(s):
        dq = quat_mul(q, (0.0, *w))
        return quat_to_euler(quat_normalize(tuple(a + 0.5 * s * b for a, b in zip(q, dq))))

    ep, em = euler_after(h), euler_after(-h)
    rates = [((a - b + math.pi) % (2 * math.pi) - math.pi) / (2 * h) for a, b in zip(ep, em)]
    W = euler_rate_matrix(phi, theta)
    assert rates == pytest.approx([W[0][axis], W[1][axis], W[2][axis]], rel=1e-5, abs=1e-5)
