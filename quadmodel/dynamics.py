"""Quadrotor truth model (SPEC §4): quaternion attitude, fixed-step RK4, motor lag
and saturation, loss-of-effectiveness ρ_i, the paper's disturbance D and
force/torque disturbances, ground plane with a landing gear (QuadrotorPlant.ground).

    ṗ = v + [0, 0, D1]
    v̇ = m⁻¹(−K v + R(q) e3 u + F_dist) − g e3,        u = Σ ρ_i f_i
    q̇ = ½ q ⊗ (ω + W(φ,θ)⁻¹ [D2, D3, D4])             (D on Euler rates, as a body rate)
    ω̇ = J⁻¹(τ + τ_dist − ω × J ω),                    τ = L_{roll,pitch,yaw} · (ρ ∘ f)

A plant is `step(state, f_cmd, t, dt, rho, dist)`. The motor lag is integrated
exactly (first-order, command held over the step) and its thrust evaluated at
each RK4 stage. Plain floats throughout: a 13-state step in numpy costs ~15×
more on these machines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

from quadmodel.faults import NO_DISTURBANCE, Disturbance, DisturbanceSchedule, FaultSchedule
from quadmodel.vehicle import VehicleParams, effectiveness_matrix
from quadmodel.world import World
from quadmodel.xmath import both, either, fmax, negate, where

Vec4 = tuple[float, float, float, float]

# State layout (world ENU, body FLU): 0-2 p, 3-5 v, 6-9 q (w,x,y,z), 10-12 ω.
NX: Final = 13

# Ground contact (QuadrotorPlant.ground). A touchdown slower than this meets the landing
# gear; a faster one is a crash and stops dead.
SOFT_TOUCHDOWN_MPS: Final = 2.0
# The gear: a contact acceleration GEAR_STIFFNESS·d − GEAR_DAMPING·v on its compression d,
# overdamped (ζ = 2) so that it gives little back: from 0.7 m/s (PX4's landing speed) it
# peaks at GEAR_DAMPING·v ≈ 1.7 g over the g at rest and compresses ≈ 3 cm, then returns
# to z = 0 over a few seconds (rate ≈ 1.6 /s) at a few cm/s, so a vehicle lands without
# a hop unless its thrust is within 1 % of its weight.
GEAR_DAMPING: Final = 24.0  # 1/s
GEAR_STIFFNESS: Final = 36.0  # 1/s²
# On the gear, a vehicle this still (speed, height off z = 0) is at rest.
SETTLE_MPS: Final = 2e-4
SETTLE_M: Final = 1e-4


@dataclass(slots=True)
class PlantState:
    x: list[float]  # rigid-body state, layout above
    f: list[float]  # actual motor thrusts (N), after lag
    landed: bool = True

    def __init__(self, x: list[float], f: list[float], landed: bool = True) -> None:
        self.x = x
        self.f = f
        self.landed = landed

    @staticmethod
    def at_rest(p: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0) -> PlantState:
        x = [p[0], p[1], p[2], 0.0, 0.0, 0.0, math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw), 0.0, 0.0, 0.0]
        return PlantState(x, [0.0, 0.0, 0.0, 0.0], landed=p[2] <= 0.0)


@dataclass
class StepEvents:
    ground_impact_speed: float = 0.0  # m/s, > 0 when the vehicle touched down this step
    saturated: bool = False  # some command was clipped to [0, f_max]


# Stage inputs k, already scaled (QuadrotorPlant._stage_inputs): u/m, F_dist/m (3),
# (τ + τ_dist)/J (3) and ½·W⁻¹[D2, D3, D4] (3). Typed so that the compiled fast path
# (quadmodel.fastpath) keeps every value an unboxed double.
Stage = tuple[float, float, float, float, float, float, float, float, float, float]
# The vehicle constants the derivative needs: gyroscopic (Jz−Jy)/Jx, (Jx−Jz)/Jy,
# (Jy−Jx)/Jz, drag K/m (3) and g.
DerivConsts = tuple[float, float, float, float, float, float, float]
_ZERO_STAGE: Stage = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
ZERO_INPUTS: tuple[Stage, Stage, Stage, float] = (_ZERO_STAGE, _ZERO_STAGE, _ZERO_STAGE, 0.0)


def deriv_consts(P: VehicleParams) -> DerivConsts:
    return ((P.Jz - P.Jy) / P.Jx, (P.Jx - P.Jz) / P.Jy, (P.Jy - P.Jx) / P.Jz, P.K[0] / P.m, P.K[1] / P.m,
            P.K[2] / P.m, P.g)  # fmt: skip


def deriv(C: DerivConsts, vx: float, vy: float, vz: float, qw: float, qx: float, qy: float, qz: float,
          wx: float, wy: float, wz: float, k: Stage) -> Stage:  # fmt: skip
    """The truth model's [v̇, q̇, ω̇] for one RK4 stage (ṗ = v + [0, 0, D1] needs no call)."""
    cx, cy, cz, kx, ky, kz, g = C
    um, fx, fy, fz, ax, ay, az, hp, hq, hr = k
    ox, oy, oz = 0.5 * wx + hp, 0.5 * wy + hq, 0.5 * wz + hr  # ½(ω + ω_D)
    return (
        2.0 * (qx * qz + qw * qy) * um - kx * vx + fx,  # R(q) e3 · u/m − K v/m + F/m − g e3
        2.0 * (qy * qz - qw * qx) * um - ky * vy + fy,
        (1.0 - 2.0 * (qx * qx + qy * qy)) * um - kz * vz + fz - g,
        -qx * ox - qy * oy - qz * oz,  # ½ q ⊗ (0, ω)
        qw * ox + qy * oz - qz * oy,
        qw * oy - qx * oz + qz * ox,
        qw * oz + qx * oy - qy * ox,
        ax - cx * wy * wz,  # J⁻¹(τ − ω × J ω)
        ay - cy * wz * wx,
        az - cz * wx * wy,
    )


