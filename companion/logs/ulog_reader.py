"""PX4 ULog → FlightLog: the vehicle state, the motor outputs, the vehicle, and the events
(log messages, arming, navigation modes), for replay and the report.

pyulog parses the file; this module only picks topics and puts them on one time base. Every
state sample goes through mavio.wire.decode_state, the one NED/FRD → ENU/FLU path, so a
replayed ULog and a live MAVLink link give the same internal state for the same numbers.
"""

from __future__ import annotations

import contextlib
import io
import re
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyulog

from companion.logs.flightlog import FlightLog, MotorSeries, StateSeries, VehicleInfo
from mavio.wire import StateFields, decode_state

# vehicle_status.nav_state: values that have kept their meaning across PX4 releases.
NAV_STATES: dict[int, str] = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
}

# MAV_TYPE values a PX4 log is likely to carry.
MAV_TYPES: dict[int, str] = {
    1: "fixed_wing",
    2: "quadrotor",
    3: "coaxial",
    4: "helicopter",
    10: "ground_rover",
    12: "submarine",
    13: "hexarotor",
    14: "octorotor",
    15: "tricopter",
    19: "vtol_tailsitter_duorotor",
    20: "vtol_tailsitter_quadrotor",
    21: "vtol_tiltrotor",
    22: "vtol_fixedrotor",
}

MAV_AUTOPILOT_PX4 = 12
ARMING_STATE_ARMED = 2  # vehicle_status.arming_state (1: disarmed/standby)
N_MOTORS = 4  # quadrotor: the first four outputs are the motors

_UNIX_US_MIN = 10**15  # 2001-09-09 in µs: a boot clock never gets this far, a wall clock always has
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_MSG_HEADER = struct.Struct("<HB")  # ULog message header: size, type

Progress = Callable[[float], None]


def read_ulog(path: str | Path, progress: Progress | None = None) -> FlightLog:
    """Read a PX4 ULog; a file that cannot give a vehicle state raises ValueError (one line, naming
    the file), while a damaged or cut one gives what it holds, with warnings."""
    name = str(path)
    warnings: list[str] = []
    ulog, raw = _parse(Path(path), name, warnings)
    if progress is not None:
        progress(0.6)

    ts, state = _state(ulog, name, warnings)
    ts0 = int(ts[0])
    if progress is not None:
        progress(0.9)

    partial = _partial_tail(ulog, raw)
    if partial:
        warnings.append(f"file ends in an incomplete {partial}-byte record: the log was cut short")
    log = FlightLog(
        path=name,
        format="ulog",
        vehicle=_vehicle(ulog),
        state=state,
        motors=_motors(ulog, ts0, warnings),
        events=_events(ulog, ts0),
        counts={_topic_key(d): len(d.data["timestamp"]) for d in ulog.data_list},
        partial_tail=partial,
        t0_unix=_t0_unix(ulog, ts0),
        duration_s=float(state.t[-1] - state.t[0]),
        warnings=warnings,
    )
    if progress is not None:
        progress(1.0)
    return log


def _parse(path: Path, name: str, warnings: list[str]) -> tuple[pyulog.ULog, bytes]:
    """pyulog, with its many failure modes turned into one ValueError and its printed complaints
    (corruption, unknown version) kept as warnings rather than lost on stdout."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{name}: cannot read ULog file ({e.strerror or type(e).__name__})") from e
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            ulog = pyulog.ULog(io.BytesIO(raw))
    except Exception as e:  # pyulog raises ULogException, struct.error, UnicodeDecodeError, ... on garbage
        why = " ".join(str(e).split())  # one line, whatever pyulog put in it
        raise ValueError(f"{name}: not a readable ULog file ({type(e).__name__}: {why})") from e
    warnings.extend(f"pyulog: {line}" for line in printed.getvalue().splitlines() if line.strip())
    if ulog.file_corruption:
        warnings.append("pyulog found corrupt data and skipped it: some samples may be missing")
    if ulog.dropouts:
        lost_ms = sum(getattr(d, "duration", 0) for d in ulog.dropouts)
        warnings.append(f"{len(ulog.dropouts)} logger dropouts ({lost_ms} ms of data lost)")
    return ulog, raw


def _topic(ulog: pyulog.ULog, topic: str) -> dict[str, np.ndarray] | None:
    """The first instance of a topic, or None (get_dataset raises where a topic is absent)."""
    for d in ulog.data_list:
        if d.name == topic and d.multi_id == 0:
            return d.data
    return None


def _topic_key(d: pyulog.ULog.Data) -> str:
    return d.name if d.multi_id == 0 else f"{d.name}#{d.multi_id}"


def _zoh_index(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the latest source sample at or before each time (-1: none yet)."""
    return np.searchsorted(t_src, t, side="right") - 1


