"""Reading MAVLink telemetry logs (.tlog: an 8-byte big-endian µs timestamp before each
packet), MAVLink 1, 2 or mixed, damaged or not.

A log is framed once (fast: the CRC in C, no decoding), then only the messages replay
needs are decoded (the fast codec; pymavlink for text messages). Framing keeps what
pymavlink would read: every packet with a valid CRC counts, a whole packet whose CRC
does not match (a message definition that changed since the log was written) is
reported and skipped, bytes that are no packet at all are reported as damaged regions
with their offsets, and an incomplete last record is reported, never fatal.
"""

from __future__ import annotations

import collections
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fastcrc
import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import all as dialect  # noqa: E402

from companion.logs.flightlog import (  # noqa: E402
    Boot,
    DamagedRegion,
    FlightLog,
    ImuSeries,
    MotorSeries,
    StateSeries,
    VehicleInfo,
    flights_from_events,
)
from mavio.adapter import StateAdapter, TelemetryAdapter  # noqa: E402
from mavio.mavfast import codec_for  # noqa: E402
from mavio.wire import decode_state  # noqa: E402
from quadmodel import frames  # noqa: E402

_crc = fastcrc.crc16.mcrf4xx
V1, V2 = 0xFE, 0xFD
OK, BAD_CRC, UNKNOWN = 0, 1, 2
_CRC_EXTRA = {mid: bytes([cls.crc_extra]) for mid, cls in dialect.mavlink_map.items()}
_MAX_GAP_US = 3_600_000_000  # a timestamp more than an hour from its neighbour is damage …
_BACK_US = 1_000_000  # … and so is one going back by more than a second, …
# … unless the next record agrees with it: then a new log starts there (files copied together)
# heartbeat types that are not the vehicle (GCS, onboard computer, gimbal, ADS-B, camera, …)
_NOT_VEHICLE = {5, 6, 18, 26, 27, 30, 31, 32, 33}
_TYPE_NAMES = {1: "fixed wing", 2: "quadrotor", 3: "coaxial", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
               15: "tricopter"}  # fmt: skip
_AUTOPILOT_NAMES = {3: "ArduPilot", 12: "PX4", 8: "none (MAV_AUTOPILOT_INVALID)"}


class LogError(ValueError):
    """A log with nothing usable in it (the message names the file)."""


@dataclass
class TlogScan:
    """The framing of one log: per record (timestamp µs, frame start, frame end, message id,
    system, component, status OK/BAD_CRC/UNKNOWN)."""

    records: list[tuple[int, int, int, int, int, int, int]] = field(default_factory=list)
    damaged: list[DamagedRegion] = field(default_factory=list)
    partial_tail: int = 0
    bad_crc: dict[int, int] = field(default_factory=dict)
    size: int = 0
    log_starts: list[int] = field(default_factory=list)  # record indices where a new log starts (after 0)


def _frame_at(data: bytes, j: int, n: int):
    """The MAVLink frame starting at j: (end, msgid, system, component, status), "partial"
    if it runs past the end, None if j is no frame start."""
    if j >= n:
        return "partial"
    m = data[j]
    if m == V1:
        if j + 8 > n:
            return "partial"
        length = data[j + 1]
        hdr, end = 6, j + 8 + length
        msgid, sysid, comp = data[j + 5], data[j + 3], data[j + 4]
    elif m == V2:
        if j + 12 > n:
            return "partial"
        length, flags = data[j + 1], data[j + 2]
        if flags & 0xFE:
            return None
        hdr, end = 10, j + 12 + length + (13 if flags & 1 else 0)
        msgid, sysid, comp = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16), data[j + 5], data[j + 6]
    else:
        return None
    if end > n:
        return "partial"
    ce = _CRC_EXTRA.get(msgid)
    if ce is None:
        return end, msgid, sysid, comp, UNKNOWN
    got = data[j + hdr + length] | (data[j + hdr + length + 1] << 8)
    status = OK if _crc(ce, _crc(data[j + 1 : j + hdr + length], 0xFFFF)) == got else BAD_CRC
    return end, msgid, sysid, comp, status


def _resync(data: bytes, start: int, n: int) -> int:
    """The next record start after `start` whose frame has a valid CRC (n if none)."""
    k = start + 9
    while True:
        a, b = data.find(b"\xfe", k), data.find(b"\xfd", k)
        c = min(x for x in (a, b, n) if x >= 0)
        if c >= n:
            return n
        r = _frame_at(data, c, n)
        if r is not None and r != "partial" and r[4] == OK:
            return c - 8
        k = c + 1


