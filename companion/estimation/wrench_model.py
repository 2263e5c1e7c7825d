"""The wrench balance of the truth model (SPEC §4), stated once for every estimator:

    w = [u; τ] = L · diag(f) · ρ,   u = (m (a + g e3) + K v) · R e3,   τ = J ω̇ + ω × J ω

with f the applied thrusts (the commands through the nominal first-order motor lag).
companion/estimation/wrench.py fits ρ to it tick by tick, companion/replay/passive.py
over a recorded log (its arrays), companion/estimation/predictor.py integrated between measured
states. Pure and branch-free, so one source runs on floats (compiled, FAST_MODULES) and
on numpy arrays (quadmodel/arraymode.py's copy). Each function keeps the float operations
in the order its callers had them, so their results are unchanged bit for bit.
"""

from __future__ import annotations

Vec3 = tuple[float, float, float]


def thrust_axis(q: tuple[float, float, float, float]) -> Vec3:
    """R(q) e3 for the quaternion (w, x, y, z): the body thrust axis in the world."""
    qw, qx, qy, qz = q
    return 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)


def translational(m: float, g: float, K: Vec3, a: Vec3, v: Vec3) -> Vec3:
    """m (a + g e3) + K v: the force the thrust balances (world frame). The predictor's
    integrated form passes m = 1, a = Δv, g = g Δt, K/m and ∫v dt."""
    return m * a[0] + K[0] * v[0], m * a[1] + K[1] * v[1], m * (a[2] + g) + K[2] * v[2]


def collective(m: float, g: float, K: Vec3, a: Vec3, v: Vec3, e3: Vec3) -> float:
    """u = (m (a + g e3) + K v) · R e3, the collective thrust the motion asks for."""
    f0, f1, f2 = translational(m, g, K, a, v)
    return f0 * e3[0] + f1 * e3[1] + f2 * e3[2]


def gyroscopic(J: Vec3, w: Vec3, c: float = 1.0) -> Vec3:
    """c · ω × J ω for a diagonal J. c scales (J_j − J_k) before the rates multiply (the
    predictor's trapezoid weight ½T); c = 1 is exact, so the plain term is unchanged."""
    Jx, Jy, Jz = J
    p, q, r = w
    return c * (Jz - Jy) * q * r, c * (Jx - Jz) * p * r, c * (Jy - Jx) * p * q


def torque(J: Vec3, wdot: Vec3, w: Vec3) -> Vec3:
    """τ = J ω̇ + ω × J ω (diagonal J): the torques the rotation asks for."""
    g0, g1, g2 = gyroscopic(J, w)
    return J[0] * wdot[0] + g0, J[1] * wdot[1] + g1, J[2] * wdot[2] + g2


def motor_lag(c: float, f: float, a: float) -> float:
    """The nominal first-order motor lag: thrust f a step later under command c, with
    a = exp(−dt/τ_m) (also the interval mean of the step response, with a its weight)."""
    return c + (f - c) * a