def _state(ulog: pyulog.ULog, name: str, warnings: list[str]) -> tuple[np.ndarray, StateSeries]:
    """Position/velocity at their own times, attitude and rates held to them."""
    lpos, att = _topic(ulog, "vehicle_local_position"), _topic(ulog, "vehicle_attitude")
    missing = [n for n, d in (("vehicle_local_position", lpos), ("vehicle_attitude", att)) if d is None]
    if missing:
        raise ValueError(f"{name}: ULog has no {' or '.join(missing)} topic, so no vehicle state")
    t_pos = lpos["timestamp"].astype(np.int64)
    t_att = att["timestamp"].astype(np.int64)
    quat = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1).astype(np.float64)

    t_first = t_att[0]
    rates_topic = _topic(ulog, "vehicle_angular_velocity")
    if rates_topic is not None:
        t_rate = rates_topic["timestamp"].astype(np.int64)
        rates = np.stack([rates_topic[f"xyz[{i}]"] for i in range(3)], axis=1).astype(np.float64)
        t_first = max(t_first, t_rate[0])
    elif all(k in att for k in ("rollspeed", "pitchspeed", "yawspeed")):  # PX4 before v1.10
        t_rate = t_att
        rates = np.stack([att[k] for k in ("rollspeed", "pitchspeed", "yawspeed")], axis=1).astype(np.float64)
    else:
        warnings.append("no body rates in the log (vehicle_angular_velocity, vehicle_attitude.rollspeed): omega is 0")
        t_rate, rates = t_att[:1], np.zeros((1, 3))

    keep = t_pos >= t_first  # nothing to hold before the first attitude (and rate) sample
    t_pos = t_pos[keep]
    pv = np.stack([lpos[k][keep] for k in ("x", "y", "z", "vx", "vy", "vz")], axis=1).astype(np.float64)
    ned = np.hstack([pv, quat[_zoh_index(t_att, t_pos)], rates[_zoh_index(t_rate, t_pos)]])

    valid = np.isfinite(ned).all(axis=1) & (np.linalg.norm(ned[:, 6:10], axis=1) > 0.0)
    nan_pos = int(np.count_nonzero(~np.isfinite(pv[:, :3]).all(axis=1)))
    bad = int(np.count_nonzero(~valid))
    if bad:
        other = f" ({bad - nan_pos} more with NaN velocity/attitude/rates)" if bad > nan_pos else ""
        warnings.append(f"skipped {nan_pos} state samples with NaN position (estimator not valid yet){other}")
    t_pos, ned = t_pos[valid], ned[valid]
    if len(t_pos) == 0:
        raise ValueError(f"{name}: ULog has no valid vehicle_local_position sample (all NaN or before attitude)")

    n = len(t_pos)
    p, v, q, w = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3))
    for i, (tu, row) in enumerate(zip(t_pos.tolist(), ned.tolist())):
        s = decode_state(StateFields(tu, tuple(row)))
        p[i], v[i], q[i], w[i] = s.p, s.v, s.q, s.omega
    t = (t_pos - t_pos[0]) * 1e-6  # from integer µs: no float rounding of the absolute time
    return t_pos, StateSeries(t=t, p=p, v=v, q=q, omega=w)


