"""A flight log as plain arrays, whatever file it came from (MAVLink tlog, PX4 ULog):
what replay, the passive estimator, the planner check and the report read.

Frames are the internal ones (world ENU, body FLU, SI units; companion.frames did the
conversion at the reader); times are seconds from the log's first sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class VehicleInfo:
    system: int | None = None
    component: int | None = None
    mav_type: int | None = None  # MAV_TYPE (2: quadrotor)
    autopilot: int | None = None  # MAV_AUTOPILOT (3: ArduPilot, 12: PX4)
    type_name: str = "unknown"
    autopilot_name: str = "unknown"


@dataclass
class StateSeries:
    """The vehicle state over time (N samples)."""

    t: np.ndarray  # (N,) s
    p: np.ndarray  # (N, 3) position ENU, m (about the local origin)
    v: np.ndarray  # (N, 3) velocity ENU, m/s
    q: np.ndarray  # (N, 4) attitude of FLU in ENU, w-x-y-z
    omega: np.ndarray  # (N, 3) body rates FLU, rad/s

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class MotorSeries:
    """Motor outputs over time (M samples, n motors), normalized 0..1 where the source
    says how (PWM 1000–2000 µs, or already normalized), with the raw values kept."""

    t: np.ndarray  # (M,) s
    u: np.ndarray  # (M, n) normalized commands
    raw: np.ndarray  # (M, n) as logged (PWM µs, or 0..1)
    source: str  # message/topic they came from, e.g. "SERVO_OUTPUT_RAW (PWM 1000-2000 µs)"


@dataclass
class ImuSeries:
    """The IMU as logged (L samples): specific force and rates in body FLU."""

    t: np.ndarray  # (L,) s
    accel: np.ndarray  # (L, 3) specific force, m/s²
    gyro: np.ndarray  # (L, 3) rad/s
    source: str  # message/topic, e.g. "SCALED_IMU (mG, mrad/s)"


@dataclass
class DamagedRegion:
    offset: int  # byte offset in the file
    length: int  # bytes skipped
    reason: str


@dataclass
class FlightLog:
    path: str
    format: str  # "tlog" | "ulog"
    vehicle: VehicleInfo
    state: StateSeries | None
    motors: MotorSeries | None
    events: list[tuple[float, str]] = field(default_factory=list)  # (t s, text): STATUSTEXT, modes, arming
    counts: dict[str, int] = field(default_factory=dict)  # valid messages (or ULog samples) per type/topic
    damaged: list[DamagedRegion] = field(default_factory=list)  # regions that are not valid records
    bad_crc: dict[int, int] = field(default_factory=dict)  # message id → packets whose CRC does not match
    partial_tail: int = 0  # bytes of an incomplete last record (0: none)
    t0_unix: float | None = None  # wall-clock time of t = 0, where the log says
    duration_s: float = 0.0
    warnings: list[str] = field(default_factory=list)
    imu: ImuSeries | None = None

    @property
    def valid_messages(self) -> int:
        return sum(self.counts.values())
