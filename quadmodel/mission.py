"""A mission: vehicle, controller, world, target, faults, disturbances, noise, the raw
sensors' errors and its own pass criteria. Plain data; `quadmodel.schema` builds
it from TOML."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from quadmodel.faults import DisturbanceSchedule, FaultSchedule
from quadmodel.params import IMPROVED, LITERAL_HEIGHT, TRADITIONAL, ControllerConfig
from quadmodel.sensors import NoiseModel
from quadmodel.target import TargetPath
from quadmodel.vehicle import VehicleParams
from quadmodel.world import Obstacle

VARIANTS = ("improved", "traditional", "no-ftc", "literal-height")


@dataclass(frozen=True)
class HeightLimit:
    """Criterion: height below max_m whenever within r_p of obstacle (1-based index)."""

    obstacle: int
    max_m: float


@dataclass(frozen=True)
class WindowLimit:
    """Criterion: in fault window `window` (1-based, the mission's [[faults]] order) max |z3|
    ≤ max_z3_m and max |z4| ≤ max_z4 (None: that one unchecked). One row per window, so a
    window the FTC cannot do better in is not held to another window's bound."""

    window: int
    max_z3_m: float | None = None
    max_z4: float | None = None


@dataclass(frozen=True)
class Criteria:
    """What a run must show to pass; None switches a check off."""

    no_collision: bool = True
    min_clearance_m: float | None = None
    first_trap_time_s: tuple[float, float] | None = None
    peak_height_m: tuple[float, float] | None = None
    final_tracking_error_m: float | None = None
    height_limits: tuple[HeightLimit, ...] = ()
    fault_window_max_z3_m: float | None = None
    fault_window_max_z4: float | None = None
    fault_window_limits: tuple[WindowLimit, ...] = ()  # per-window bounds, beside the common ones
    no_crash: bool = False  # no touchdown harder than the landing gear takes (on the truth)
    min_surface_clearance_m: float | None = None  # clearance beyond r_c, on the truth
    trap_escaped: bool = False  # a trap must be detected and the target rejoined after it
    fault_estimate_tol: float | None = None  # autopilot flights: |ρ̂ − ρ| within this …
    fault_estimate_within_s: float = 2.0  # … this long after each fault onset


@dataclass(frozen=True)
class Sensors:
    """The raw sensors sim-bridge simulates for an autopilot's estimator: noise, bias and
    quantisation in HIL_SENSOR and HIL_GPS (sim_bridge/hil_sensors.py). Only those PX4-facing
    messages carry them; the state a companion flies by (NoiseModel) does not change.
    Defaults: a Pixhawk-class IMU (16-bit, ±16 g, ±2000 °/s), a LIS3MDL-like magnetometer,
    an MS5611/BMP388-class barometer and a u-blox M8/M9 GPS. White noise of a density n gives
    σ = n·√(sample rate) per sample (the Gazebo IMU plugin's convention): 0.040 m/s² and
    0.0040 rad/s at 250 Hz. Biases start at a seeded turn-on value and random-walk."""

    enabled: bool = True
    # accelerometer (specific force, body FRD)
    accel_noise_density: float = 0.0025  # m/s²/√Hz, white
    accel_bias_mps2: float = 0.02  # σ of the turn-on bias per axis, m/s²
    accel_bias_walk: float = 0.0005  # bias random walk, m/s² per √s
    accel_range_g: float = 16.0  # full scale ± (g0 = 9.80665 m/s²); beyond it the sample clips
    # gyro (body FRD)
    gyro_noise_density: float = 0.00025  # rad/s/√Hz, white
    gyro_bias_radps: float = 0.002  # σ of the turn-on bias per axis, rad/s
    gyro_bias_walk: float = 2e-5  # bias random walk, rad/s per √s
    gyro_range_dps: float = 2000.0  # full scale ±, °/s
    imu_bits: int = 16  # ADC resolution over the full scale: LSB = 2·range / 2^bits
    # magnetometer (body FRD)
    mag_noise_gauss: float = 0.003  # σ per sample, gauss
    mag_bias_gauss: float = 0.002  # σ of the constant bias per axis (residual hard iron), gauss
    mag_resolution_gauss: float = 0.000146  # LSB, gauss (LIS3MDL at ±4 gauss)
    # barometer
    baro_noise_m: float = 0.07  # σ per sample, metres of pressure altitude (≈ 0.8 Pa here)
    baro_drift_m: float = 0.1  # σ of a slow Gauss–Markov drift, m
    baro_drift_tau_s: float = 100.0  # its correlation time, s
    baro_resolution_pa: float = 0.1  # LSB, Pa
    baro_temp_noise_c: float = 0.02  # σ of the temperature per sample, °C
    baro_temp_resolution_c: float = 0.01  # LSB, °C
    # GPS (10 Hz HIL_GPS)
    gps_noise_m: float = 0.1  # σ of the white horizontal position error per axis, m
    gps_drift_m: float = 0.3  # σ of the Gauss–Markov horizontal drift per axis, m
    gps_alt_noise_m: float = 0.2  # σ of the white altitude error, m
    gps_alt_drift_m: float = 0.4  # σ of the Gauss–Markov altitude drift, m
    gps_drift_tau_s: float = 300.0  # correlation time of the drifts (multipath, atmosphere), s
    gps_vel_noise_mps: float = 0.05  # σ of the horizontal velocity error per axis, m/s
    gps_vz_noise_mps: float = 0.08  # σ of the vertical velocity error, m/s
    gps_satellites: int = 12  # satellites used, on average (varies ±2)


@dataclass(frozen=True)
class Mission:
    name: str
    source: str  # file it was read from
    duration_s: float
    physics_rate_hz: float
    seed: int
    vehicle: VehicleParams
    controller: ControllerConfig
    obstacles: tuple[Obstacle, ...]
    target: TargetPath
    faults: FaultSchedule = field(default_factory=FaultSchedule)
    disturbances: DisturbanceSchedule = field(default_factory=DisturbanceSchedule)
    noise: NoiseModel = field(default_factory=NoiseModel)
    criteria: Criteria = field(default_factory=Criteria)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensors: Sensors = field(default_factory=Sensors)

    def variant(self, name: str) -> Mission:
        """The same mission flown by one of the comparison variants."""
        c = self.controller
        if name == "improved":
            c = replace(c, repulsion_form=IMPROVED)
        elif name == "traditional":
            c = replace(c, repulsion_form=TRADITIONAL)
        elif name == "literal-height":
            c = replace(c, repulsion_form=LITERAL_HEIGHT)
        elif name == "no-ftc":
            c = replace(c, adapt_rho=False)
        else:
            raise ValueError(f"unknown variant {name!r} (choose from {', '.join(VARIANTS)})")
        return replace(self, controller=c)