def scan(data: bytes, progress: Callable[[float], None] | None = None) -> TlogScan:
    """Frame a whole log (see the module docstring for what counts as what)."""
    out = TlogScan(size=len(data))
    recs, bad = out.records, out.bad_crc
    n = len(data)
    i = 0
    prev_ts = None
    next_report = n // 20
    while i < n:
        if progress is not None and i >= next_report:
            progress(i / n)
            next_report += n // 20
        r = _frame_at(data, i + 8, n) if n - i > 8 else "partial"
        if r == "partial":
            j = _resync(data, i, n)
            if j >= n:  # nothing valid after it: an incomplete last record
                out.partial_tail = n - i
                break
            out.damaged.append(DamagedRegion(i, j - i, "truncated record"))
            i = j
            continue
        if r is not None:
            end, msgid, sysid, comp, status = r
            if status == OK:
                consistent = True
            else:  # a whole packet with a stale CRC, unless a valid record starts inside it (damage)
                consistent = (end == n or n - end < 20 or data[end + 8] in (V1, V2)) and _resync(data, i, n) >= end
            if consistent:
                ts = int.from_bytes(data[i : i + 8], "big")
                if prev_ts is not None and (ts - prev_ts > _MAX_GAP_US or prev_ts - ts > _BACK_US):
                    nxt = int.from_bytes(data[end : end + 8], "big") if end + 8 <= n else None
                    if nxt is not None and -_BACK_US <= nxt - ts <= _MAX_GAP_US and status == OK:
                        out.log_starts.append(len(recs))  # the next record agrees: a new log
                    else:
                        out.damaged.append(DamagedRegion(i, 8, "implausible timestamp (the previous one is used)"))
                        ts = prev_ts
                prev_ts = ts
                if status == BAD_CRC:
                    bad[msgid] = bad.get(msgid, 0) + 1
                else:
                    recs.append((ts, i + 8, end, msgid, sysid, comp, status))
                i = end
                continue
        j = _resync(data, i, n)
        reason = "no MAVLink packet here" if r is None else "packet with a bad CRC and broken framing"
        if j >= n and n - i < 300 and r is None and data[i + 8 : i + 9] in (b"\xfe", b"\xfd"):
            out.partial_tail = n - i
            break
        out.damaged.append(DamagedRegion(i, j - i, reason))
        i = j
    if progress is not None:
        progress(1.0)
    return out


class TlogFile:
    """One log, framed; decodes records on demand."""

    def __init__(self, path: str | Path, progress: Callable[[float], None] | None = None) -> None:
        self.path = str(path)
        try:
            self.data = Path(path).read_bytes()
        except OSError as e:
            raise LogError(f"{path}: cannot read: {e.strerror or e}") from None
        if not self.data:
            raise LogError(f"{path}: empty file (0 bytes), no MAVLink records")
        self.scan = scan(self.data, progress)
        if not self.scan.records:
            raise LogError(f"{path}: no valid MAVLink records in {len(self.data)} bytes (not a telemetry log?)")
        self._parser = dialect.MAVLink(None)
        self._parser.robust_parsing = True

    def parts(self) -> list[TlogFile]:
        """One view per log in the file (logs copied together into one file are split where a
        new log's timestamps start); each view shares the bytes, has its own records."""
        starts = [0, *self.scan.log_starts, len(self.scan.records)]
        if len(starts) == 2:
            return [self]
        out = []
        for k, (a, b) in enumerate(zip(starts, starts[1:])):
            v = object.__new__(TlogFile)
            v.path, v.data, v._parser = self.path, self.data, self._parser
            recs = self.scan.records[a:b]
            lo = recs[0][1] - 8
            hi = recs[-1][2] if b < len(self.scan.records) else len(self.data) + 1
            v.scan = TlogScan(recs, [d for d in self.scan.damaged if lo <= d.offset < hi],
                              self.scan.partial_tail if b == len(self.scan.records) else 0,
                              dict(self.scan.bad_crc) if k == 0 else {}, self.scan.size)  # fmt: skip
            out.append(v)
        return out

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.scan.records:
            cls = dialect.mavlink_map.get(r[3])
            name = cls.msgname if cls is not None else f"UNKNOWN_{r[3]}"
            out[name] = out.get(name, 0) + 1
        return dict(sorted(out.items()))

    def decode(self, rec):
        """One record → message (a fast record or a pymavlink message), None if unknown."""
        _, a, b, msgid, _, _, status = rec
        if status != OK:
            return None
        frame = self.data[a:b]
        c = codec_for(msgid, dialect)
        if c is not None:
            if frame[0] == V2:
                return c.unpack(frame[10 : 10 + frame[1]], frame)
            return c.unpack(frame[6 : 6 + frame[1]], frame)
        return self._parser.decode(bytearray(frame))

    def messages(self, ids: set[int], system: int | None = None) -> Iterator[tuple[int, object]]:
        """(tlog timestamp µs, message) for the records of these ids, in log order."""
        for rec in self.scan.records:
            if rec[3] in ids and (system is None or rec[4] == system):
                m = self.decode(rec)
                if m is not None:
                    yield rec[0], m


