"""Adaptive backstepping fault-tolerant attitude/altitude controller (SPEC §6,
paper (28)–(33)) and its command filters.

Extended attitude system, η = [z, φ, θ, ψ], ω = [ż, p, q, r] (body FLU rates):

    η̇ = h1(η) ω + D,   ω̇ = h2(ω) + B(η) diag(ρ) f
    h1 = diag(1, W(φ,θ)),  h2 = [−g − k_z ż/m, (Jy−Jz)/Jx qr, (Jz−Jx)/Jy pr, (Jx−Jy)/Jz pq]
    B  = diag(cφcθ/m, 1/Jx, 1/Jy, 1/Jz) · L

    e  = η − η_d,   z4 = a1 e + a2 ∫e
    ω_d = (a1 h1)⁻¹ (a1 η̇_d − a1 sat(z4) D̄̂ − a2 e − k3 z4)
    z5 = ω − ω_d
    f  = (B ρ̂)⁻¹ (−k4 z5 − (a1 h1)ᵀ z4 − h2(ω) + ω̇_d)
    ρ̂̇_i = Proj[ρ_min, 1](γ1_i z5ᵀ B_i f_i),   D̄̂̇_j = γ2_j a1_j |z4_j| − σ D̄̂_j  (capped)

so that V3 = ½|z4|² + ½|z5|² + Σ ρ̃_i²/(2γ1_i) + Σ D̄̃_j²/(2γ2_j) has V̇3 ≤ −k3|z4|² − k4|z5|².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.allocation import Allocation, Allocator
from quadmodel.frames import wrap_pi
from quadmodel.params import FTCGains
from quadmodel.vehicle import VehicleParams
from quadmodel.xmath import anyof, both, clamp, fmax, fmin, negate, where

Vec4 = tuple[float, float, float, float]


class CommandFilter:
    """Second-order filter ẍ = ω_n²(u − x) − 2ζω_n ẋ per channel, discretized exactly
    (zero-order hold) for a fixed step; gives a smooth signal and its derivative."""

    def __init__(self, n: int, wn: float, zeta: float, dt: float) -> None:
        A = np.array([[0.0, 1.0, 0.0], [-wn * wn, -2.0 * zeta * wn, wn * wn], [0.0, 0.0, 0.0]]) * dt
        E = _expm(A)
        # plain floats: numpy scalars would leak into the whole loop and cost ~3× per operation
        self.p11, self.p12, self.g1 = float(E[0, 0]), float(E[0, 1]), float(E[0, 2])
        self.p21, self.p22, self.g2 = float(E[1, 0]), float(E[1, 1]), float(E[1, 2])
        self.x: list[float] | None = None
        self.xd = [0.0] * n
        self.dt = dt

    def reset(self, u: list[float]) -> None:
        self.x = list(u)
        self.xd = [0.0] * len(u)

    def update(self, u: list[float]) -> tuple[list[float], list[float]]:
        if self.x is None:
            self.reset(u)
            return list(u), [0.0] * len(u)
        p11, p12, g1, p21, p22, g2 = self.p11, self.p12, self.g1, self.p21, self.p22, self.g2
        if len(u) != 4:
            x = [p11 * a + p12 * b + g1 * ui for a, b, ui in zip(self.x, self.xd, u, strict=True)]
            xd = [p21 * a + p22 * b + g2 * ui for a, b, ui in zip(self.x, self.xd, u, strict=True)]
            self.x, self.xd = x, xd
            return x, xd
        # the four channels z, φ, θ, ψ written out (the hot path)
        (a0, a1, a2, a3), (b0, b1, b2, b3), (u0, u1, u2, u3) = self.x, self.xd, u
        x = [p11 * a0 + p12 * b0 + g1 * u0, p11 * a1 + p12 * b1 + g1 * u1,
             p11 * a2 + p12 * b2 + g1 * u2, p11 * a3 + p12 * b3 + g1 * u3]  # fmt: skip
        xd = [p21 * a0 + p22 * b0 + g2 * u0, p21 * a1 + p22 * b1 + g2 * u1,
              p21 * a2 + p22 * b2 + g2 * u2, p21 * a3 + p22 * b3 + g2 * u3]  # fmt: skip
        self.x, self.xd = x, xd
        return x, xd


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    nrm = float(np.abs(A).sum(axis=1).max())
    k = max(0, int(math.ceil(math.log2(nrm))) + 1) if nrm > 0.5 else 0
    X = A / (2.0**k)
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for j in range(1, 20):
        term = term @ X / j
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


def euler_rate_matrix(phi: float, theta: float) -> tuple[tuple[float, ...], ...]:
    """W(φ,θ): body rates [p,q,r] → Z-Y-X Euler rates [φ̇, θ̇, ψ̇]."""
    sp, cp = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return ((1.0, sp * tt, cp * tt), (0.0, cp, -sp), (0.0, sp / ct, cp / ct))


def euler_rate_matrix_inv(phi: float, theta: float) -> tuple[tuple[float, ...], ...]:
    """W⁻¹: Euler rates → body rates."""
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return ((1.0, 0.0, -st), (0.0, cp, sp * ct), (0.0, -sp, cp * ct))


@dataclass(slots=True)
class FTCOutput:
    f: list[float]  # motor thrusts (N) after allocation
    alloc: Allocation
    e: list[float]  # η − η_d (filtered η_d)
    z4: list[float]
    z5: list[float]
    eta_d: list[float]  # filtered η_d
    rho_hat: list[float]
    dbar_hat: list[float]
    V2: float  # ½|z4|² + ½|z5|²

    def __init__(self, f: list[float], alloc: Allocation, e: list[float], z4: list[float], z5: list[float],
                 eta_d: list[float], rho_hat: list[float], dbar_hat: list[float], V2: float) -> None:  # fmt: skip
        self.f = f
        self.alloc = alloc
        self.e = e
        self.z4 = z4
        self.z5 = z5
        self.eta_d = eta_d
        self.rho_hat = rho_hat
        self.dbar_hat = dbar_hat
        self.V2 = V2


class AdaptiveFTC:
    """The tracking loop's inner part: η_d → motor thrusts, estimating ρ̂ and D̄̂ online.

    `adapt_rho=False` is the "no FTC" variant (ρ̂ frozen at 1).
    """

    def __init__(self, params: VehicleParams, L, gains: FTCGains, dt: float, adapt_rho: bool = True) -> None:
        self.P = params
        self.L = L
        self._Lf: tuple[Vec4, Vec4, Vec4, Vec4] = tuple((r[0], r[1], r[2], r[3]) for r in L)  # type: ignore[assignment]
        self.G = gains
        self.dt = dt
        self.adapt_rho = adapt_rho
        self.alloc = Allocator(L, params.f_max)
        self.cf_eta = CommandFilter(4, gains.cf_eta_wn, gains.cf_zeta, dt)
        self.cf_omega = CommandFilter(4, gains.cf_omega_wn, gains.cf_zeta, dt)
        self.rho_hat = [1.0, 1.0, 1.0, 1.0]
        self.dbar_hat = [0.0, 0.0, 0.0, 0.0]
        self.integ = [0.0, 0.0, 0.0, 0.0]
        self._psi_unwrapped: float | None = None
        # nominal motor model: the thrust actually applied lags the command (τ from params)
        self.f_applied = [0.0, 0.0, 0.0, 0.0]
        self._lag = math.exp(-dt / params.motor_tau) if params.motor_tau > 0.0 else 0.0
        self.rho_target: list[float] | None = None  # set each tick in "fused" mode
        self.pull = 0.0

    def update(self, t: float, eta: Vec4, omega: Vec4, eta_d: Vec4) -> FTCOutput:
        """One control tick: measured η, ω and the demanded η_d → thrusts; then adapt."""
        G, P, dt = self.G, self.P, self.dt
        a1, a2, k3, k4 = G.a1, G.a2, G.k3, G.k4
        phi, theta = eta[1], eta[2]
        # keep ψ_d continuous through the filter, errors wrapped to [−π, π)
        psi_d = eta_d[3]
        if self._psi_unwrapped is not None:
            psi_d = self._psi_unwrapped + wrap_pi(psi_d - self._psi_unwrapped)
        self._psi_unwrapped = psi_d
        eta_c, eta_c_dot = self.cf_eta.update([eta_d[0], eta_d[1], eta_d[2], psi_d])
        # Four channels (z, φ, θ, ψ) written out: on 4-vectors a comprehension costs more
        # than its arithmetic in CPython 3.11.
        e = [eta[0] - eta_c[0], eta[1] - eta_c[1], eta[2] - eta_c[2], wrap_pi(eta[3] - eta_c[3])]
        e0, e1, e2, e3 = e
        I = self.integ
        # z4 = a1 e + a2 ∫e
        z4 = [
            a1[0] * e0 + a2[0] * I[0],
            a1[1] * e1 + a2[1] * I[1],
            a1[2] * e2 + a2[2] * I[2],
            a1[3] * e3 + a2[3] * I[3],
        ]
        q0, q1, q2, q3 = z4
        if G.sat == "sgn":
            sz = [where(v > 0, 1.0, where(v < 0, -1.0, 0.0)) for v in z4]
        else:
            ie = 1.0 / G.eps
            tanh = math.tanh
            sz = [tanh(q0 * ie), tanh(q1 * ie), tanh(q2 * ie), tanh(q3 * ie)]
        # ω_d = (a1 h1)⁻¹ (a1 η̇_d − a1 sat(z4) D̄̂ − a2 e − k3 z4)
        db = self.dbar_hat
        ed = eta_c_dot
        r0 = a1[0] * (ed[0] - sz[0] * db[0]) - a2[0] * e0 - k3[0] * q0
        r1 = a1[1] * (ed[1] - sz[1] * db[1]) - a2[1] * e1 - k3[1] * q1
        r2 = a1[2] * (ed[2] - sz[2] * db[2]) - a2[2] * e2 - k3[2] * q2
        r3 = a1[3] * (ed[3] - sz[3] * db[3]) - a2[3] * e3 - k3[3] * q3
        y1, y2, y3 = r1 / a1[1], r2 / a1[2], r3 / a1[3]
        sp, cp = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        # h1 = diag(1, W); W⁻¹ = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]]
        omega_d = [r0 / a1[0], y1 - st * y3, cp * y2 + sp * ct * y3, -sp * y2 + cp * ct * y3]
        omega_dc, wdd = self.cf_omega.update(omega_d)
        z5 = [omega[0] - omega_dc[0], omega[1] - omega_dc[1], omega[2] - omega_dc[2], omega[3] - omega_dc[3]]
        s0, s1, s2, s3 = z5
        # (a1 h1)ᵀ z4 = h1ᵀ (a1 ∘ z4), W = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]
        az0, az1, az2, az3 = a1[0] * q0, a1[1] * q1, a1[2] * q2, a1[3] * q3
        tt, ict = st / ct, 1.0 / ct
        Jx, Jy, Jz = P.Jx, P.Jy, P.Jz
        zd, pr, qr, rr = omega
        # f = (B ρ̂)⁻¹ ν,  ν = −k4 z5 − (a1 h1)ᵀ z4 − h2(ω) + ω̇_d, with
        # h2 = [−g − k_z ż/m, (Jy−Jz)/Jx qr, (Jz−Jx)/Jy pr, (Jx−Jy)/Jz pq]
        nu0 = -k4[0] * s0 - az0 - (-P.g - P.K[2] * zd / P.m) + wdd[0]
        nu1 = -k4[1] * s1 - az1 - (Jy - Jz) / Jx * qr * rr + wdd[1]
        nu2 = -k4[2] * s2 - (sp * tt * az1 + cp * az2 + sp * ict * az3) - (Jz - Jx) / Jy * pr * rr + wdd[2]
        nu3 = -k4[3] * s3 - (cp * tt * az1 - sp * az2 + cp * ict * az3) - (Jx - Jy) / Jz * pr * qr + wdd[3]
        # B ρ̂ f = ν with B = M L:  L diag(ρ̂) f = M⁻¹ ν = [u, τx, τy, τz]
        cc = cp * ct
        m0 = where(cc > 0.2, cc / P.m, 0.2 / P.m)  # guard the lift singularity at large tilt
        w = (nu0 / m0, Jx * nu1, Jy * nu2, Jz * nu3)
        al = self.alloc.allocate(w, self.rho_hat)
        f = al.f
        a = self._lag
        if a > 0.0:
            # lead over the nominal motor lag: f_cmd = f̂_a + (f − f̂_a)(1 + β(1/(1−a) − 1))
            lead = 1.0 + G.lag_compensation * (1.0 / (1.0 - a) - 1.0)
            fm = P.f_max
            fp = self.f_applied
            f = [
                fmin(fmax(fp[0] + (f[0] - fp[0]) * lead, 0.0), fm),
                fmin(fmax(fp[1] + (f[1] - fp[1]) * lead, 0.0), fm),
                fmin(fmax(fp[2] + (f[2] - fp[2]) * lead, 0.0), fm),
                fmin(fmax(fp[3] + (f[3] - fp[3]) * lead, 0.0), fm),
            ]
            # the adaptive laws use the applied thrusts (nominal first-order motor model)
            fa = self.f_applied = [
                f[0] + (fp[0] - f[0]) * a,
                f[1] + (fp[1] - f[1]) * a,
                f[2] + (fp[2] - f[2]) * a,
                f[3] + (fp[3] - f[3]) * a,
            ]
        else:
            fa = self.f_applied = f
        # anti-windup: integrate only while the demand fits, and bound the integral
        fits = negate(al.saturated)
        if anyof(fits):
            for j in range(4):
                lim = G.int_limit[j]
                self.integ[j] = where(fits, clamp(self.integ[j] + e[j] * dt, -lim, lim), self.integ[j])
        adapt = both(eta[0] > G.adapt_min_height_m, fits)  # airborne, and the demand fits
        if anyof(adapt):
            zM0, zM1, zM2, zM3 = s0 * m0, s1 / Jx, s2 / Jy, s3 / Jz  # z5ᵀ M
            if self.adapt_rho:
                L0, L1, L2, L3 = self._Lf
                pull, tgt = self.pull, self.rho_target
                for i in range(4):
                    zb = zM0 * L0[i] + zM1 * L1[i] + zM2 * L2[i] + zM3 * L3[i]  # z5ᵀ B_i
                    r = self.rho_hat[i] + dt * G.gamma1[i] * zb * fa[i]
                    if tgt is not None:  # "fused": pulled toward the wrench estimate
                        r = r + dt * pull * (tgt[i] - self.rho_hat[i])
                    self.rho_hat[i] = where(adapt, clamp(r, G.rho_min, 1.0), self.rho_hat[i])
            for j in range(4):
                d = db[j] + dt * (G.gamma2[j] * a1[j] * abs(z4[j]) - G.sigma * db[j])
                self.dbar_hat[j] = where(adapt, clamp(d, 0.0, G.dbar_max), db[j])
        V2 = 0.5 * (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3) + 0.5 * (s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3)
        return FTCOutput(f, al, e, z4, z5, eta_c, list(self.rho_hat), list(self.dbar_hat), V2)
