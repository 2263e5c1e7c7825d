"""ArduPilot DataFlash (.bin, onboard) log → FlightLog, read with pymavlink's DFReader.

What replay needs from it (ArduCopter 4.x field names, TimeUS µs since boot):
- state: XKF1 (EKF3 core 0: PN/PE/PD, VN/VE/VD, NED) or NKF1 (EKF2), with ATT (Roll/Pitch/Yaw,
  degrees) held at each, and the body rates from IMU (GyrX/Y/Z, rad/s, FRD) held;
- IMU: IMU instance 0 (AccX/Y/Z m/s², GyrX/Y/Z rad/s, body FRD);
- motors: RCOU C1..C4 (PWM µs, 1000 = command 0, 2000 = 1);
- events: EV (10 armed, 11 disarmed), ARM (ArmState), MODE (its name), MSG (text).
A DataFlash log is one boot; its clock restarting inside the file still splits it.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.logs.flightlog import (
    Boot,
    FlightLog,
    ImuSeries,
    MotorSeries,
    StateSeries,
    VehicleInfo,
    flights_from_events,
)
from companion.logs.tlog_reader import LogError
from quadmodel import frames

_EV_ARMED, _EV_DISARMED = 10, 11
_WANTED = ["XKF1", "NKF1", "ATT", "IMU", "RCOU", "EV", "ARM", "MODE", "MSG", "PARM"]


def _read(path: Path):
    from pymavlink import DFReader

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            return DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as e:  # DFReader raises many kinds on garbage
        raise LogError(f"{path}: not a readable DataFlash log ({type(e).__name__}: {' '.join(str(e).split())})") \
            from None  # fmt: skip


@dataclass
class _Records:
    """The records replay needs, in file order, as (TimeUS, fields…) tuples."""

    counts: dict[str, int] = field(default_factory=dict)  # every record kind, wanted or not
    ekf: list[tuple] = field(default_factory=list)
    att: list[tuple] = field(default_factory=list)
    imu: list[tuple] = field(default_factory=list)
    rcou: list[tuple] = field(default_factory=list)
    events: list[tuple[int, str]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    frame: int | None = None
    ekf_name: str | None = None  # the first EKF's records only (XKF1 or NKF1, core 0)

    def add(self, kind: str, us: int, m) -> None:
        """One timed record of a wanted kind (PARM aside)."""
        if kind in ("XKF1", "NKF1"):
            if getattr(m, "C", 0) != 0:
                return
            if self.ekf_name is None:
                self.ekf_name = kind
            elif kind != self.ekf_name:
                return
            self.ekf.append((us, (m.PN, m.PE, m.PD), (m.VN, m.VE, m.VD)))
        elif kind == "ATT":
            self.att.append((us, m.Roll, m.Pitch, m.Yaw))
        elif kind == "IMU":
            if getattr(m, "I", 0) != 0:
                return
            self.imu.append((us, (m.AccX, m.AccY, m.AccZ), (m.GyrX, m.GyrY, m.GyrZ)))
        elif kind == "RCOU":
            self.rcou.append((us, [m.C1, m.C2, m.C3, m.C4]))
        else:
            self._add_event(kind, us, m)

    def _add_event(self, kind: str, us: int, m) -> None:
        if kind == "EV":
            if m.Id == _EV_ARMED:
                self.events.append((us, "armed"))
            elif m.Id == _EV_DISARMED:
                self.events.append((us, "disarmed"))
        elif kind == "ARM":
            self.events.append((us, "armed" if m.ArmState else "disarmed"))
        elif kind == "MODE":
            from pymavlink import mavutil

            num = getattr(m, "ModeNum", getattr(m, "Mode", None))
            self.events.append((us, f"mode {mavutil.mode_mapping_acm.get(num, num)}"))
        elif kind == "MSG":
            self.events.append((us, str(m.Message)))


def _collect(df, progress: Callable[[float], None] | None) -> _Records:
    """Every record of the log up to its end or its first undecodable one (a damaged tail)."""
    r = _Records()
    counts = r.counts
    n_read = 0
    while True:
        try:
            m = df.recv_msg()
        except Exception:  # a damaged tail
            break
        if m is None:
            break
        kind = m.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        n_read += 1
        if progress is not None and n_read % 50000 == 0:
            progress(min(0.95, df.offset / max(df.data_len, 1)))
        if kind not in _WANTED:
            continue
        us = getattr(m, "TimeUS", None)
        if kind == "PARM":
            r.params[str(m.Name)] = float(m.Value)
            if m.Name == "FRAME_CLASS":
                r.frame = int(m.Value)
            continue
        if us is not None:
            r.add(kind, us, m)
    return r


def _arming_from_rcou(r: _Records, warn: list[str]) -> None:
    """ArduCopter logs from arming by default (LOG_DISARMED 0), so the arming itself may be missing:
    armed where any motor output is above the disarmed PWM."""
    if not r.rcou or any(text in ("armed", "disarmed") for _, text in r.events):
        return
    on = [max(v) > 1050 for _, v in r.rcou]
    prev = False
    for (us, _), a in zip(r.rcou, on):
        if a != prev:
            r.events.append((us, "armed" if a else "disarmed"))
            prev = a
    if any(on):
        warn.append("no arming recorded in the log: armed spans taken from RCOU (any output above 1050 µs)")


def _state(r: _Records, ts: Callable[[object], np.ndarray]) -> StateSeries:
    """EKF position and velocity, with the latest ATT and IMU rates held at each EKF sample (ENU/FLU)."""
    ekf, att, imu = r.ekf, r.att, r.imu
    te = np.array([e[0] for e in ekf], dtype=float)
    ta = np.array([a[0] for a in att], dtype=float)
    ia = np.clip(np.searchsorted(ta, te, side="right") - 1, 0, len(ta) - 1)
    q = []
    for k in ia:
        _, roll, p, y = att[k]
        q.append(frames.quat_ned_frd_to_enu_flu(frames.euler_to_quat(math.radians(roll), math.radians(p),
                                                                     math.radians(y))))  # fmt: skip
    if imu:
        ti = np.array([x[0] for x in imu], dtype=float)
        ii = np.clip(np.searchsorted(ti, te, side="right") - 1, 0, len(ti) - 1)
        w = np.array([frames.frd_to_flu(imu[k][2]) for k in ii])
    else:
        w = np.zeros((len(te), 3))
    return StateSeries(ts(te), np.array([frames.ned_to_enu(e[1]) for e in ekf]),
                       np.array([frames.ned_to_enu(e[2]) for e in ekf]), np.array(q), w)  # fmt: skip


def read_dataflash(path: str | Path, progress: Callable[[float], None] | None = None) -> FlightLog:
    """An ArduPilot .bin → FlightLog (one boot); LogError when it holds no records."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        raise LogError(f"{path}: empty file (0 bytes), no DataFlash records")
    r = _collect(_read(path), progress)
    ekf, att, imu, rcou, frame = r.ekf, r.att, r.imu, r.rcou, r.frame
    warn: list[str] = []
    _arming_from_rcou(r, warn)
    if not r.counts:
        raise LogError(f"{path}: no DataFlash records (not an ArduPilot .bin log?)")
    veh = VehicleInfo(1, 1, 2 if frame in (None, 1) else None, 3, "quadrotor" if frame in (None, 1) else
                      f"FRAME_CLASS {frame}", "ArduPilot")  # fmt: skip
    log = FlightLog(str(path), "dataflash", veh, None, None, counts=dict(sorted(r.counts.items())), warnings=warn,
                    params=r.params)  # fmt: skip
    t0 = min(x[0] for x in (ekf[:1] + att[:1] + rcou[:1] + imu[:1])) if (ekf or att or rcou or imu) else 0

    def ts(us):
        return (np.asarray(us, dtype=float) - t0) * 1e-6

    if ekf and att:
        log.state = _state(r, ts)
        log.duration_s = float(log.state.t[-1] - log.state.t[0])
    else:
        log.warnings.append("no vehicle state (XKF1/NKF1 with ATT) in the log")
    if rcou:
        raw = np.array([v for _, v in rcou], dtype=float)
        log.motors = MotorSeries(ts([u for u, _ in rcou]), np.clip((raw - 1000.0) / 1000.0, 0.0, 1.0), raw,
                                 "RCOU C1..C4 (PWM, normalized as 1000-2000 µs)")  # fmt: skip
    if imu:
        log.imu = ImuSeries(ts([x[0] for x in imu]), np.array([frames.frd_to_flu(x[1]) for x in imu]),
                            np.array([frames.frd_to_flu(x[2]) for x in imu]), "IMU[0] (m/s², rad/s, body FRD as "
                            "logged; kept in FLU, SI)")  # fmt: skip
    log.events = sorted((float((u - t0) * 1e-6), text) for u, text in r.events)
    ends = [s.t[[0, -1]] for s in (log.state, log.motors) if s is not None and len(s.t)]
    if ends:
        a, b = float(min(e[0] for e in ends)), float(max(e[1] for e in ends))
        log.boots = [Boot(1, a, b, a + t0 * 1e-6, b + t0 * 1e-6, 0 if log.state is None else len(log.state))]
        log.flights = flights_from_events(log.events, log.boots, True, disarm_first_means_armed=True)
    if progress is not None:
        progress(1.0)
    return log
