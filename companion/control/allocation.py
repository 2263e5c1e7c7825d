"""Control allocation with saturation priority (SPEC §6).

Desired wrench w = [u, τx, τy, τz] (lift N, body FLU torques N·m) → motor thrusts
f = diag(ρ̂)⁻¹ L⁻¹ w, limited to [0, f_max]. When it does not fit, yaw is given up
first, then roll/pitch, and lift is kept (clipped only if it alone cannot fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadmodel.vehicle import invert4
from quadmodel.xmath import allof, both, either, fmax, fmin, negate, where


@dataclass(slots=True)
class Allocation:
    f: list[float]  # motor thrusts (N), within [0, f_max]
    saturated: bool  # some demand had to be cut
    yaw_scale: float  # fraction of the yaw torque kept
    rp_scale: float  # fraction of the roll/pitch torque kept

    def __init__(self, f: list[float], saturated: bool, yaw_scale: float, rp_scale: float) -> None:
        self.f = f
        self.saturated = saturated
        self.yaw_scale = yaw_scale
        self.rp_scale = rp_scale


def _max_scale(b: list[float], d: list[float], hi: list[float]) -> float:
    """Largest s in [0, 1] with 0 ≤ b_i + s d_i ≤ hi_i for all i (b already feasible)."""
    s = 1.0
    for bi, di, hii in zip(b, d, hi):
        up, down = di > 1e-15, di < -1e-15
        dd = where(either(up, down), di, 1.0)
        s = where(up, fmin(s, (hii - bi) / dd), where(down, fmin(s, -bi / dd), s))
    return fmax(s, 0.0)


def _fits(f: float, hi: float) -> bool:
    return both(f >= 0.0, f <= hi)


class Allocator:
    def __init__(self, L: tuple[tuple[float, ...], ...], f_max: float) -> None:
        Linv = invert4(L)
        # columns of L⁻¹: thrust pattern per unit of lift, roll, pitch, yaw
        self.cols = [[Linv[i][j] for i in range(4)] for j in range(4)]
        self.f_max = f_max

    def max_lift(self, rho_hat: list[float]) -> float:
        """Largest collective lift with zero torque: u such that L⁻¹[u,0,0,0]/ρ̂ ≤ f_max."""
        cu = self.cols[0]
        if not math.isfinite(self.f_max):
            return math.inf
        out = math.inf
        for r, c in zip(rho_hat, cu):
            if c > 0.0:
                out = fmin(out, self.f_max * r / c)
        return out

    def allocate(self, w: tuple[float, float, float, float] | list[float], rho_hat: list[float]) -> Allocation:
        cu, cr, cp, cy = self.cols
        u, tx, ty, tz = w
        fm = self.f_max
        # written out per motor: comprehensions cost more than the arithmetic on 4-vectors
        i0, i1, i2, i3 = 1.0 / rho_hat[0], 1.0 / rho_hat[1], 1.0 / rho_hat[2], 1.0 / rho_hat[3]
        base = [cu[0] * u * i0, cu[1] * u * i1, cu[2] * u * i2, cu[3] * u * i3]
        rp = [
            (cr[0] * tx + cp[0] * ty) * i0,
            (cr[1] * tx + cp[1] * ty) * i1,
            (cr[2] * tx + cp[2] * ty) * i2,
            (cr[3] * tx + cp[3] * ty) * i3,
        ]
        yw = [cy[0] * tz * i0, cy[1] * tz * i1, cy[2] * tz * i2, cy[3] * tz * i3]
        full = [base[0] + rp[0] + yw[0], base[1] + rp[1] + yw[1], base[2] + rp[2] + yw[2], base[3] + rp[3] + yw[3]]
        f0, f1, f2, f3 = full
        fits = both(both(_fits(f0, fm), _fits(f1, fm)), both(_fits(f2, fm), _fits(f3, fm)))
        if allof(fits):
            return Allocation(full, False, 1.0, 1.0)
        hi = [fm] * 4
        # lift alone must fit: clip the collective
        b0, b1, b2, b3 = base
        lift_fits = both(both(_fits(b0, fm), _fits(b1, fm)), both(_fits(b2, fm), _fits(b3, fm)))
        no_lift = either(u <= 0.0, negate(math.isfinite(u)))
        k = math.inf
        for b in base:
            k = where(b > 0.0, fmin(k, fm / where(b > 0.0, b, 1.0)), k)
        k = fmin(k, 1.0)
        base = [where(lift_fits, b, where(no_lift, 0.0, b * k)) for b in base]
        beta = _max_scale(base, rp, hi)
        mid = [base[i] + beta * rp[i] for i in range(4)]
        alpha = _max_scale(mid, yw, hi)
        f = [where(fits, full[i], fmin(fmax(mid[i] + alpha * yw[i], 0.0), fm)) for i in range(4)]
        return Allocation(f, negate(fits), where(fits, 1.0, alpha), where(fits, 1.0, beta))