M = dialect
_STATE_IDS = {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
              M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
              M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION}  # fmt: skip
_MOTOR_IDS = {M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
              M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS}  # fmt: skip
_EVENT_IDS = {M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_HEARTBEAT}
# IMU messages in order of preference, and whether they carry SI units (else mG, mrad/s)
_IMU = {"HIGHRES_IMU": True, "HIL_SENSOR": True, "SCALED_IMU": False, "SCALED_IMU2": False, "RAW_IMU": False}
_IMU_IDS = {M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_SCALED_IMU,
            M.MAVLINK_MSG_ID_SCALED_IMU2, M.MAVLINK_MSG_ID_RAW_IMU}  # fmt: skip


def _imu_sample(msg, si: bool) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(specific force, rates), body FLU, SI."""
    a = (msg.xacc, msg.yacc, msg.zacc)
    w = (msg.xgyro, msg.ygyro, msg.zgyro)
    if not si:
        a = tuple(frames.mg_to_mps2(x) for x in a)
        w = tuple(frames.mrad_to_rad(x) for x in w)
    return frames.frd_to_flu(a), frames.frd_to_flu(w)


def detect_vehicle(log: TlogFile) -> VehicleInfo:
    """The vehicle is the most frequent autopilot heartbeat that is not a ground station,
    companion or payload; a log without one (a simulator API session) is attributed to
    whoever sent the state."""
    tally: dict[tuple[int, int], list] = {}
    for _, hb in log.messages({M.MAVLINK_MSG_ID_HEARTBEAT}):
        if hb.type in _NOT_VEHICLE or hb.autopilot == 8:
            continue
        key = (hb.get_srcSystem(), hb.get_srcComponent())
        tally.setdefault(key, [0, hb])[0] += 1
    if tally:
        (sysid, comp), (_, hb) = max(tally.items(), key=lambda kv: kv[1][0])
        return VehicleInfo(sysid, comp, hb.type, hb.autopilot, _TYPE_NAMES.get(hb.type, f"MAV_TYPE {hb.type}"),
                           _AUTOPILOT_NAMES.get(hb.autopilot, f"MAV_AUTOPILOT {hb.autopilot}"))  # fmt: skip
    senders: dict[tuple[int, int], int] = {}
    for r in log.scan.records:
        if r[3] in _STATE_IDS:
            senders[(r[4], r[5])] = senders.get((r[4], r[5]), 0) + 1
    if not senders:
        return VehicleInfo()
    sysid, comp = max(senders, key=senders.get)
    return VehicleInfo(sysid, comp, None, None, "simulated (no autopilot heartbeat)", "none")


def _mode_text(hb) -> str:
    try:
        return mavutil.mode_string_v10(hb)
    except Exception:  # an unknown autopilot/type pair
        return f"custom mode {hb.custom_mode}"


def _damage_warnings(damaged: list[DamagedRegion], few: int = 3) -> list[str]:
    """One line per region for a few, else one line: counts by kind and the first offsets."""
    if len(damaged) <= few:
        return [f"damaged region at byte {d.offset} ({d.length} bytes): {d.reason}" for d in damaged]
    kinds: dict[str, list[int]] = {}
    for d in damaged:
        kinds.setdefault(d.reason, []).append(d.length)
    what = "; ".join(f"{len(v)} × {k} ({sum(v)} bytes)" for k, v in sorted(kinds.items(), key=lambda kv: -len(kv[1])))
    first = ", ".join(f"{d.offset} ({d.length} bytes)" for d in damaged[:few])
    return [f"{len(damaged)} damaged regions, skipped: {what}; the first at bytes {first}"]


# a vehicle clock going back by more than this: the vehicle restarted (a new boot)
_REBOOT_BACK_US = 1_000_000
_WRAP32 = 1 << 32


def _vehicle_us(kind: str, msg) -> int | None:
    """The vehicle-clock stamp (µs since its boot) of a timed message."""
    if kind in ("HIL_ACTUATOR_CONTROLS", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "HIL_STATE_QUATERNION",
                "HIGHRES_IMU", "HIL_SENSOR", "RAW_IMU"):  # fmt: skip
        return int(msg.time_usec)
    ms = getattr(msg, "time_boot_ms", None)
    return None if ms is None else int(ms) * 1000


def read_tlog(path: str | Path, progress: Callable[[float], None] | None = None) -> tuple[FlightLog, TlogFile]:
    """A tlog → FlightLog of its first log (state through the one state path, motors, events,
    damage, boots and flights); read_tlog_all for every log in the file."""
    return read_tlog_all(path, progress)[0]


def read_tlog_all(path: str | Path,
                  progress: Callable[[float], None] | None = None) -> list[tuple[FlightLog, TlogFile]]:  # fmt: skip
    """Every log in a tlog file (usually one; logs copied together are split), each with its
    own vehicle, time base, boots and flights."""
    whole = TlogFile(path, None if progress is None else (lambda f: progress(0.6 * f)))
    parts = whole.parts()
    n_all = len(whole.scan.records)
    out = []
    done = 0
    for k, part in enumerate(parts):
        sub = None
        if progress is not None:
            base, share = 0.6 + 0.4 * done / n_all, 0.4 * len(part.scan.records) / n_all
            sub = lambda f, base=base, share=share: progress(base + share * f)  # noqa: E731
        flight = _read_part(part, path, sub)
        flight.log_index, flight.logs_in_file = k + 1, len(parts)
        if len(parts) > 1:
            flight.warnings.insert(0, f"this file holds {len(parts)} logs (copied together?); this is log {k + 1}, "
                                      f"records {done}..{done + len(part.scan.records) - 1}")  # fmt: skip
        done += len(part.scan.records)
        out.append((flight, part))
    if progress is not None:
        progress(1.0)
    return out


_WANTED_IDS = _STATE_IDS | _MOTOR_IDS | _EVENT_IDS | _IMU_IDS
_MOTOR_KINDS = ("HIL_ACTUATOR_CONTROLS", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS")


@dataclass
class _PartScan:
    """What one pass over a log's messages collects, each sample tagged with its boot."""

    imu_kind: str | None  # the one IMU message kept (the first of _IMU the log has)
    rows: dict[tuple[int, int], Any] = field(default_factory=dict)  # (boot, vehicle µs) → state fields
    motors: dict[str, list] = field(default_factory=dict)  # kind → [(boot, vehicle µs, 4 values)]
    events: list[tuple[int, int, str]] = field(default_factory=list)  # (boot, vehicle µs, text)
    imu: list = field(default_factory=list)
    boots: list[list[int]] = field(default_factory=list)  # [first tlog µs, first vehicle µs, last vehicle µs] each
    any_hb: bool = False
    prev_mode: str | None = None
    prev_armed: bool | None = None

    def heartbeat(self, msg, at_us: int) -> None:
        """The vehicle's heartbeat: arming and mode changes become events."""
        armed = bool(msg.base_mode & 128)
        mode = _mode_text(msg)
        if armed != self.prev_armed:
            self.events.append((len(self.boots) - 1, at_us, "armed" if armed else "disarmed"))
            self.prev_armed = armed
        if mode != self.prev_mode:
            self.events.append((len(self.boots) - 1, at_us, f"mode {mode}"))
            self.prev_mode = mode

    def clock(self, ts: int, us: int) -> bool:
        """Advance the current boot to vehicle time `us`; True when the vehicle's clock restarted."""
        boots = self.boots
        if not boots or us < boots[-1][2] - _REBOOT_BACK_US:
            boots.append([ts, us, us])
            self.prev_armed = self.prev_mode = None
            return True
        if us > boots[-1][2]:
            boots[-1][2] = us
        return False


