"""Reference generator (SPEC §5): the APF force drives a virtual point mass whose
position is the reference p_d; the force is projected onto what the vehicle can
produce, and the virtual state is leashed to the real one.

    v̇_r = m⁻¹(−K v_r + F_all) − g e3,   ṗ_r = v_r,   p_d = p_r
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from companion.control.apf import attraction, repulsion
from quadmodel.params import IMPROVED, TRADITIONAL, APFGains, FeasibleForce
from quadmodel.world import Obstacle
from quadmodel.xmath import anyof, both, count, either, fmax, fmin, negate, where

Vec3 = tuple[float, float, float]


def project_force(F: Vec3, m: float, g: float, lim: FeasibleForce, f_total_max: float) -> tuple[Vec3, bool]:
    """Project F onto the feasible set; vertical first, then tilt, then total thrust.

    Returns the projected force and whether anything was cut.
    """
    fx, fy, fz = F
    # NaN → 0, ±inf → a huge finite push
    cut = negate(both(math.isfinite(fx), math.isfinite(fy)))
    fx = where(cut, where(fx != fx, 0.0, fmax(fmin(fx, 1e12), -1e12)), fx)
    fy = where(cut, where(fy != fy, 0.0, fmax(fmin(fy, 1e12), -1e12)), fy)
    t_min = lim.lift_floor_frac * m * g
    low = negate(fz >= t_min)
    fz = where(low, t_min, fz)
    fmax_ = lim.thrust_frac * f_total_max
    high = fz > fmax_
    fz = where(high, fmax_, fz)
    hmax = fz * math.tan(math.radians(lim.tilt_max_deg))
    hmax = where(math.isfinite(fmax_), fmin(hmax, math.sqrt(fmax(fmax_ * fmax_ - fz * fz, 0.0))), hmax)
    h = math.sqrt(fx * fx + fy * fy)  # not hypot: sqrt is IEEE-exact over arrays too
    over = h > hmax
    s = hmax / where(over, h, 1.0)
    fx, fy = where(over, fx * s, fx), where(over, fy * s, fy)
    return (fx, fy, fz), either(either(cut, low), either(high, over))


# Top guard: gain of the guard's vertical-velocity loop (1/s) and the climb rate per metre
# the reference is below the guard height (1/s).
GUARD_KV: Final = 5.0
GUARD_CLIMB: Final = 2.0


def top_guard_lift(p: Vec3, v: Vec3, obstacles: tuple[Obstacle, ...], gains: APFGains, m: float, Kz: float,
                   g: float) -> float:  # fmt: skip
    """The least vertical force that keeps the reference from coming down onto an obstacle's
    top (APFGains.top_guard_*); -inf when no obstacle's guard binds.

    Over obstacle i (z > z_oi − h, and d < r_c + margin + |v_xy| t_stop: within the
    footprint or reaching it before a descent at v_z could be stopped, t_stop = −v_z / a_b)
    the descent rate is bounded by a braking profile that stops at z_f = z_oi + h:
    v_z ≥ −√(2 a_b (z − z_f)) above z_f, and a climb of GUARD_CLIMB·(z_f − z) below it. A
    velocity loop (with the profile's deceleration as feed-forward) gives the force; the
    caller takes max(F_z, this).
    """
    h = gains.top_guard_height_m
    if h <= 0.0:
        return -math.inf
    x, y, z = p
    ab = gains.top_guard_brake_mps2
    v_min = -math.inf
    ff = 0.0  # the braking profile's deceleration, where it binds
    reach = math.sqrt(v[0] * v[0] + v[1] * v[1]) * fmax(-v[2], 0.0) / ab
    for ob in obstacles:
        r = ob.r_c + gains.top_guard_margin_m + reach
        dx, dy = x - ob.x, y - ob.y
        over = both(z >= ob.z_o - h, dx * dx + dy * dy < r * r)
        if not anyof(over):
            continue
        gap = z - (ob.z_o + h)
        vm = where(gap > 0.0, -math.sqrt(2.0 * ab * fmax(gap, 0.0)), -GUARD_CLIMB * gap)
        tighter = both(over, vm > v_min)
        v_min = where(tighter, vm, v_min)
        ff = where(tighter, where(gap > 0.0, ab, 0.0), ff)
    binds = v[2] < v_min
    if not anyof(binds):
        return -math.inf
    return where(binds, m * (g + ff + GUARD_KV * (v_min - v[2])) + Kz * v[2], -math.inf)


def speed_limit(F: Vec3, p: Vec3, v: Vec3, obstacles: tuple[Obstacle, ...], m: float, K: Vec3, g: float,
                gains: APFGains, p_vehicle: Vec3 | None = None) -> Vec3:  # fmt: skip
    """Cap the force so the virtual mass's descent rate and horizontal speed return to
    APFGains.v_down_max_mps / v_xy_max_mps, and its closing speed on each obstacle to the
    approach-braking profile (a velocity loop of gain GUARD_KV on the excess, with the
    profile's deceleration as feed-forward). Each cap limits only the force along its own
    direction, so the sideways push of the repulsion is kept. With p_vehicle (and
    APFGains.approach_vehicle_gain > 0) the profile also holds at the vehicle's distance, and
    backs the reference away while the vehicle is inside r_c + δ."""
    fx, fy, fz = F
    ab = gains.approach_brake_mps2
    kv = gains.approach_vehicle_gain
    if ab < math.inf:
        delta = gains.rc_margin_m
        for ob in obstacles:
            dx, dy = p[0] - ob.x, p[1] - ob.y
            d = math.sqrt(dx * dx + dy * dy)
            below = both(p[2] < ob.z_o + gains.top_guard_height_m, d >= 1e-9)
            if not anyof(below):
                continue
            dd = where(below, d, 1.0)
            nx, ny = -dx / dd, -dy / dd  # toward the obstacle's axis
            close = v[0] * nx + v[1] * ny
            rc = ob.r_c + fmin(delta, 0.5 * (ob.r_p - ob.r_c))
            c_max = math.sqrt(2.0 * ab * fmax(d - rc, 0.0))
            if kv > 0.0 and p_vehicle is not None:
                ex, ey = p_vehicle[0] - ob.x, p_vehicle[1] - ob.y
                gap_v = math.sqrt(ex * ex + ey * ey) - rc
                c_max = fmin(c_max, where(gap_v > 0.0, math.sqrt(2.0 * ab * fmax(gap_v, 0.0)), kv * gap_v))
            closing = both(below, close > c_max)  # faster than the profile (c_max < 0: backing away)
            if not anyof(closing):
                continue
            along = fx * nx + fy * ny
            cap = (K[0] * nx * nx + K[1] * ny * ny) * close - m * (ab + GUARD_KV * (close - c_max))
            act = both(closing, along > cap)
            fx, fy = where(act, fx + (cap - along) * nx, fx), where(act, fy + (cap - along) * ny, fy)
    vdn = gains.v_down_max_mps
    fz = where(v[2] < -vdn, fmax(fz, m * (g + GUARD_KV * (-vdn - v[2])) + K[2] * v[2]), fz)
    s = math.sqrt(v[0] * v[0] + v[1] * v[1])
    vmax = gains.v_xy_max_mps
    fast = s > vmax
    ss = where(fast, s, 1.0)
    ux, uy = v[0] / ss, v[1] / ss
    along = fx * ux + fy * uy
    cap = (K[0] * ux * ux + K[1] * uy * uy) * s - m * GUARD_KV * (s - vmax)
    act = both(fast, along > cap)
    fx, fy = where(act, fx + (cap - along) * ux, fx), where(act, fy + (cap - along) * uy, fy)
    return (fx, fy, fz)


@dataclass
class ReferenceOutput:
    p_d: Vec3
    v_d: Vec3
    F_ref: Vec3  # force the virtual mass is driven with (feed-forward for the position loop)
    trapped: bool
    projected: bool
    reanchored: bool

    def __init__(self, p_d: Vec3, v_d: Vec3, F_ref: Vec3, trapped: bool, projected: bool, reanchored: bool) -> None:
        self.p_d = p_d
        self.v_d = v_d
        self.F_ref = F_ref
        self.trapped = trapped
        self.projected = projected
        self.reanchored = reanchored


class ReferenceGenerator:
    """Virtual point mass under the APF force. `force_update` runs at the APF rate,
    `propagate` at the control rate with the force held in between."""

    def __init__(
        self,
        m: float,
        K: Vec3,
        g: float,
        obstacles: tuple[Obstacle, ...],
        gains: APFGains,
        form: str = IMPROVED,
        limits: FeasibleForce = FeasibleForce(),
        leash_m: float = 2.0,
    ) -> None:
        self.m, self.K, self.g = m, K, g
        self.obstacles = obstacles
        self.gains = gains
        self.form = form
        self.limits = limits
        if gains.reference_tilt_max_deg < limits.tilt_max_deg:
            self.limits = FeasibleForce(limits.lift_floor_frac, gains.reference_tilt_max_deg, limits.thrust_frac)
        self.leash_m = leash_m
        self.p_r: list[float] | None = None
        self.v_r = [0.0, 0.0, 0.0]
        self.F = (0.0, 0.0, m * g)
        self.trapped = False
        self.projected = False
        self.reanchor_count = 0

    def anchor(self, p: Vec3, v: Vec3) -> None:
        self.p_r = [p[0], p[1], p[2]]
        self.v_r = [v[0], v[1], v[2]]

    def force_update(self, p: Vec3, v: Vec3, p_t: Vec3, v_t: Vec3, a_t: Vec3, f_total_max: float) -> bool:
        """Evaluate F_all = Σ F_i + F_attract at the virtual state; re-anchor on leash break.

        Returns True if the virtual state was re-anchored to the real one.
        """
        re = False
        if self.p_r is None:
            self.anchor(p, v)
        else:
            p0, v0 = self.p_r, self.v_r
            dx, dy, dz = p[0] - p0[0], p[1] - p0[1], p[2] - p0[2]
            re = dx * dx + dy * dy + dz * dz > self.leash_m * self.leash_m
            if anyof(re):
                self.p_r = [where(re, p[0], p0[0]), where(re, p[1], p0[1]), where(re, p[2], p0[2])]
                self.v_r = [where(re, v[0], v0[0]), where(re, v[1], v0[1]), where(re, v[2], v0[2])]
                self.reanchor_count = self.reanchor_count + count(re)
        pr = (self.p_r[0], self.p_r[1], self.p_r[2])  # type: ignore[index]
        vr = (self.v_r[0], self.v_r[1], self.v_r[2])
        fa = attraction(pr, vr, p_t, v_t, a_t, self.m, self.K, self.g, self.gains)
        rep = repulsion(pr, p_t, self.obstacles, self.gains, self.form)
        F = (fa[0] + rep.force[0], fa[1] + rep.force[1], fa[2] + rep.force[2])
        if self.form != TRADITIONAL:  # the traditional baseline stays the paper's (6)–(9)
            fz_min = top_guard_lift(pr, vr, self.obstacles, self.gains, self.m, self.K[2], self.g)
            F = (F[0], F[1], where(F[2] < fz_min, fz_min, F[2]))
            F = speed_limit(F, pr, vr, self.obstacles, self.m, self.K, self.g, self.gains, p)
        self.F, self.projected = project_force(F, self.m, self.g, self.limits, f_total_max)
        self.trapped = rep.trapped
        return re

    def acceleration(self) -> Vec3:
        """The virtual mass's acceleration under the held force, v̇_r = m⁻¹(−K v_r + F_all) − g e3:
        the reference's acceleration, sent as feed-forward to autopilots that take it."""
        m, K, F, vr = self.m, self.K, self.F, self.v_r
        return ((-K[0] * vr[0] + F[0]) / m, (-K[1] * vr[1] + F[1]) / m, (-K[2] * vr[2] + F[2]) / m - self.g)

    def propagate(self, dt: float) -> None:
        """Integrate the virtual mass over dt with the held force (constant-acceleration step)."""
        assert self.p_r is not None, "force_update must run first"
        a = self.acceleration()
        pr, vr = self.p_r, self.v_r
        for i in range(3):  # new values, not in place: over arrays the outputs share them
            pr[i] = pr[i] + (vr[i] * dt + 0.5 * a[i] * dt * dt)
            vr[i] = vr[i] + a[i] * dt

    def output(self, reanchored: bool = False) -> ReferenceOutput:
        assert self.p_r is not None
        return ReferenceOutput(
            (self.p_r[0], self.p_r[1], self.p_r[2]),
            (self.v_r[0], self.v_r[1], self.v_r[2]),
            self.F,
            self.trapped,
            self.projected,
            reanchored,
        )
