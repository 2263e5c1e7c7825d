"""A flight log as plain arrays, whatever file it came from (MAVLink tlog, PX4 ULog):
what replay, the passive estimator, the planner check and the report read.

Frames are the internal ones (world ENU, body FLU, SI units; quadmodel.frames did the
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
class Boot:
    """One run of the vehicle's clock: a log is split where that clock restarts (a reboot),
    and each boot is placed on the log's own receive timestamps, so boots never interleave."""

    index: int  # 1-based
    t_start: float  # s, on the log's time axis
    t_end: float
    clock_start_s: float  # the vehicle's own clock (time since its boot) at t_start
    clock_end_s: float
    state_samples: int = 0


@dataclass
class Flight:
    """An armed span of one boot (arming to disarming, or to the end of the boot)."""

    index: int  # 1-based
    boot: int  # 1-based
    t_start: float
    t_end: float
    armed_recorded: bool = True  # False: the log says nothing of arming; the whole boot is taken

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_start


def flights_from_events(events: list[tuple[float, str]], boots: list[Boot], any_heartbeat: bool,
                        disarm_first_means_armed: bool = False) -> list[Flight]:  # fmt: skip
    """Armed spans per boot from the "armed"/"disarmed" events; a log without arming
    information at all (a simulator API session) is one flight per boot."""
    out: list[Flight] = []
    for b in boots:
        inside = [(t, text) for t, text in events if b.t_start <= t <= b.t_end and text in ("armed", "disarmed")]
        if not inside and not any_heartbeat:
            out.append(Flight(len(out) + 1, b.index, b.t_start, b.t_end, armed_recorded=False))
            continue
        # a log that records changes only (DataFlash, from arming) and starts armed says so by disarming first
        start = b.t_start if disarm_first_means_armed and inside and inside[0][1] == "disarmed" else None
        for t, text in inside:
            if text == "armed" and start is None:
                start = t
            elif text == "disarmed" and start is not None:
                out.append(Flight(len(out) + 1, b.index, start, t))
                start = None
        if start is not None:
            out.append(Flight(len(out) + 1, b.index, start, b.t_end))
    return out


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
    boots: list[Boot] = field(default_factory=list)
    flights: list[Flight] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)  # autopilot parameters the log records (DataFlash PARM)
    log_index: int = 1  # which log of the file this is (a file can hold logs copied together)
    logs_in_file: int = 1

    @property
    def valid_messages(self) -> int:
        return sum(self.counts.values())