def _adapter_factory(counts: dict[str, int]) -> Callable[[], StateAdapter]:
    """State from the simulator API's batches (closed by HIL_STATE_QUATERNION), else from
    autopilot telemetry (local position where the log has as much of it as of global)."""
    if counts.get("HIL_STATE_QUATERNION", 0) > 0:
        return lambda: StateAdapter(drop_stale=False)
    local = counts.get("LOCAL_POSITION_NED", 0) >= 0.5 * counts.get("GLOBAL_POSITION_INT", 0)
    where = "local" if local or not counts.get("GLOBAL_POSITION_INT") else "global"
    return lambda: TelemetryAdapter(where, drop_stale=False)


def _motor_values(kind: str, msg) -> list:
    """The first four outputs of a motor message, as logged."""
    if kind == "HIL_ACTUATOR_CONTROLS":
        return list(msg.controls[:4])
    if kind == "SERVO_OUTPUT_RAW":
        return [msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw]
    return list(msg.actuator[:4])


def _scan_part(log: TlogFile, veh: VehicleInfo, counts: dict[str, int],
               progress: Callable[[float], None] | None) -> _PartScan:  # fmt: skip
    """One pass over the messages replay needs, from the vehicle only; boots split where its clock restarts."""
    new_adapter = _adapter_factory(counts)
    adapter = new_adapter()
    sc = _PartScan(next((k for k in _IMU if counts.get(k)), None))
    sysid = veh.system
    boots = sc.boots
    offset_us = None  # vehicle clock − tlog clock, from the latest vehicle-timed message
    n_rec = len(log.scan.records)
    for k, (ts, msg) in enumerate(log.messages(_WANTED_IDS)):
        if progress is not None and k % 20000 == 0:
            progress(min(1.0, k / n_rec))
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if (src, msg.get_srcComponent()) == (veh.system, veh.component):
                sc.any_hb = True
                if offset_us is not None:
                    sc.heartbeat(msg, ts + offset_us)
            continue
        if kind == "STATUSTEXT":
            if offset_us is not None and src == sysid:
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                sc.events.append((len(boots) - 1, ts + offset_us, text))
            continue
        if sysid is not None and src != sysid:
            continue
        us = _vehicle_us(kind, msg)
        if us is None:
            continue
        if kind == "SERVO_OUTPUT_RAW" and boots:  # a uint32 µs stamp: it wraps every 71.6 min, no reboot
            us += round((boots[-1][2] - us) / _WRAP32) * _WRAP32 if boots[-1][2] - us > _WRAP32 // 2 else 0
        if sc.clock(ts, us):
            adapter = new_adapter()  # no state carried across a reboot
        b = len(boots) - 1
        offset_us = us - ts
        if kind in _IMU:
            if kind == sc.imu_kind:
                sc.imu.append((b, us, *_imu_sample(msg, _IMU[kind])))
        elif kind in _MOTOR_KINDS:
            sc.motors.setdefault(kind, []).append((b, us, _motor_values(kind, msg)))
        else:
            fields = adapter.feed(msg)
            if fields is not None:
                sc.rows[(b, fields.time_usec)] = fields  # one state per vehicle time (telemetry repeats it)
    return sc