def _motors(ulog: pyulog.ULog, ts0: int, warnings: list[str]) -> MotorSeries | None:
    """actuator_motors where the log has it (the allocator's 0..1 commands), else actuator_outputs."""
    am = _topic(ulog, "actuator_motors")
    if am is not None:
        cols = [f"control[{i}]" for i in range(N_MOTORS) if f"control[{i}]" in am]
        if len(cols) == N_MOTORS:
            raw = np.stack([am[c] for c in cols], axis=1).astype(np.float64)
            u = np.clip(np.nan_to_num(raw, nan=0.0), 0.0, 1.0)  # PX4 writes NaN for a stopped motor
            return MotorSeries(_rel_s(am["timestamp"], ts0), u, raw, "actuator_motors (normalized 0..1)")
    ao = _topic(ulog, "actuator_outputs")
    if ao is None:
        warnings.append("no actuator_motors or actuator_outputs topic: no motor data")
        return None
    cols = [f"output[{i}]" for i in range(N_MOTORS) if f"output[{i}]" in ao]
    if len(cols) < N_MOTORS:
        warnings.append(f"actuator_outputs has only {len(cols)} outputs, a quadrotor needs {N_MOTORS}: no motor data")
        return None
    raw = np.stack([ao[c] for c in cols], axis=1).astype(np.float64)
    normalized = normalize_outputs(raw)
    if normalized is None:
        lo, hi = float(np.nanmin(raw)), float(np.nanmax(raw))
        warnings.append(f"actuator_outputs range {lo:g}..{hi:g} is neither PWM nor 0..1: no motor data")
        return None
    u, units = normalized
    return MotorSeries(_rel_s(ao["timestamp"], ts0), u, raw, f"actuator_outputs ({units})")


def normalize_outputs(raw: np.ndarray) -> tuple[np.ndarray, str] | None:
    """actuator_outputs carry PWM µs on most setups and 0..1 on some (UAVCAN, SITL variants): the
    values say which. None where they fit neither."""
    finite = raw[np.isfinite(raw)]
    if finite.size == 0:
        return None
    hi = float(finite.max())
    if hi > 100.0:  # PWM: disarmed ~900-1000, full ~2000
        return np.clip((np.nan_to_num(raw, nan=1000.0) - 1000.0) / 1000.0, 0.0, 1.0), "PWM 1000-2000 µs"
    if hi <= 1.0 + 1e-3 and float(finite.min()) >= -1.0 - 1e-3:
        return np.clip(np.nan_to_num(raw, nan=0.0), 0.0, 1.0), "normalized 0..1"
    return None


def _rel_s(timestamps: np.ndarray, ts0: int) -> np.ndarray:
    return (timestamps.astype(np.int64) - ts0) * 1e-6


def _vehicle(ulog: pyulog.ULog) -> VehicleInfo:
    """The parameters say what PX4 announced over MAVLink; vehicle_status is the fallback."""
    params = ulog.initial_parameters
    status = _topic(ulog, "vehicle_status")
    if "MAV_TYPE" in params:
        mav_type: int | None = int(params["MAV_TYPE"])
        type_name = MAV_TYPES.get(mav_type, f"MAV_TYPE {mav_type}")
    else:
        mav_type, type_name = _type_from_status(status, params)
    system: int | None = int(params["MAV_SYS_ID"]) if "MAV_SYS_ID" in params else None
    if system is None and status is not None and "system_id" in status:
        system = int(status["system_id"][0])
    return VehicleInfo(
        system=system,
        component=1,
        mav_type=mav_type,
        autopilot=MAV_AUTOPILOT_PX4,
        type_name=type_name,
        autopilot_name="PX4",
    )


