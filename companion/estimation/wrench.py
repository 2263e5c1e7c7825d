"""Online motor-effectiveness estimate from the wrench balance (issue #7), with a
standard deviation per motor. Pure: no I/O.

The truth model's wrench is linear in ρ (SPEC §4; stated once in wrench_model.py):

    w = [u; τ] = L · diag(f_a) · ρ,   u = (m (a + g e3) + K v) · R e3,   τ = J ω̇ + ω × J ω

so one sample gives x = L⁻¹ w = diag(f_a) ρ, i.e. ρ_i = x_i / f_a,i directly (L is
invertible for a quadrotor; f_a are the applied thrusts, all positive in flight).

- a and ω̇ are differentiated from the velocity and the gyro after a first-order
  low-pass (cutoff `cutoff_hz`). The *same* filter runs on the applied thrusts, so both
  sides carry the same delay (for constant ρ the filter commutes with the linear map).
- Applied thrusts: the commands through the nominal first-order motor lag (the FTC's
  own model), averaged over the interval the measurement spans.
- Each ρ_i is then a scalar Kalman filter with ρ as a random walk (process noise `q`
  per second). Its measurement noise is learned from the innovations, and its
  variance is the published confidence. A step (a fault's onset or end) shows as
  innovations that agree in sign: when their running mean exceeds 5σ of what noise
  alone gives, and 0.08, the variance re-opens to the jump. The estimate then follows in a few
  tenths of a second and still stays smooth in steady flight. The estimate is bounded to [0, 1], frozen on
  the ground and while any applied thrust is too small to divide by.

Plain floats on four channels: one update costs a few microseconds in CPython.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.estimation.wrench_model import collective, thrust_axis, torque
from quadmodel.params import WrenchGains
from quadmodel.vehicle import VehicleParams, effectiveness_matrix, invert4
from quadmodel.xmath import anyof, both, clamp, either, fmin, negate, where, wherei


@dataclass(slots=True)
class WrenchEstimate:
    rho: list[float]
    sd: list[float]
    active: bool  # updated this tick (airborne, thrusts usable)

    def __init__(self, rho: list[float], sd: list[float], active: bool) -> None:
        self.rho = rho
        self.sd = sd
        self.active = active


class WrenchEstimator:
    def __init__(self, params: VehicleParams, dt: float, gains: WrenchGains | None = None) -> None:
        self.P = params
        self.G = gains or WrenchGains()
        self.dt = dt
        self.Linv = invert4(effectiveness_matrix(params))
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * self.G.cutoff_hz * dt)
        self.rho = [1.0, 1.0, 1.0, 1.0]
        self.var = [0.01, 0.01, 0.01, 0.01]  # prior: ρ ≈ 1 ± 0.1
        self.r = [self.G.r_init] * 4
        self.mean_innov = [0.0, 0.0, 0.0, 0.0]
        self._n_eff_inv = self.G.jump_beta / (2.0 - self.G.jump_beta)  # variance ratio of the running mean
        self._jump2 = self.G.jump_sigmas**2
        self._holdoff = 0
        self._idt = 1.0 / dt
        self.hover = params.m * params.g / 4.0
        self._started = False
        self._vf: list[float] = []  # filtered velocity (world), rates (body), thrusts
        self._wf: list[float] = []
        self._ff: list[float] = []
        self._fa_prev: list[float] = []

    def update(self, v: tuple[float, float, float], q: tuple[float, float, float, float],
               w: tuple[float, float, float], height: float, f_applied: list[float]) -> WrenchEstimate:  # fmt: skip
        """One tick: this tick's state (world velocity, attitude, body rates, height) and the
        applied thrusts at the end of the interval that led to it (the FTC's f_applied
        before its update this tick)."""
        G, P, al = self.G, self.P, self.alpha
        fp = self._fa_prev or f_applied
        self._fa_prev = f_applied[:]
        fm = [0.5 * (fp[0] + f_applied[0]), 0.5 * (fp[1] + f_applied[1]), 0.5 * (fp[2] + f_applied[2]),
              0.5 * (fp[3] + f_applied[3])]  # fmt: skip
        if not self._started:
            self._started = True
            self._vf, self._wf, self._ff = list(v), list(w), fm
            return WrenchEstimate(list(self.rho), [math.sqrt(x) for x in self.var], False)
        vf, wf, ff = self._vf, self._wf, self._ff
        # filtered derivatives: (x_f[k] − x_f[k−1]) / dt = α (x − x_f[k−1]) / dt, then x_f[k]
        d0, d1, d2 = al * (v[0] - vf[0]), al * (v[1] - vf[1]), al * (v[2] - vf[2])
        e0, e1, e2 = al * (w[0] - wf[0]), al * (w[1] - wf[1]), al * (w[2] - wf[2])
        idt = self._idt
        ax, ay, az, dp, dq, dr = d0 * idt, d1 * idt, d2 * idt, e0 * idt, e1 * idt, e2 * idt
        # new values, not in place: over arrays of scenarios the lists share the state's arrays
        vf[0], vf[1], vf[2] = vf[0] + d0, vf[1] + d1, vf[2] + d2
        wf[0], wf[1], wf[2] = wf[0] + e0, wf[1] + e1, wf[2] + e2
        ff[0] = ff[0] + al * (fm[0] - ff[0])
        ff[1] = ff[1] + al * (fm[1] - ff[1])
        ff[2] = ff[2] + al * (fm[2] - ff[2])
        ff[3] = ff[3] + al * (fm[3] - ff[3])
        # frozen on the ground and at low thrust (clipped commands are still known thrusts),
        # then held off while the filters settle on the new regime
        f_low = fmin(fmin(fmin(ff[0], ff[1]), ff[2]), ff[3])
        ok = both(height > G.min_height_m, f_low > G.min_thrust_frac * self.hover)
        held = both(ok, self._holdoff > 0)
        self._holdoff = wherei(negate(ok), G.holdoff_ticks, wherei(held, self._holdoff - 1, self._holdoff))
        live = both(ok, negate(held))
        if not anyof(live):
            return WrenchEstimate(list(self.rho), [math.sqrt(x) for x in self.var], False)
        # the wrench balance (companion/estimation/wrench_model.py) on the filtered signals
        u = collective(P.m, P.g, P.K, (ax, ay, az), (vf[0], vf[1], vf[2]), thrust_axis(q))
        tx, ty, tz = torque(P.J, (dp, dq, dr), (wf[0], wf[1], wf[2]))
        Li = self.Linv
        dtq = G.q * self.dt
        rho, var, rr, mean = self.rho, self.var, self.r, self.mean_innov
        beta, jump2, nei, jmin, ra, rf = G.jump_beta, self._jump2, self._n_eff_inv, G.jump_min, G.r_alpha, G.r_floor
        for i in range(4):
            row = Li[i]
            z = (row[0] * u + row[1] * tx + row[2] * ty + row[3] * tz) / where(live, ff[i], 1.0)
            # scalar Kalman filter, ρ a random walk
            pv = var[i] + dtq
            innov = z - rho[i]
            # a step (a fault's onset or end) shows as innovations that agree in sign: their
            # running mean beyond 5σ of what noise gives (and above jump_min) re-opens the variance
            mi = mean[i] + beta * (innov - mean[i])
            r_i = rr[i]
            jump = both(mi * mi > jump2 * (r_i * nei + pv), either(mi > jmin, mi < -jmin))
            pv = where(jump, where(pv > mi * mi, pv, mi * mi), pv)
            r_n = r_i + ra * (innov * innov - r_i)
            r_i = where(jump, r_i, where(r_n > rf, r_n, rf))
            k = pv / (pv + r_i)
            mean[i] = where(live, where(jump, 0.0, mi), mean[i])
            rr[i] = where(live, r_i, rr[i])
            rho[i] = where(live, clamp(rho[i] + k * innov, 0.0, 1.0), rho[i])
            var[i] = where(live, (1.0 - k) * pv, var[i])
        sq = math.sqrt
        return WrenchEstimate(rho[:], [sq(var[0]), sq(var[1]), sq(var[2]), sq(var[3])], live)
