"""The controller's parameters as plain data (SPEC §5–6), with their units: the APF and the
reference generator's limits, the position loop, the adaptive FTC, the wrench estimator and the
cascade's composition. The missions' TOML fills them (quadmodel/schema.py); the math that uses
them lives in companion/control/ and companion/estimation/."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


IMPROVED: Final = "improved"  # clearance-height form (z_oi + r_c − z), the SPEC's decision


LITERAL_HEIGHT: Final = "literal-height"  # the paper's (z_oi − z): stalls at the obstacle top


TRADITIONAL: Final = "traditional"  # Khatib's repulsion (paper (8)–(9)), no height factor


REPULSION_FORMS = (IMPROVED, LITERAL_HEIGHT, TRADITIONAL)


@dataclass(frozen=True)
class APFGains:
    k1: Vec3 = (1.0, 1.0, 1.0)  # attraction position gain (1/s)
    k2: Vec3 = (2.0, 2.0, 2.0)  # attraction velocity gain (1/s)
    k_rep: float = 1.0  # planar repulsion gain (N/m·…)
    k_h: float = 1.0  # height-factor gain (N/m)
    k_zeta: float = 1.0  # traditional (Khatib) repulsion gain (N·m)
    # Extra height h_c over the clearance height in the improved form, (z_oi + r_c + h_c − z).
    # With h_c = 0 (the SPEC's form) the trapped equilibrium lies below z_oi + r_c, because
    # the attraction pulls down, and the escape rides on the climb's overshoot; a thrust-
    # limited vehicle may not overshoot enough. h_c > 0 lifts the equilibrium over the ceiling.
    clearance_margin_m: float = 0.0
    # The planar field is singular at d → r_c; the denominator d² − r_c² is
    # floored at this fraction of r_p² − r_c² so it never yields inf/NaN.
    singular_floor: float = 0.02
    # Tracking margin δ on the collision radius in the planar field (improved and literal
    # forms): the field is singular at r_c + δ instead of r_c, so the reference keeps δ
    # between itself and the cylinder for the vehicle's tracking error and size. 0 is the
    # SPEC's field; capped at half of r_p − r_c so the safety band never vanishes.
    rc_margin_m: float = 0.0
    # Top guard (reference generator, improved and literal forms): while the reference is
    # within r_c + top_guard_margin_m of an obstacle's axis and no lower than
    # top_guard_height_m below its top, its descent is braked (at most top_guard_brake_mps2)
    # so that it stops top_guard_height_m above the top — it may not come down onto the
    # cylinder. The SPEC's field has no force above z_oi, so after an escape (the trap flag
    # off) the attraction brings the reference straight down on whatever it is over.
    # top_guard_height_m = 0 turns it off (the SPEC's behaviour).
    top_guard_height_m: float = 0.0
    top_guard_margin_m: float = 0.5
    top_guard_brake_mps2: float = 2.0
    # Speed limits of the reference (like PX4's MPC_Z_VEL_MAX_DN and MPC_XY_VEL_MAX): the
    # SPEC's virtual mass has none, and after an escape it comes down at 3 m/s and runs at
    # 3–4 m/s into the next field, faster than a lagging, fault-weakened vehicle can brake
    # behind it. inf: no limit (the SPEC's behaviour).
    v_down_max_mps: float = math.inf
    v_xy_max_mps: float = math.inf
    # Approach braking (m/s²): below an obstacle's top (+ top_guard_height_m) the reference
    # closes on its collision cylinder no faster than it could stop at this deceleration
    # before r_c + rc_margin_m, v_close ≤ √(2 a (d − r_c − δ)). The planar field alone rises
    # from 0 to its singularity within r_p − r_c (≈1 m, 0.4 s at 2.5 m/s): faster than the
    # vehicle's attitude follows, so it overshoots the braking reference into the cylinder.
    # inf: off (the SPEC's field).
    approach_brake_mps2: float = math.inf
    # Approach braking on the vehicle too (1/s; 0: off). Where an autopilot flies the reference
    # with its own lag and its own estimate (offboard), the vehicle was seen 0.7 m nearer an
    # obstacle than the reference it was sent. With this on, the braking profile is taken at the
    # nearer of the reference and the vehicle, and a vehicle inside r_c + δ makes the reference
    # back away from the obstacle at this rate per metre of intrusion.
    approach_vehicle_gain: float = 0.0
    # Tilt limit of the reference's force (deg), below the position loop's tilt_max_deg so
    # the tracking loop keeps authority to correct |z3| while the reference brakes at its
    # limit; inf: the same limit as the position loop (the SPEC's single projection).
    reference_tilt_max_deg: float = math.inf


@dataclass(frozen=True)
class FeasibleForce:
    """Limits of the force a quadrotor can apply (SPEC §5 feasible-force projection)."""

    lift_floor_frac: float = 0.5  # F_z ≥ T_min = frac · m g (cannot pull down)
    tilt_max_deg: float = 35.0  # |F_xy| ≤ F_z tan(θ_max), like PX4's MPC_TILTMAX_AIR
    thrust_frac: float = 0.8  # |F| ≤ frac · Σ ρ̂_i f_max


@dataclass(frozen=True)
class PositionGains:
    K_P: Vec3 = (4.0, 4.0, 4.0)  # 1/s²
    K_D: Vec3 = (4.0, 4.0, 4.0)  # 1/s


@dataclass(frozen=True)
class FTCGains:
    a1: Vec4 = (1.0, 1.0, 1.0, 1.0)
    a2: Vec4 = (1.0, 2.0, 2.0, 1.0)
    k3: Vec4 = (6.0, 25.0, 25.0, 8.0)
    k4: Vec4 = (12.0, 60.0, 60.0, 20.0)
    gamma1: Vec4 = (0.05, 0.05, 0.05, 0.05)  # ρ̂ adaptation gain
    gamma2: Vec4 = (0.5, 0.5, 0.5, 0.5)  # D̄̂ adaptation gain
    rho_min: float = 0.1  # projection floor for ρ̂
    dbar_max: float = 0.5  # cap on D̄̂
    sigma: float = 0.0  # σ-leakage on D̄̂ (1/s)
    sat: str = "tanh"  # boundary layer tanh(z4/ε), or the paper's "sgn"
    eps: float = 0.01  # boundary-layer width
    int_limit: Vec4 = (2.0, 0.5, 0.5, 0.5)  # anti-windup bound on |∫e| (unit·s)
    cf_eta_wn: float = 60.0  # command-filter bandwidth for η_d → η̇_d (rad/s)
    cf_omega_wn: float = 120.0  # command-filter bandwidth for ω_d → ω̇_d (rad/s)
    cf_zeta: float = 1.0
    adapt_min_height_m: float = 0.3  # adapt only when airborne
    # Motor-lag compensation β ∈ [0, 1]: the command leads the nominal first-order
    # motor model so the applied thrust reaches the demand within one tick (β = 1).
    lag_compensation: float = 1.0


@dataclass(frozen=True)
class WrenchGains:
    cutoff_hz: float = 15.0  # low-pass on v, ω and the applied thrusts before differentiating
    q: float = 0.0003  # random-walk variance growth of ρ (1/s): how fast a fault is believed
    r_init: float = 0.05  # initial measurement variance of one sample's ρ_i
    r_alpha: float = 0.01  # learning rate of the measurement variance (per sample)
    r_floor: float = 1e-4
    min_thrust_frac: float = 0.15  # freeze while an applied thrust is below this × hover
    min_height_m: float = 0.3  # and on the ground
    fused_pull: float = 4.0  # 1/s: how hard the fused adaptive law is pulled to the estimate
    jump_beta: float = 0.02  # running-mean rate of the innovations for step detection
    jump_sigmas: float = 5.0  # how far beyond noise that mean must be …
    jump_min: float = 0.08  # … and how large (a step worth reporting, not estimator noise)
    holdoff_ticks: int = 10  # updates skipped after a freeze (ground, low thrust) ends


@dataclass(frozen=True)
class ControllerConfig:
    apf: APFGains = field(default_factory=APFGains)
    position: PositionGains = field(default_factory=PositionGains)
    ftc: FTCGains = field(default_factory=FTCGains)
    limits: FeasibleForce = field(default_factory=FeasibleForce)
    repulsion_form: str = IMPROVED
    adapt_rho: bool = True  # False: the "no FTC" variant
    leash_m: float = 2.0
    ftc_rate_hz: float = 250.0
    apf_rate_hz: float = 50.0
    heading: str = "fixed"  # "fixed" or "target" (face the target)
    psi_d_rad: float = 0.0
    # where the FTC's ρ̂ comes from: the paper's adaptive law, the wrench estimator, or the
    # adaptive law pulled toward the wrench estimate
    rho_source: str = "adaptive"
    wrench: WrenchGains = field(default_factory=WrenchGains)


RHO_SOURCES = ("adaptive", "wrench", "fused")
