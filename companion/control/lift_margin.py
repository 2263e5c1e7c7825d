"""The planner's limits from the estimated lift margin (pure).

A motor that lost effectiveness takes thrust away from everything the reference may ask:
the total force, the tilt at which the weight is still carried, the horizontal
deceleration that brakes an approach, and the upward margin that stops a descent. The
reference generator's limits (FeasibleForce, APFGains speed and braking limits) are set for
the nominal motors; here they are scaled by what the live ρ̂ says is left, so a
fault-weakened vehicle is never asked to brake harder or fly faster than it still can.

With m the mass, g gravity, thrust_frac the share of the motors' lift the planner may use
and L(ρ̂) the largest collective lift with zero torque (Allocator.max_lift: the weakest
motor bounds it, as in direct mode):

    F(ρ̂)     = thrust_frac · L(ρ̂)                            (the force the reference may ask)
    θ_max(ρ̂) = min(θ_max, acos(m g / F(ρ̂)))                 (tilt at which the weight is carried)
    a_h(ρ̂)   = √(F² − (m g)²) / m                             (level horizontal acceleration)
    a_z(ρ̂)   = (F − m g) / m                                   (upward acceleration margin)
    a_brake  ← a_brake · a_h(ρ̂)/a_h(1),   v_xy_max ← v_xy_max · √(a_h(ρ̂)/a_h(1))
    v_down   ← v_down · √(a_z(ρ̂)/a_z(1))

Speeds scale with the square root so that the stopping distance v²/(2a) is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from quadmodel.params import APFGains, FeasibleForce
from quadmodel.vehicle import VehicleParams


@dataclass(frozen=True)
class MarginLimits:
    limits: FeasibleForce  # the reference's force limits (its own tilt limit folded in)
    gains: APFGains  # the speed and braking limits scaled
    lateral_ratio: float  # a_h(ρ̂)/a_h(1): 1 with nominal motors, 0 when no lateral force is left
    vertical_ratio: float  # a_z(ρ̂)/a_z(1)


def _scaled(x: float, r: float) -> float:
    return x if math.isinf(x) else x * r  # an unlimited speed stays unlimited (not inf · 0)


def margin_limits(P: VehicleParams, limits: FeasibleForce, gains: APFGains, lift_n: float,
                  lift_nominal_n: float) -> MarginLimits:  # fmt: skip
    """The reference's limits when the motors give lift_n of collective lift with zero torque
    (L(ρ̂), N) where the nominal motors give lift_nominal_n (L(1))."""
    w = P.m * P.g
    f, f_nom = limits.thrust_frac * lift_n, limits.thrust_frac * lift_nominal_n
    ref_tilt = min(limits.tilt_max_deg, gains.reference_tilt_max_deg)
    if not (math.isfinite(f_nom) and f_nom > w):  # unbounded motors, or a vehicle that cannot hover
        return MarginLimits(replace(limits, tilt_max_deg=ref_tilt), gains, 1.0, 1.0)
    lat = math.sqrt(max(f * f - w * w, 0.0)) / math.sqrt(f_nom * f_nom - w * w)
    vert = max(f - w, 0.0) / (f_nom - w)
    carried = math.degrees(math.acos(min(w / f, 1.0))) if f > 0.0 else 0.0
    g2 = replace(gains, approach_brake_mps2=_scaled(gains.approach_brake_mps2, lat),
                 v_xy_max_mps=_scaled(gains.v_xy_max_mps, math.sqrt(lat)),
                 v_down_max_mps=_scaled(gains.v_down_max_mps, math.sqrt(vert)))  # fmt: skip
    return MarginLimits(replace(limits, tilt_max_deg=min(ref_tilt, carried)), g2, lat, vert)