def _type_from_status(status: dict[str, np.ndarray] | None, params: dict) -> tuple[int | None, str]:
    """vehicle_status knows rotary from fixed wing only; the rotor count makes a rotary wing a MAV_TYPE."""
    if status is None:
        return None, "unknown"
    if "vehicle_type" in status:  # 1: rotary wing, 2: fixed wing, 3: rover
        kind = int(status["vehicle_type"][0])
        if kind == 2:
            return 1, MAV_TYPES[1]
        rotary = kind == 1
    else:  # PX4 before v1.12
        rotary = "is_rotary_wing" in status and bool(status["is_rotary_wing"][0])
    if not rotary:
        return None, "unknown"
    mav_type = {3: 15, 4: 2, 6: 13, 8: 14}.get(int(params.get("CA_ROTOR_COUNT", 0)))
    return mav_type, MAV_TYPES[mav_type] if mav_type is not None else "rotary_wing"


def _events(ulog: pyulog.ULog, ts0: int) -> list[tuple[float, str]]:
    """Log messages, arming changes and mode changes on the state's time base, in time order."""
    events: list[tuple[int, str]] = []
    messages = list(ulog.logged_messages)
    for tagged in ulog.logged_messages_tagged.values():
        messages.extend(tagged)
    for m in messages:
        text = _ANSI.sub("", m.message).strip()
        events.append((int(m.timestamp), f"{m.log_level_str()}: {text}"))

    status = _topic(ulog, "vehicle_status")
    armed_topic = _topic(ulog, "actuator_armed")
    if status is not None and "arming_state" in status:
        t_arm, armed = status["timestamp"], status["arming_state"] == ARMING_STATE_ARMED
    elif armed_topic is not None:
        t_arm, armed = armed_topic["timestamp"], armed_topic["armed"] != 0
    else:
        t_arm, armed = np.zeros(0, np.int64), np.zeros(0, bool)
    # Changes only; a log that starts armed (an in-air restart) says so at its first sample.
    for i in _changes(armed, first=bool(len(armed) and armed[0])):
        events.append((int(t_arm[i]), "armed" if armed[i] else "disarmed"))

    if status is not None and "nav_state" in status:
        nav = status["nav_state"].astype(np.int64)
        for i in _changes(nav, first=True):  # the mode the log starts in is worth knowing too
            n = int(nav[i])
            events.append(
                (int(status["timestamp"][i]), f"mode: {NAV_STATES[n]}" if n in NAV_STATES else f"nav_state {n}")
            )

    events.sort(key=lambda e: e[0])  # stable: same-time entries keep their source order
    return [((tu - ts0) * 1e-6, text) for tu, text in events]


def _changes(values: np.ndarray, first: bool) -> np.ndarray:
    """Indices where a value differs from the one before (and 0 if `first`)."""
    idx = np.flatnonzero(values[1:] != values[:-1]) + 1
    return np.concatenate([[0], idx]) if first and len(values) else idx


def _t0_unix(ulog: pyulog.ULog, ts0: int) -> float | None:
    """Wall-clock time of the first state sample: from GPS UTC where a fix gave it, else the log's
    own clock where it is already Unix time (SITL runs on the host's clock), else unknown."""
    for topic in ("vehicle_gps_position", "sensor_gps"):
        gps = _topic(ulog, topic)
        if gps is None or "time_utc_usec" not in gps:
            continue
        utc = gps["time_utc_usec"].astype(np.int64)
        ok = utc > _UNIX_US_MIN
        if ok.any():
            offset = int(np.median(utc[ok] - gps["timestamp"].astype(np.int64)[ok]))
            return (ts0 + offset) * 1e-6
    if ulog.start_timestamp > _UNIX_US_MIN:
        return ts0 * 1e-6
    return None


def _partial_tail(ulog: pyulog.ULog, raw: bytes) -> int:
    """Bytes of a last record cut off by the end of the file. pyulog stops there without a word, so
    walk the record headers (size, type) to find it. Only where pyulog itself walked them in order:
    after a resync or with appended data the walk would not follow the same records."""
    if ulog.file_corruption or ulog.has_data_appended:
        return 0
    n, off = len(raw), 16  # the file header is 16 bytes
    unpack = _MSG_HEADER.unpack_from
    while off + 3 <= n:
        size, _ = unpack(raw, off)
        if off + 3 + size > n:
            break
        off += 3 + size
    return n - off
