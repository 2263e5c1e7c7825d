"""Position loop (SPEC §6, paper (25)–(27)): PD on z3 = p − p_d with the reference
force as feed-forward, then the desired lift and attitude.

    Ω = F_ref − m (K_P z3 + K_D ż3)
    u_d = |Ω|,  φ_d = asin((Ω1 sψ_d − Ω2 cψ_d)/u_d),  θ_d = atan2(Ω1 cψ_d + Ω2 sψ_d, Ω3)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.reference import project_force
from quadmodel.params import FeasibleForce, PositionGains
from quadmodel.xmath import clamp

Vec3 = tuple[float, float, float]


@dataclass(slots=True)
class AttitudeDemand:
    Omega: Vec3  # virtual control force (N), world
    u_d: float  # desired lift (N)
    phi_d: float  # rad
    theta_d: float  # rad
    z3: Vec3  # position error p − p_d (m)

    def __init__(self, Omega: Vec3, u_d: float, phi_d: float, theta_d: float, z3: Vec3) -> None:
        self.Omega = Omega
        self.u_d = u_d
        self.phi_d = phi_d
        self.theta_d = theta_d
        self.z3 = z3


def position_control(
    p: Vec3,
    v: Vec3,
    p_d: Vec3,
    v_d: Vec3,
    F_ref: Vec3,
    psi_d: float,
    m: float,
    g: float,
    gains: PositionGains,
    limits: FeasibleForce,
    f_total_max: float,
) -> AttitudeDemand:
    z3 = (p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2])
    dz3 = (v[0] - v_d[0], v[1] - v_d[1], v[2] - v_d[2])
    KP, KD = gains.K_P, gains.K_D
    Om = (
        F_ref[0] - m * (KP[0] * z3[0] + KD[0] * dz3[0]),
        F_ref[1] - m * (KP[1] * z3[1] + KD[1] * dz3[1]),
        F_ref[2] - m * (KP[2] * z3[2] + KD[2] * dz3[2]),
    )
    # the same feasibility limits as the reference: no negative lift, bounded tilt
    (o1, o2, o3), _ = project_force(Om, m, g, limits, f_total_max)  # type: ignore[arg-type]
    u_d = math.sqrt(o1 * o1 + o2 * o2 + o3 * o3)
    s, c = math.sin(psi_d), math.cos(psi_d)
    arg = (o1 * s - o2 * c) / u_d
    phi_d = math.asin(clamp(arg, -1.0, 1.0))
    theta_d = math.atan2(o1 * c + o2 * s, o3)
    return AttitudeDemand((o1, o2, o3), u_d, phi_d, theta_d, z3)
