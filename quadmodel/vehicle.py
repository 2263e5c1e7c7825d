"""Vehicle parameters, rotor geometry → effectiveness matrix L, thrust curve (SPEC §4).

The same data serves the truth model in sim_bridge and the nominal model in the
companion; L is always derived from the rotor table, never typed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadmodel.frames import frd_to_flu


@dataclass(frozen=True)
class Rotor:
    """One rotor: position in body FRD (m, PX4's CA_ROTORn_PX/PY) and spin seen from above."""

    x_frd_m: float
    y_frd_m: float
    spin: str  # "ccw" or "cw"


def px4_quad_x(l_m: float) -> tuple[Rotor, ...]:
    """PX4 "Quadrotor X" order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW."""
    a = l_m * math.sqrt(0.5)
    return (
        Rotor(a, a, "ccw"),
        Rotor(-a, -a, "ccw"),
        Rotor(a, -a, "cw"),
        Rotor(-a, a, "cw"),
    )


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters (SI). Defaults are the paper's quadrotor (section 4)."""

    m: float = 0.55  # mass, kg
    l: float = 0.11  # motor-to-centre distance, m
    c: float = 1.1905e-2  # yaw moment per newton of thrust, m
    Jx: float = 1.9e-3  # kg·m²
    Jy: float = 1.9e-3
    Jz: float = 2.4e-3
    g: float = 9.81  # m/s²
    K: tuple[float, float, float] = (0.01, 0.01, 0.01)  # translational drag, N·s/m
    f_max: float = math.inf  # per-motor thrust limit, N (inf: unsaturated, the paper's ideal)
    motor_tau: float = 0.0  # motor first-order time constant, s (0: ideal)
    # thrust at full command (N) where f_max is inf: what normalized commands scale to
    f_full: float = math.nan
    thrust_curve_k: float = 0.0  # f = f_max (k u² + (1−k) u), like PX4's THR_MDL_FAC
    rotors: tuple[Rotor, ...] = field(default_factory=lambda: px4_quad_x(0.11))

    @property
    def J(self) -> tuple[float, float, float]:
        return (self.Jx, self.Jy, self.Jz)


def effectiveness_matrix(p: VehicleParams) -> tuple[tuple[float, ...], ...]:
    """L (rows: lift, roll, pitch, yaw torque in body FLU) from the rotor table.

    A rotor at r (FLU) lifting f along +z gives torque r × f e3 = (y f, −x f, 0);
    its drag torque opposes its spin: a CCW rotor (from above) yaws the body CW,
    i.e. −c f about +z_up.
    """
    lift, roll, pitch, yaw = [], [], [], []
    for r in p.rotors:
        x, y, _ = frd_to_flu((r.x_frd_m, r.y_frd_m, 0.0))
        lift.append(1.0)
        roll.append(y)
        pitch.append(-x)
        yaw.append(-p.c if r.spin == "ccw" else p.c)
    return (tuple(lift), tuple(roll), tuple(pitch), tuple(yaw))


def invert4(a: tuple[tuple[float, ...], ...]) -> list[list[float]]:
    """Inverse of a 4×4 matrix (Gauss–Jordan, partial pivoting); plain floats for speed."""
    n = 4
    m = [list(map(float, a[i])) + [1.0 if j == i else 0.0 for j in range(n)] for i in range(n)]
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(m[r][col]))
        if abs(m[piv][col]) < 1e-12:
            raise ValueError("matrix is singular: rotor geometry gives no full-rank effectiveness")
        m[col], m[piv] = m[piv], m[col]
        d = m[col][col]
        m[col] = [v / d for v in m[col]]
        for r in range(n):
            if r != col:
                fct = m[r][col]
                if fct != 0.0:
                    m[r] = [vr - fct * vc for vr, vc in zip(m[r], m[col])]
    return [row[n:] for row in m]


def thrust_to_command(f: float, f_max: float, k: float) -> float:
    """Motor thrust (N) → normalized command u ∈ [0, 1] through f = f_max (k u² + (1−k) u)."""
    if not math.isfinite(f_max):
        raise ValueError("normalized commands need a finite f_max")
    r = f / f_max
    if not r > 0.0:  # also NaN
        return 0.0
    if r >= 1.0:
        return 1.0
    # k u² + (1−k) u − r = 0, positive root in the cancellation-free form 2r / (b + √(b² + 4kr))
    b = 1.0 - k
    if r <= 0.0:
        return 0.0
    return min(2.0 * r / (b + math.sqrt(b * b + 4.0 * k * r)), 1.0)


def command_to_thrust(u: float, f_max: float, k: float) -> float:
    """Normalized command u ∈ [0, 1] → thrust (N)."""
    u = min(max(u, 0.0), 1.0)
    return f_max * (k * u * u + (1.0 - k) * u)


def full_scale_thrust(p: VehicleParams) -> float:
    """Thrust of a motor at command 1 (N): f_max, or for an unsaturated (ideal) motor f_full,
    by default twice the vehicle's weight."""
    if math.isfinite(p.f_max):
        return p.f_max
    return p.f_full if math.isfinite(p.f_full) else 2.0 * p.m * p.g
