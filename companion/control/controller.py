"""The companion's control cascade, composed at its rates (SPEC §5–6); pure, no I/O.

state → APF force (APF rate) → virtual point mass p_d → position PD → η_d
→ adaptive backstepping FTC → allocation → motor thrusts (control rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.ftc import AdaptiveFTC, FTCOutput
from companion.control.position import AttitudeDemand, position_control
from companion.control.reference import ReferenceGenerator, ReferenceOutput
from companion.estimation.wrench import WrenchEstimate, WrenchEstimator
from quadmodel.frames import quat_to_euler
from quadmodel.params import (
    RHO_SOURCES,
    ControllerConfig,
)
from quadmodel.state import TargetState, VehicleState
from quadmodel.vehicle import VehicleParams, effectiveness_matrix
from quadmodel.world import Obstacle
from quadmodel.xmath import where


@dataclass(slots=True)
class ControlStep:
    f: list[float]  # motor thrust setpoints (N)
    ref: ReferenceOutput
    att: AttitudeDemand
    ftc: FTCOutput
    eta: tuple[float, float, float, float]
    wrench: WrenchEstimate  # the wrench estimator's ρ and its standard deviation

    def __init__(self, f: list[float], ref: ReferenceOutput, att: AttitudeDemand, ftc: FTCOutput,
                 eta: tuple[float, float, float, float], wrench: WrenchEstimate) -> None:  # fmt: skip
        self.f = f
        self.ref = ref
        self.att = att
        self.ftc = ftc
        self.eta = eta
        self.wrench = wrench


class Controller:
    def __init__(self, params: VehicleParams, config: ControllerConfig, obstacles: tuple[Obstacle, ...]) -> None:
        self.P = params
        self.C = config
        self.L = effectiveness_matrix(params)
        self.dt = 1.0 / config.ftc_rate_hz
        self.apf_every = max(1, int(round(config.ftc_rate_hz / config.apf_rate_hz)))
        self.ref = ReferenceGenerator(
            params.m, params.K, params.g, obstacles, config.apf, config.repulsion_form, config.limits, config.leash_m
        )
        if config.rho_source not in RHO_SOURCES:
            raise ValueError(f"rho_source {config.rho_source!r}: one of {', '.join(RHO_SOURCES)}")
        wrench_drives = config.rho_source == "wrench" and config.adapt_rho
        self.ftc = AdaptiveFTC(params, self.L, config.ftc, self.dt, adapt_rho=config.adapt_rho and not wrench_drives)
        self.wrench = WrenchEstimator(params, self.dt, config.wrench)
        if config.rho_source == "fused" and config.adapt_rho:
            self.ftc.pull = config.wrench.fused_pull
            self.ftc.rho_target = self.wrench.rho
        self.tick = 0
        self._reanchored = False

    def f_total_max(self) -> float:
        """The lift the motors can give with zero torque, from ρ̂ (SPEC §5's Σ ρ̂_i f_max
        for a healthy vehicle; with unequal ρ̂ the weakest motor bounds the balanced lift)."""
        return self.ftc.alloc.max_lift(self.ftc.rho_hat)

    def update(self, s: VehicleState, target: TargetState) -> ControlStep:
        """One control tick (call at ftc_rate_hz)."""
        P, C = self.P, self.C
        fmax_tot = self.f_total_max()
        if self.tick % self.apf_every == 0:
            self._reanchored = self.ref.force_update(s.p, s.v, target.p, target.v, target.a, fmax_tot)
        ref = self.ref.output(self._reanchored)
        self._reanchored = False
        if C.heading == "target":
            dx, dy = target.p[0] - s.p[0], target.p[1] - s.p[1]
            held = self.ftc.cf_eta.x[3] if self.ftc.cf_eta.x else C.psi_d_rad
            psi_d = where(dx * dx + dy * dy > 0.25, math.atan2(dy, dx), held)
        else:
            psi_d = C.psi_d_rad
        att = position_control(s.p, s.v, ref.p_d, ref.v_d, ref.F_ref, psi_d, P.m, P.g, C.position, C.limits, fmax_tot)
        phi, theta, psi = quat_to_euler(s.q)
        eta = (s.p[2], phi, theta, psi)
        omega = (s.v[2], s.omega[0], s.omega[1], s.omega[2])
        we = self.wrench.update(s.v, s.q, s.omega, s.p[2], self.ftc.f_applied)
        if self.C.rho_source == "wrench" and self.C.adapt_rho:
            self.ftc.rho_hat = list(we.rho)
        out = self.ftc.update(s.t, eta, omega, (ref.p_d[2], att.phi_d, att.theta_d, psi_d))
        self.ref.propagate(self.dt)
        self.tick += 1
        return ControlStep(out.f, ref, att, out, eta, we)
