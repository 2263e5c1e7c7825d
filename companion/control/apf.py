"""Artificial potential fields (SPEC §5): backstepping attraction, improved repulsion
with the height factor, the paper-literal height form and the traditional baseline.

Pure functions of positions; plain floats (a call per control tick must be cheap), and
branch-free (quadmodel/xmath.py) so that the batch simulator runs the same source over
arrays of scenarios.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadmodel.params import IMPROVED, TRADITIONAL, APFGains
from quadmodel.world import Obstacle
from quadmodel.xmath import anyof, both, count, either, fmax, fmin, negate, where

Vec3 = tuple[float, float, float]


@dataclass(slots=True)
class RepulsionResult:
    force: Vec3
    trapped: bool  # some obstacle's trapped (height-factor) branch is active
    active: int  # number of obstacles exerting force

    def __init__(self, force: Vec3, trapped: bool, active: int) -> None:
        self.force = force
        self.trapped = trapped
        self.active = active


def attraction(p: Vec3, v: Vec3, p_t: Vec3, v_t: Vec3, a_t: Vec3, m: float, K: Vec3, g: float, gains: APFGains) -> Vec3:
    """Backstepping attraction (paper (12)–(14), masses restored per SPEC §5).

    z1 = p − p_target; v_d = −k1 z1 + ṗ_target; z2 = v − v_d;
    v̇_d = −k1 (v − ṗ_target) + p̈_target;
    F_attract = m(−k2 z2 − z1 + v̇_d) + K v + m g e3
    """
    k1, k2 = gains.k1, gains.k2

    def axis(i: int) -> float:
        z1 = p[i] - p_t[i]
        v_d = -k1[i] * z1 + v_t[i]
        z2 = v[i] - v_d
        vdot_d = -k1[i] * (v[i] - v_t[i]) + a_t[i]
        return m * (-k2[i] * z2 - z1 + vdot_d) + K[i] * v[i]

    return (axis(0), axis(1), axis(2) + m * g)


def planar_repulsion(dx: float, dy: float, ob: Obstacle, gains: APFGains) -> tuple[float, float]:
    """planar_i = k_rep · 4 (r_p² − r_c²)(r_p² − d²)/(d² − r_c²)³ · p_ixy  (= −∇R_i, points away).

    R_i = ((r_p² − d²)/(d² − r_c²))². Denominator floored (clamped singularity). With a
    tracking margin δ (gains.rc_margin_m) r_c reads r_c + δ throughout.
    """
    d2 = dx * dx + dy * dy
    rc = ob.r_c + fmin(gains.rc_margin_m, 0.5 * (ob.r_p - ob.r_c))
    rp2, rc2 = ob.r_p * ob.r_p, rc * rc
    den = fmax(d2 - rc2, gains.singular_floor * (rp2 - rc2))
    s = gains.k_rep * 4.0 * (rp2 - rc2) * (rp2 - d2) / (den * den * den)
    axis = d2 < 1e-18  # on the axis: push along +x deterministically
    return (where(axis, s * 1e-9, s * dx), where(axis, 0.0, s * dy))


def khatib_repulsion(dx: float, dy: float, ob: Obstacle, gains: APFGains) -> tuple[float, float]:
    """Traditional repulsion (paper (9)): k_ζ (1/ρ − 1/ρ_s)/ρ² along ∇ρ, ρ the distance
    to the collision cylinder's surface and ρ_s = r_p − r_c. Floored like the planar field."""
    d = math.sqrt(dx * dx + dy * dy)
    rs = ob.r_p - ob.r_c
    rho = fmax(d - ob.r_c, gains.singular_floor * rs)
    mag = gains.k_zeta * (1.0 / rho - 1.0 / rs) / (rho * rho)
    axis = d < 1e-9
    dd = where(axis, 1.0, d)
    return (where(axis, mag, mag * dx / dd), where(axis, 0.0, mag * dy / dd))


def repulsion(
    p: Vec3, p_t: Vec3, obstacles: tuple[Obstacle, ...], gains: APFGains, form: str = IMPROVED
) -> RepulsionResult:
    """Σ F_i over obstacles (paper (11), Algorithm 1), with the trap test
    Z_xy = |p_xy − p_target,xy| > 2 r_p."""
    x, y, z = p
    ex, ey = x - p_t[0], y - p_t[1]
    zxy = math.sqrt(ex * ex + ey * ey)  # not hypot: sqrt is IEEE-exact over arrays too
    fx = fy = fz = 0.0
    trapped = False
    active = 0
    for ob in obstacles:
        dx, dy = x - ob.x, y - ob.y
        inside = dx * dx + dy * dy < ob.r_p * ob.r_p
        if not anyof(inside):
            continue
        if form == TRADITIONAL:
            on = both(inside, z <= ob.z_o)
            if anyof(on):
                px, py = khatib_repulsion(dx, dy, ob, gains)
                fx, fy = where(on, fx + px, fx), where(on, fy + py, fy)
                active = active + count(on)
            continue
        # Inside r_c the paper's field is undefined; we keep pushing out with the
        # clamped value rather than switching off inside the collision cylinder.
        far = zxy > 2.0 * ob.r_p
        lift = both(both(inside, far), z < ob.z_o + ob.r_c)  # the trapped branch
        on = either(lift, both(both(inside, negate(far)), z <= ob.z_o))
        if not anyof(on):
            continue
        px, py = planar_repulsion(dx, dy, ob, gains)
        fx, fy = where(on, fx + px, fx), where(on, fy + py, fy)
        # height factor: clearance form (z_oi + r_c − z) or literal (z_oi − z)
        h = ob.z_o + ob.r_c + gains.clearance_margin_m - z if form == IMPROVED else ob.z_o - z
        fz = where(lift, fz + gains.k_h * 2.0 * (1.0 + zxy / (2.0 * ob.r_p)) * h, fz)
        trapped = either(trapped, lift)
        active = active + count(on)
    return RepulsionResult((fx, fy, fz), trapped, active)