def _timebase(boots: list[list[int]], rows: dict[tuple[int, int], Any],
              simulator: bool) -> tuple[Callable[[int, float], float], float]:  # fmt: skip
    """(boot, vehicle µs) → s, and the shift applied. Each boot is placed on the log's receive
    clock: its start where its first record came (never before the previous boot's end), then
    its own clock; t = 0 at the log's first vehicle-timed record, a simulator session's at its first state."""
    starts: list[float] = []
    for b, (ts_first, _, _) in enumerate(boots):
        s0 = (ts_first - boots[0][0]) * 1e-6
        if b:
            prev = boots[b - 1]
            s0 = max(s0, starts[-1] + (prev[2] - prev[1]) * 1e-6)
        starts.append(s0)

    def place(b: int, us: int) -> float:
        return starts[b] + (us - boots[b][1]) * 1e-6

    shift = place(*min(rows)) if rows and simulator else 0.0

    def tt(b: int, us: float) -> float:
        return place(b, int(us)) - shift

    return tt, shift


def _add_state(flight: FlightLog, sc: _PartScan, tt: Callable[[int, float], float],
               shift: float) -> collections.Counter:  # fmt: skip
    """The state series (by boot, then vehicle time: monotonic on the placed axis); the samples per boot."""
    if not sc.rows:
        flight.warnings.append("no vehicle state (LOCAL_POSITION_NED/GLOBAL_POSITION_INT with ATTITUDE*) in the log")
        return collections.Counter()
    keys = sorted(sc.rows)
    states = [decode_state(sc.rows[k]) for k in keys]
    flight.state = StateSeries(
        np.array([tt(b, u) for b, u in keys]),
        np.array([s.p for s in states]), np.array([s.v for s in states]),
        np.array([s.q for s in states]), np.array([s.omega for s in states]),
    )  # fmt: skip
    flight.duration_s = float(flight.state.t[-1] - flight.state.t[0])
    flight.t0_unix = (sc.boots[0][0] + shift * 1e6) * 1e-6
    return collections.Counter(b for b, _ in keys)