def disturbance_body_rates(qw: float, qx: float, qy: float, qz: float, D2: float, D3: float,
                           D4: float) -> tuple[float, float, float]:  # fmt: skip
    """The Euler-rate disturbance [D2, D3, D4] as an equivalent body rate W(φ,θ)⁻¹ [D2, D3, D4].

    W⁻¹ = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]] straight from q: sφ cθ = A,
    cφ cθ = B, sθ = S (no trigonometric calls). Zero D gives zero rates exactly.
    """
    A = 2.0 * (qw * qx + qy * qz)
    B = 1.0 - 2.0 * (qx * qx + qy * qy)
    S = 2.0 * (qw * qy - qz * qx)
    ic = 1.0 / fmax(math.sqrt(A * A + B * B), 1e-9)
    return D2 - S * D4, B * ic * D3 + A * D4, -A * ic * D3 + B * D4


@dataclass
class QuadrotorPlant:
    params: VehicleParams
    _L: tuple = field(init=False, repr=False)
    _Lt: tuple[Vec4, Vec4, Vec4] = field(init=False, repr=False)  # L's torque rows, fixed size for the fast path
    _C: DerivConsts = field(init=False, repr=False)
    _im: float = field(init=False, repr=False)
    _iJ: tuple[float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._L = L = effectiveness_matrix(self.params)
        self._Lt = tuple((r[0], r[1], r[2], r[3]) for r in L[1:4])  # type: ignore[assignment]
        P = self.params
        self._im = 1.0 / P.m
        self._iJ = (1.0 / P.Jx, 1.0 / P.Jy, 1.0 / P.Jz)
        self._C = deriv_consts(P)

    def _stage_inputs(self, w4: tuple[float, float, float, float], hp: float, hq: float, hr: float,
                      force: tuple[float, float, float], torque: tuple[float, float, float]) -> Stage:  # fmt: skip
        im, (ix, iy, iz) = self._im, self._iJ
        return (
            w4[0] * im, force[0] * im, force[1] * im, force[2] * im,
            (w4[1] + torque[0]) * ix, (w4[2] + torque[1]) * iy, (w4[3] + torque[2]) * iz,
            hp, hq, hr,
        )  # fmt: skip

    def _wrench(self, c: list[float], f0: list[float], a: float,
                rho: tuple[float, float, float, float]) -> tuple[float, float, float, float]:  # fmt: skip
        """[u, τx, τy, τz] from the motors: thrust c + (f0 − c)·a (lag), times ρ."""
        g1 = rho[0] * (c[0] + (f0[0] - c[0]) * a)
        g2 = rho[1] * (c[1] + (f0[1] - c[1]) * a)
        g3 = rho[2] * (c[2] + (f0[2] - c[2]) * a)
        g4 = rho[3] * (c[3] + (f0[3] - c[3]) * a)
        L1, L2, L3 = self._Lt
        return (
            g1 + g2 + g3 + g4,
            L1[0] * g1 + L1[1] * g2 + L1[2] * g3 + L1[3] * g4,
            L2[0] * g1 + L2[1] * g2 + L2[2] * g3 + L2[3] * g4,
            L3[0] * g1 + L3[1] * g2 + L3[2] * g3 + L3[3] * g4,
        )

    def clip(self, f_cmd: list[float] | tuple[float, ...]) -> tuple[list[float], bool]:
        """Motor saturation [0, f_max]; NaN commands count as 0. Returns (thrusts, any clipped)."""
        hi = self.params.f_max
        sat = False
        c = []
        for fc in f_cmd:
            low, high = negate(fc >= 0.0), fc > hi  # `not ≥` also catches NaN
            c.append(where(low, 0.0, where(high, hi, fc)))
            sat = either(sat, either(low, high))
        return c, sat

    def step(
        self,
        s: PlantState,
        f_cmd: list[float] | tuple[float, ...],
        dt: float,
        rho: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
        dist: Disturbance = NO_DISTURBANCE,
        events: StepEvents | None = None,
    ) -> PlantState:
        """Advance the state by dt with motor commands f_cmd (N) held."""
        c, sat = self.clip(f_cmd)
        xn, fn, landed, impact = self._integrate(s.x, s.f, s.landed, c, dt, rho, dist)
        if events is not None:
            events.ground_impact_speed = impact
            events.saturated = sat
        return PlantState(xn, fn, landed)

    def advance(
        self, s: PlantState, f_cmd: list[float], dt: float, n: int, k0: int, faults: FaultSchedule,
        dists: DisturbanceSchedule, world: World | None = None,
    ) -> tuple[PlantState, list[tuple[float, float]], bool]:  # fmt: skip
        """n steps with the commands held (one control interval); ρ and the disturbances are
        evaluated at each step's time t = (k0 + j)·dt. Returns (state, ground impacts [(t, speed)], clipped)."""
        c, sat = self.clip(f_cmd)
        x, f, landed = s.x, s.f, s.landed
        impacts: list[tuple[float, float]] = []
        lagless = self.params.motor_tau <= 0.0
        cached = False  # the stage inputs of the last step still hold (same ρ, no lag, no disturbance)
        key = (1.0, 1.0, 1.0, 1.0)
        ks: tuple[Stage, Stage, Stage, float] = ZERO_INPUTS
        if world is not None:
            # skip the per-step collision test when no cylinder is within reach this interval
            if not world.may_enter(x, n, dt):
                world = None
        for j in range(n):
            t = (k0 + j) * dt
            rho, dist = faults.rho(t), dists.at(t)
            # without motor lag or disturbance the stage inputs stay put over the interval
            if not (cached and dist is NO_DISTURBANCE and key == rho):
                ks = self._inputs(x, f, c, dt, rho, dist)
                cached, key = lagless and dist is NO_DISTURBANCE, rho
            x, f, landed, impact = self._rk4(x, f, landed, c, dt, ks[0], ks[1], ks[2], ks[3])
            if impact > 0.0:
                impacts.append((t + dt, impact))
            if world is not None:
                world.check(t + dt, x)
        return PlantState(x, f, landed), impacts, sat

    def _integrate(self, x: list[float], f0: list[float], was_landed: bool, c: list[float], dt: float,
                   rho: tuple[float, float, float, float],
                   dist: Disturbance) -> tuple[list[float], list[float], bool, float]:  # fmt: skip
        """One RK4 step of the truth model from (x, f0) with clipped commands c."""
        k0, km, k1, D1 = self._inputs(x, f0, c, dt, rho, dist)
        return self._rk4(x, f0, was_landed, c, dt, k0, km, k1, D1)

    def _inputs(self, x: list[float], f0: list[float], c: list[float], dt: float,
                rho: tuple[float, float, float, float], dist: Disturbance) -> tuple[Stage, Stage, Stage, float]:
        """The RK4 stages' scaled inputs (start, middle, end of the step)."""
        tau = self.params.motor_tau
        if tau > 0.0:
            a_h = math.exp(-0.5 * dt / tau)
            a_1 = a_h * a_h
            w0 = self._wrench(c, f0, 1.0, rho)
            wm = self._wrench(c, f0, a_h, rho)
            w1 = self._wrench(c, f0, a_1, rho)
        else:
            w0 = wm = w1 = self._wrench(c, c, 0.0, rho)
        D1, D2, D3, D4 = dist.D
        dp, dq, dr = disturbance_body_rates(x[6], x[7], x[8], x[9], D2, D3, D4)
        F, T = dist.force, dist.torque
        hp, hq, hr = 0.5 * dp, 0.5 * dq, 0.5 * dr
        k0 = self._stage_inputs(w0, hp, hq, hr, F, T)
        km = k1 = k0
        if tau > 0.0:
            km = self._stage_inputs(wm, hp, hq, hr, F, T)
            k1 = self._stage_inputs(w1, hp, hq, hr, F, T)
        return k0, km, k1, D1

    def _rk4(self, x: list[float], f0: list[float], was_landed: bool, c: list[float], dt: float, k0: Stage,
             km: Stage, k1: Stage, D1: float) -> tuple[list[float], list[float], bool, float]:  # fmt: skip
        xn, fn = self.rk4_free(x, f0, c, dt, k0, km, k1, D1)
        if xn[2] <= 0.0:
            return self.ground(xn, fn, x, was_landed, dt)
        return xn, fn, False, 0.0

    def rk4_free(self, x: list[float], f0: list[float], c: list[float], dt: float, k0: Stage, km: Stage,
                 k1: Stage, D1: float) -> tuple[list[float], list[float]]:  # fmt: skip
        """One RK4 step in free flight, the quaternion renormalized. Only arithmetic and
        `math`: the batch simulator runs this same source over arrays of scenarios."""
        tau = self.params.motor_tau
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = x
        h2 = 0.5 * dt
        C = self._C
        # RK4 unrolled on local scalars: tuple indexing and lists cost more than the arithmetic
        ax1, ay1, az1, dw1, dx1, dy1, dz1, bx1, by1, bz1 = deriv(C, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, k0)
        vx2, vy2, vz2 = vx + h2 * ax1, vy + h2 * ay1, vz + h2 * az1
        ax2, ay2, az2, dw2, dx2, dy2, dz2, bx2, by2, bz2 = deriv(
            C, vx2, vy2, vz2, qw + h2 * dw1, qx + h2 * dx1, qy + h2 * dy1, qz + h2 * dz1,
            wx + h2 * bx1, wy + h2 * by1, wz + h2 * bz1, km,
        )  # fmt: skip
        vx3, vy3, vz3 = vx + h2 * ax2, vy + h2 * ay2, vz + h2 * az2
        ax3, ay3, az3, dw3, dx3, dy3, dz3, bx3, by3, bz3 = deriv(
            C, vx3, vy3, vz3, qw + h2 * dw2, qx + h2 * dx2, qy + h2 * dy2, qz + h2 * dz2,
            wx + h2 * bx2, wy + h2 * by2, wz + h2 * bz2, km,
        )  # fmt: skip
        vx4, vy4, vz4 = vx + dt * ax3, vy + dt * ay3, vz + dt * az3
        ax4, ay4, az4, dw4, dx4, dy4, dz4, bx4, by4, bz4 = deriv(
            C, vx4, vy4, vz4, qw + dt * dw3, qx + dt * dx3, qy + dt * dy3, qz + dt * dz3,
            wx + dt * bx3, wy + dt * by3, wz + dt * bz3, k1,
        )  # fmt: skip
        h6 = dt / 6.0
        xn = [
            px + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),
            py + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
            pz + h6 * (vz + 2.0 * (vz2 + vz3) + vz4) + dt * D1,  # ż = v_z + D1
            vx + h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4),
            vy + h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4),
            vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
            qw + h6 * (dw1 + 2.0 * (dw2 + dw3) + dw4),
            qx + h6 * (dx1 + 2.0 * (dx2 + dx3) + dx4),
            qy + h6 * (dy1 + 2.0 * (dy2 + dy3) + dy4),
            qz + h6 * (dz1 + 2.0 * (dz2 + dz3) + dz4),
            wx + h6 * (bx1 + 2.0 * (bx2 + bx3) + bx4),
            wy + h6 * (by1 + 2.0 * (by2 + by3) + by4),
            wz + h6 * (bz1 + 2.0 * (bz2 + bz3) + bz4),
        ]
        n = 1.0 / math.sqrt(xn[6] * xn[6] + xn[7] * xn[7] + xn[8] * xn[8] + xn[9] * xn[9])
        xn[6] = xn[6] * n
        xn[7] = xn[7] * n
        xn[8] = xn[8] * n
        xn[9] = xn[9] * n
        if tau > 0.0:
            a = math.exp(-dt / tau)
            fn = [
                c[0] + (f0[0] - c[0]) * a,
                c[1] + (f0[1] - c[1]) * a,
                c[2] + (f0[2] - c[2]) * a,
                c[3] + (f0[3] - c[3]) * a,
            ]
        else:
            fn = c
        return xn, fn

    @staticmethod
    def ground(xn: list[float], fn: list[float], x: list[float], was_landed: bool,
               dt: float) -> tuple[list[float], list[float], bool, float]:  # fmt: skip
        """The ground plane, for a step that ended at z ≤ 0 (xn: the free step from x).
        Returns (state, thrusts, landed, impact speed).

        Resting (landed), or after a hard touchdown (faster than SOFT_TOUCHDOWN_MPS: a crash)
        or one too slow to matter (below SETTLE_MPS), the plane stops the vehicle dead at
        z = 0 and holds its attitude while thrust cannot lift it. A gentle touchdown meets
        the landing gear instead: an overdamped contact (GEAR_*) that only pushes,
        decelerates the vehicle over tens of milliseconds (the gear compresses a few
        centimetres below z = 0) and brings it back to z = 0, where it rests once still
        (SETTLE_*). So an accelerometer (the velocity change over an interval) sees a
        touchdown as a bump of a g or two over tens of samples, not a one-sample spike of
        v/interval, and a resting vehicle reads +g. A vehicle that rests or lifts off
        moves exactly as with the dead stop alone, and the batch simulator runs this same
        branch-free source over arrays."""
        vz = xn[5]
        # on the gear: a gentle touchdown now, or still compressed from one (z < 0 before the step);
        # a touchdown slower than SETTLE_MPS is still already and stops (nothing an IMU would notice)
        gentle = both(vz >= -SOFT_TOUCHDOWN_MPS, either(x[2] < 0.0, vz < -SETTLE_MPS))
        soft = both(negate(was_landed), gentle)
        impact = where(both(both(vz < 0.0, negate(was_landed)), x[2] >= 0.0), -vz, 0.0)
        # the gear: contact acceleration k·d − c·v on the compression d = −z, never pulling
        c2 = GEAR_DAMPING * dt
        vz_gear = x[5] + dt * GEAR_STIFFNESS * -xn[2] - c2 * x[5]
        press = both(soft, vz_gear > vz)
        # while pressed, the feet's friction and their resistance to rolling damp the rest alike
        vz_s = where(press, vz_gear, vz)
        vx_s, vy_s = where(press, xn[3] - c2 * x[3], xn[3]), where(press, xn[4] - c2 * x[4], xn[4])
        wx_s, wy_s = where(press, xn[10] - c2 * x[10], xn[10]), where(press, xn[11] - c2 * x[11], xn[11])
        wz_s = where(press, xn[12] - c2 * x[12], xn[12])
        # pressed, the position follows the gear's velocity (trapezoidal over the step)
        h = 0.5 * dt
        z_s = where(press, x[2] + h * (x[5] + vz_s), xn[2])
        still = fmax(fmax(abs(vz_s), abs(vx_s)), abs(vy_s)) < SETTLE_MPS
        settled = both(both(press, still), abs(z_s) < SETTLE_M)
        # at rest from here on: stopped at z = 0, attitude held, no rates
        hold = either(both(soft, settled), both(negate(soft), vz <= 0.0))
        gear = both(soft, negate(settled))  # still on the gear
        out = [
            where(press, x[0] + h * (x[3] + vx_s), xn[0]), where(press, x[1] + h * (x[4] + vy_s), xn[1]),
            where(gear, z_s, 0.0), where(hold, 0.0, vx_s), where(hold, 0.0, vy_s), where(hold, 0.0, vz_s),
            # the attitude held: the last before a hard stop, the current one once settled on the gear
            where(hold, where(soft, xn[6], x[6]), xn[6]), where(hold, where(soft, xn[7], x[7]), xn[7]),
            where(hold, where(soft, xn[8], x[8]), xn[8]), where(hold, where(soft, xn[9], x[9]), xn[9]),
            where(hold, 0.0, wx_s), where(hold, 0.0, wy_s), where(hold, 0.0, wz_s),
        ]  # fmt: skip
        return out, fn, hold, impact