def _motor_series(motors: dict[str, list], tt: Callable[[int, float], float]) -> MotorSeries:
    """The motor message the log has most of; PWM normalized as 1000-2000 µs."""
    kind = max(motors, key=lambda k: len(motors[k]))
    ser = sorted(motors[kind], key=lambda x: (x[0], x[1]))
    raw = np.array([v for _, _, v in ser], dtype=float)
    t = np.array([tt(b, u) for b, u, _ in ser])
    if kind == "SERVO_OUTPUT_RAW" or np.nanmax(raw) > 2.0:
        u = np.clip((raw - 1000.0) / 1000.0, 0.0, 1.0)
        source = f"{kind} (PWM, normalized as 1000-2000 µs)"
    else:
        u = np.clip(raw, 0.0, 1.0)
        source = f"{kind} (normalized 0..1)"
    return MotorSeries(t, u, raw, source)


def _imu_series(imu: list, imu_kind: str | None, tt: Callable[[int, float], float]) -> ImuSeries:
    """The kept IMU's samples in time order (SI where the message is, else its own units)."""
    imu.sort(key=lambda x: (x[0], x[1]))
    units = "m/s², rad/s" if _IMU[imu_kind] else "mG, mrad/s"
    return ImuSeries(np.array([tt(x[0], x[1]) for x in imu]),
                     np.array([x[2] for x in imu]), np.array([x[3] for x in imu]),
                     f"{imu_kind} ({units}, body FRD as logged; kept in FLU, SI)")  # fmt: skip


def _add_warnings(flight: FlightLog, log: TlogFile) -> None:
    """Reboots, damage, CRC failures and a cut-off tail, each said once."""
    if len(flight.boots) > 1:
        flight.warnings.append(f"the vehicle's clock restarts {len(flight.boots) - 1} time(s) in this log "
                               f"(reboot): {len(flight.boots)} boots, each on its own time base")  # fmt: skip
    flight.warnings += _damage_warnings(flight.damaged)
    for mid, c in sorted(flight.bad_crc.items()):
        cls = dialect.mavlink_map.get(mid)
        flight.warnings.append(f"{c} packets of message id {mid} ({cls.msgname if cls else '?'}) fail their CRC "
                               "(a changed message definition?); skipped")  # fmt: skip
    if flight.partial_tail:
        flight.warnings.append(f"incomplete last record: {flight.partial_tail} bytes at byte "
                               f"{len(log.data) - flight.partial_tail}")  # fmt: skip


def _read_part(log: TlogFile, path: str | Path, progress: Callable[[float], None] | None) -> FlightLog:
    """One log of a file → FlightLog."""
    veh = detect_vehicle(log)
    counts = log.counts()
    sc = _scan_part(log, veh, counts, progress)
    flight = FlightLog(str(path), "tlog", veh, None, None, counts=counts, damaged=log.scan.damaged,
                       bad_crc=dict(log.scan.bad_crc), partial_tail=log.scan.partial_tail)  # fmt: skip
    tt, shift = _timebase(sc.boots, sc.rows, counts.get("HIL_STATE_QUATERNION", 0) > 0)
    per_boot = _add_state(flight, sc, tt, shift)
    flight.boots = [Boot(b + 1, tt(b, u0), tt(b, u1), u0 * 1e-6, u1 * 1e-6, per_boot.get(b, 0))
                    for b, (_, u0, u1) in enumerate(sc.boots)]  # fmt: skip
    if sc.motors:
        flight.motors = _motor_series(sc.motors, tt)
    if sc.imu:
        flight.imu = _imu_series(sc.imu, sc.imu_kind, tt)
    flight.events = sorted((tt(b, u), text) for b, u, text in sc.events)
    flight.flights = flights_from_events(flight.events, flight.boots, sc.any_hb)
    _add_warnings(flight, log)
    return flight
