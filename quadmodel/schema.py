"""Mission/config files (TOML): one schema for both programs, every key validated.

A mission file may `include` other files (vehicle, gains); tables merge, the
including file wins. Any problem raises ConfigError with one line naming the
file, the key and the reason; the CLI turns it into exit code 2.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadmodel.faults import DisturbanceSchedule, DisturbanceWindow, FaultSchedule, FaultWindow
from quadmodel.mission import Criteria, HeightLimit, Mission, Sensors, WindowLimit
from quadmodel.params import (
    RHO_SOURCES,
    APFGains,
    ControllerConfig,
    FeasibleForce,
    FTCGains,
    PositionGains,
    WrenchGains,
)
from quadmodel.sensors import NoiseModel
from quadmodel.target import Segment, TargetPath
from quadmodel.vehicle import Rotor, VehicleParams, effectiveness_matrix, invert4, px4_quad_x
from quadmodel.world import Obstacle

# the FTC's ρ̂ by default: the paper's adaptive law. The fused law tracks better on the
# realistic mission but not on every safety metric of the ideal one (docs/estimators.md, issue #7), and
# the default must be at least as good as the adaptive law everywhere. The published
# estimate (RHO1..4) is the wrench estimator's whichever the FTC uses.
DEFAULT_RHO_SOURCE = "adaptive"


class ConfigError(Exception):
    """A config problem, already phrased as one line: 'FILE: KEY: reason'."""


# --- field checkers ----------------------------------------------------------

Check = Callable[[Any], Any]  # returns the converted value or raises ValueError(reason)


def num(
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
) -> Check:
    def check(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise ValueError(f"must be finite, got {v}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise ValueError(f"must be {'>' if lo_open else '≥'} {lo:g}, got {v:g}")
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise ValueError(f"must be {'<' if hi_open else '≤'} {hi:g}, got {v:g}")
        return v

    return check


def integer(lo: int | None = None) -> Check:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"must be an integer, got {type(v).__name__} {v!r}")
        if lo is not None and v < lo:
            raise ValueError(f"must be ≥ {lo}, got {v}")
        return v

    return check


def integer_in(lo: int, hi: int) -> Check:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"must be an integer, got {type(v).__name__} {v!r}")
        if not lo <= v <= hi:
            raise ValueError(f"must be between {lo} and {hi}, got {v}")
        return v

    return check


def string(choices: tuple[str, ...] | None = None) -> Check:
    def check(v: Any) -> str:
        if not isinstance(v, str):
            raise ValueError(f"must be a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    return check


def boolean(v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"must be true or false, got {type(v).__name__} {v!r}")
    return v


def vec(n: int | None, item: Check) -> Check:
    def check(v: Any) -> tuple:
        if not isinstance(v, list):
            raise ValueError(f"must be a list{'' if n is None else f' of {n} values'}, got {type(v).__name__} {v!r}")
        if n is not None and len(v) != n:
            raise ValueError(f"must have {n} values, got {len(v)}")
        out = []
        for i, x in enumerate(v):
            try:
                out.append(item(x))
            except ValueError as e:
                raise ValueError(f"[{i}] {e}") from None
        return tuple(out)

    return check


def gain4() -> Check:
    return vec(4, num(0.0, lo_open=True))


def gain3(lo_open: bool = True) -> Check:
    return vec(3, num(0.0, lo_open=lo_open))


# --- the schema --------------------------------------------------------------
# section → key → checker. Tables of tables ("obstacles" …) are lists of rows.

SCHEMA: dict[str, dict[str, Check]] = {
    "mission": {
        "name": string(),
        "duration_s": num(0.0, 3600.0, lo_open=True),
        "physics_rate_hz": num(50.0, 20000.0),
        "seed": integer(0),
        "include": vec(None, string()),
    },
    "vehicle": {
        "m": num(0.0, lo_open=True),  # kg
        "l": num(0.0, lo_open=True),  # m, motor to centre
        "c": num(0.0, lo_open=True),  # m, yaw moment per newton
        "J": gain3(),  # kg·m², (Jx, Jy, Jz)
        "g": num(0.0, lo_open=True),  # m/s²
        "K": gain3(lo_open=False),  # N·s/m, drag
        "f_max": num(0.0, lo_open=True, allow_inf=True),  # N per motor; inf: unsaturated
        "motor_tau": num(0.0, 1.0),  # s
        "f_full": num(0.0, lo_open=True),  # N at full command when f_max = inf
        "thrust_curve_k": num(0.0, 1.0),
        "rotors": vec(4, lambda r: r),  # checked as rows below
    },
    "apf": {
        "k1": gain3(),
        "k2": gain3(),
        "k_rep": num(0.0, lo_open=True),
        "k_h": num(0.0, lo_open=True),
        "k_zeta": num(0.0, lo_open=True),
        "singular_floor": num(0.0, 1.0, lo_open=True, hi_open=True),
        "clearance_margin_m": num(0.0),
        "rc_margin_m": num(0.0),  # m, tracking margin on r_c in the planar field
        "top_guard_height_m": num(0.0),  # m over an obstacle's top the reference stops at (0: off)
        "top_guard_margin_m": num(0.0),  # m beyond r_c where the top guard acts
        "top_guard_brake_mps2": num(0.0, lo_open=True),  # the guard's braking deceleration
        "v_down_max_mps": num(0.0, lo_open=True, allow_inf=True),  # reference descent limit
        "v_xy_max_mps": num(0.0, lo_open=True, allow_inf=True),  # reference horizontal speed limit
        "approach_brake_mps2": num(0.0, lo_open=True, allow_inf=True),  # closing-speed braking (inf: off)
        "approach_vehicle_gain": num(0.0),  # 1/s, the braking taken at the vehicle too (0: off)
        "reference_tilt_max_deg": num(0.0, lo_open=True, allow_inf=True),  # reference tilt < position loop's
    },
    "reference": {
        "leash_m": num(0.0, lo_open=True),
        "lift_floor_frac": num(0.0, 1.0),
        "tilt_max_deg": num(0.0, 89.0, lo_open=True),
        "thrust_frac": num(0.0, 1.0, lo_open=True),
    },
    "position": {"K_P": gain3(), "K_D": gain3()},
    "ftc": {
        "a1": gain4(),
        "a2": gain4(),
        "k3": gain4(),
        "k4": gain4(),
        "gamma1": vec(4, num(0.0)),
        "gamma2": vec(4, num(0.0)),
        "rho_min": num(0.0, 1.0, lo_open=True, hi_open=True),
        "dbar_max": num(0.0),
        "sigma": num(0.0),
        "sat": string(("tanh", "sgn")),
        "eps": num(0.0, lo_open=True),
        "int_limit": gain4(),
        "cf_eta_wn": num(0.0, lo_open=True),
        "cf_omega_wn": num(0.0, lo_open=True),
        "cf_zeta": num(0.0, lo_open=True),
        "adapt_min_height_m": num(0.0),
        "lag_compensation": num(0.0, 1.0),
    },
    "rates": {"ftc_hz": num(10.0, 5000.0), "apf_hz": num(1.0, 5000.0)},
    "estimator": {
        "rho_source": string(RHO_SOURCES),
        "cutoff_hz": num(0.0, lo_open=True),
        "q": num(0.0, lo_open=True),
        "r_init": num(0.0, lo_open=True),
        "min_thrust_frac": num(0.0, 1.0),
        "fused_pull": num(0.0),
    },
    "heading": {"mode": string(("fixed", "target")), "psi_deg": num(-360.0, 360.0)},
    "target": {
        "start": vec(2, num()),
        "height": num(0.0, lo_open=True),
        "segments": vec(None, lambda r: r),
    },
    "noise": {
        "pos_m": num(0.0),
        "vel_mps": num(0.0),
        "att_rad": num(0.0),
        "gyro_radps": num(0.0),
        "pos_tau_s": num(0.0),
        "vel_tau_s": num(0.0),
        "att_tau_s": num(0.0),
        "gyro_tau_s": num(0.0),
    },
    # the raw sensors' errors in HIL_SENSOR / HIL_GPS (quadmodel.mission.Sensors)
    "sensors": {
        "enabled": boolean,
        "accel_noise_density": num(0.0, 1.0),  # m/s²/√Hz
        "accel_bias_mps2": num(0.0, 2.0),
        "accel_bias_walk": num(0.0, 0.1),  # m/s² per √s
        "accel_range_g": num(2.0, 64.0),
        "gyro_noise_density": num(0.0, 0.1),  # rad/s/√Hz
        "gyro_bias_radps": num(0.0, 0.5),
        "gyro_bias_walk": num(0.0, 0.01),  # rad/s per √s
        "gyro_range_dps": num(125.0, 8000.0),
        "imu_bits": integer_in(8, 32),
        "mag_noise_gauss": num(0.0, 0.5),
        "mag_bias_gauss": num(0.0, 0.5),
        "mag_resolution_gauss": num(0.0, 0.1),
        "baro_noise_m": num(0.0, 100.0),
        "baro_drift_m": num(0.0, 100.0),
        "baro_drift_tau_s": num(0.0, lo_open=True),
        "baro_resolution_pa": num(0.0, 100.0),
        "baro_temp_noise_c": num(0.0, 10.0),
        "baro_temp_resolution_c": num(0.0, 1.0),
        "gps_noise_m": num(0.0, 100.0),
        "gps_drift_m": num(0.0, 100.0),
        "gps_alt_noise_m": num(0.0, 100.0),
        "gps_alt_drift_m": num(0.0, 100.0),
        "gps_drift_tau_s": num(0.0, lo_open=True),
        "gps_vel_noise_mps": num(0.0, 10.0),
        "gps_vz_noise_mps": num(0.0, 10.0),
        "gps_satellites": integer_in(4, 60),
    },
    "criteria": {
        "no_collision": boolean,
        "min_clearance_m": num(0.0),
        "first_trap_time_s": vec(2, num(0.0)),
        "peak_height_m": vec(2, num(0.0)),
        "final_tracking_error_m": num(0.0, lo_open=True),
        "height_limits": vec(None, lambda r: r),
        "fault_window_max_z3_m": num(0.0, lo_open=True),
        "fault_window_max_z4": num(0.0, lo_open=True),
        "fault_window_limits": vec(None, lambda r: r),  # checked as rows below
        "no_crash": boolean,
        "min_surface_clearance_m": num(),
        "trap_escaped": boolean,
        "fault_estimate_tol": num(0.0, lo_open=True),
        "fault_estimate_within_s": num(0.0, lo_open=True),
    },
    "start": {"position": vec(3, num())},
}

ROWS: dict[str, dict[str, Check]] = {
    "obstacles": {
        "x": num(),
        "y": num(),
        "height": num(0.0, lo_open=True),
        "r_p": num(0.0, lo_open=True),
        "r_c": num(0.0, lo_open=True),
    },
    "faults": {"start_s": num(0.0), "end_s": num(0.0, allow_inf=True), "rho": vec(4, num(0.0, 1.0))},
    "disturbances": {
        "kind": string(("paper", "force", "torque")),
        "start_s": num(0.0),
        "end_s": num(0.0, allow_inf=True),
        "amplitude": vec(None, num()),
        "omega_rad_s": num(0.0),
        "phase_rad": num(),
        "bias": vec(None, num()),
    },
    "vehicle.rotors": {"x_frd": num(), "y_frd": num(), "spin": string(("ccw", "cw"))},
    "target.segments": {"until_s": num(0.0, lo_open=True, allow_inf=True), "velocity": vec(2, num())},
    "criteria.height_limits": {"obstacle": integer(1), "max_m": num(0.0, lo_open=True)},
    "criteria.fault_window_limits": {
        "window": integer(1),
        "max_z3_m": num(0.0, lo_open=True),
        "max_z4": num(0.0, lo_open=True),
    },
}

REQUIRED_ROW_KEYS = {
    "obstacles": ("x", "y", "height", "r_p", "r_c"),
    "faults": ("start_s", "end_s", "rho"),
    "disturbances": ("kind", "start_s", "end_s", "amplitude"),
    "vehicle.rotors": ("x_frd", "y_frd", "spin"),
    "target.segments": ("velocity",),
    "criteria.height_limits": ("obstacle", "max_m"),
    "criteria.fault_window_limits": ("window",),
}


@dataclass
class _Doc:
    data: dict[str, Any]
    origin: dict[str, str]  # "section" or "section.key" → file that set it

    def where(self, key: str) -> str:
        """The file that set `key` (or the nearest table above it; row indices ignored)."""
        key = re.sub(r"\[\d+\]", "", key)
        while key:
            if key in self.origin:
                return self.origin[key]
            key = key.rpartition(".")[0]
        return self.origin[""]


def _read_toml(path: Path, shown: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{shown}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{shown}: is a directory, not a TOML file") from None
    except PermissionError:
        raise ConfigError(f"{shown}: permission denied") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{shown}: not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{shown}: not valid TOML: not UTF-8 text") from None


def _load_merged(path: Path, shown: str, depth: int = 0) -> _Doc:
    if depth > 8:
        raise ConfigError(f"{shown}: mission.include: includes nest deeper than 8 (a cycle?)")
    raw = _read_toml(path, shown)
    doc = _Doc({}, {"": shown})
    inc = raw.get("mission", {}).get("include", []) if isinstance(raw.get("mission"), dict) else []
    if not isinstance(inc, list) or not all(isinstance(i, str) for i in inc):
        raise ConfigError(f"{shown}: mission.include: must be a list of file paths")
    for rel in inc:
        sub_path = (path.parent / rel).resolve()
        sub_shown = str(Path(shown).parent / rel)
        if not sub_path.is_file():
            raise ConfigError(f"{shown}: mission.include: {sub_shown}: file not found")
        sub = _load_merged(sub_path, sub_shown, depth + 1)
        for sec, val in sub.data.items():
            if isinstance(val, dict) and isinstance(doc.data.get(sec), dict):
                doc.data[sec].update(val)
            else:
                doc.data[sec] = val
        doc.origin.update({k: v for k, v in sub.origin.items() if k})
    for sec, val in raw.items():
        if isinstance(val, dict) and isinstance(doc.data.get(sec), dict):
            doc.data[sec] = {**doc.data[sec], **val}
            for k in val:
                doc.origin[f"{sec}.{k}"] = shown
        else:
            doc.data[sec] = val
            doc.origin[sec] = shown
    return doc


def _check_rows(doc: _Doc, name: str, rows: Any) -> list[dict[str, Any]]:
    where = doc.where(name)
    if not isinstance(rows, list):
        raise ConfigError(f"{where}: {name}: must be an array of tables ([[{name}]]), got {type(rows).__name__}")
    out = []
    spec = ROWS[name]
    for i, row in enumerate(rows):
        key0 = f"{name}[{i}]"
        if not isinstance(row, dict):
            raise ConfigError(f"{where}: {key0}: must be a table, got {type(row).__name__}")
        for k in row:
            if k not in spec:
                raise ConfigError(f"{where}: {key0}.{k}: unknown key (known: {', '.join(spec)})")
        for k in REQUIRED_ROW_KEYS[name]:
            if k not in row:
                raise ConfigError(f"{where}: {key0}.{k}: missing")
        conv = {}
        for k, v in row.items():
            try:
                conv[k] = spec[k](v)
            except ValueError as e:
                raise ConfigError(f"{where}: {key0}.{k}: {e}") from None
        out.append(conv)
    return out


def validate(doc: _Doc) -> dict[str, Any]:
    """Check every key; returns {section: {key: converted value}} and row lists."""
    out: dict[str, Any] = {}
    for sec, val in doc.data.items():
        if sec in ROWS:
            out[sec] = _check_rows(doc, sec, val)
            continue
        if sec not in SCHEMA:
            known = ", ".join(list(SCHEMA) + list(ROWS))
            raise ConfigError(f"{doc.where(sec)}: {sec}: unknown section (known: {known})")
        if not isinstance(val, dict):
            raise ConfigError(f"{doc.where(sec)}: {sec}: must be a table ([{sec}]), got {type(val).__name__}")
        spec = SCHEMA[sec]
        conv: dict[str, Any] = {}
        for k, v in val.items():
            key = f"{sec}.{k}"
            if k not in spec:
                raise ConfigError(f"{doc.where(key)}: {key}: unknown key (known: {', '.join(spec)})")
            if key in ROWS:
                conv[k] = _check_rows(doc, key, v)
                continue
            try:
                conv[k] = spec[k](v)
            except ValueError as e:
                raise ConfigError(f"{doc.where(key)}: {key}: {e}") from None
        out[sec] = conv
    return out


# --- building the mission ------------------------------------------------------


# sections whose keys are one dataclass's fields, one to one (absent keys: its defaults)
_PLAIN_SECTIONS: dict[str, type] = {
    "apf": APFGains,
    "position": PositionGains,
    "ftc": FTCGains,
    "noise": NoiseModel,
    "sensors": Sensors,
}

# [vehicle] key → default, for the VehicleParams fields it names one to one
_VEHICLE_DEFAULTS: dict[str, Any] = {
    "m": 0.55,
    "c": 1.1905e-2,
    "g": 9.81,
    "K": (0.01, 0.01, 0.01),
    "f_max": math.inf,
    "motor_tau": 0.0,
    "f_full": math.nan,
    "thrust_curve_k": 0.0,
}

Err = Callable[[str, str], ConfigError]


def _vehicle(v: dict[str, Any], err: Err) -> VehicleParams:
    """[vehicle] → VehicleParams; the rotor table must give an invertible effectiveness matrix."""
    J = v.get("J", (1.9e-3, 1.9e-3, 2.4e-3))
    l_arm = v.get("l", 0.11)
    if "rotors" in v and len(v["rotors"]) != 4:
        raise err("vehicle.rotors", f"a quadrotor needs exactly 4 rotors, got {len(v['rotors'])}")
    rotors = (
        tuple(Rotor(r["x_frd"], r["y_frd"], r["spin"]) for r in v["rotors"]) if "rotors" in v else px4_quad_x(l_arm)
    )
    simple = {k: v.get(k, d) for k, d in _VEHICLE_DEFAULTS.items()}
    vp = VehicleParams(l=l_arm, Jx=J[0], Jy=J[1], Jz=J[2], rotors=rotors, **simple)
    try:
        invert4(effectiveness_matrix(vp))
    except ValueError:
        raise err("vehicle.rotors", "rotor geometry gives a singular effectiveness matrix") from None
    return vp


def _obstacle(i: int, o: dict[str, Any], err: Err) -> Obstacle:
    if not o["r_c"] < o["r_p"]:
        raise err(
            f"obstacles[{i}].r_c",
            f"collision radius r_c ({o['r_c']:g}) must be less than safety radius r_p ({o['r_p']:g})",
        )
    return Obstacle(o["x"], o["y"], o["height"], o["r_p"], o["r_c"])


def _fault(i: int, f: dict[str, Any], err: Err) -> FaultWindow:
    if not f["end_s"] > f["start_s"]:
        raise err(f"faults[{i}].end_s", f"must be after start_s ({f['start_s']:g}), got {f['end_s']:g}")
    return FaultWindow(f["start_s"], f["end_s"], f["rho"])


def _disturbance(i: int, d: dict[str, Any], err: Err) -> DisturbanceWindow:
    n = 4 if d["kind"] == "paper" else 3
    if len(d["amplitude"]) != n:
        raise err(f"disturbances[{i}].amplitude", f"kind {d['kind']!r} needs {n} values, got {len(d['amplitude'])}")
    if d.get("bias") and len(d["bias"]) != n:
        raise err(f"disturbances[{i}].bias", f"kind {d['kind']!r} needs {n} values, got {len(d['bias'])}")
    if not d["end_s"] > d["start_s"]:
        raise err(f"disturbances[{i}].end_s", f"must be after start_s ({d['start_s']:g})")
    return DisturbanceWindow(
        d["kind"],
        d["start_s"],
        d["end_s"],
        d["amplitude"],
        d.get("omega_rad_s", 1.0),
        d.get("phase_rad", 0.0),
        d.get("bias", ()),
    )


def _rows(c: dict[str, Any], name: str, build: Callable[[int, dict[str, Any], Err], Any], err: Err) -> tuple[Any, ...]:
    """One object per row of [[name]], each checked by `build` in file order."""
    return tuple(build(i, row, err) for i, row in enumerate(c.get(name, [])))


def _target(t: dict[str, Any], err: Err) -> TargetPath:
    """[target]: segments' until_s must increase, and none may follow an endless one."""
    segs = []
    last = 0.0
    for i, s in enumerate(t.get("segments", [])):
        until = s.get("until_s", math.inf)
        if until <= last:
            raise err(
                f"target.segments[{i}].until_s", f"must increase along the path (previous {last:g}), got {until:g}"
            )
        if math.isinf(last):
            raise err(f"target.segments[{i}]", "follows a segment without until_s (which lasts forever)")
        segs.append(Segment(until, s["velocity"]))
        last = until
    return TargetPath(t.get("start", (0.0, 0.0)), t.get("height", 9.0), tuple(segs) or (Segment(math.inf, (0.0, 0.0)),))


def _limits(ref: dict[str, Any], vp: VehicleParams, err: Err) -> FeasibleForce:
    """[reference]'s force limits; with saturating motors, they must lift the vehicle."""
    limits = FeasibleForce(**{k: ref[k] for k in ("lift_floor_frac", "tilt_max_deg", "thrust_frac") if k in ref})
    if math.isfinite(vp.f_max):
        if 4.0 * vp.f_max <= vp.m * vp.g:
            raise err(
                "vehicle.f_max", f"4 motors of {vp.f_max:g} N cannot lift {vp.m:g} kg (need > {vp.m * vp.g / 4:.3g} N)"
            )
        if limits.thrust_frac * 4.0 * vp.f_max < limits.lift_floor_frac * vp.m * vp.g:
            raise err(
                "reference.thrust_frac", "thrust cap thrust_frac·4·f_max is below the lift floor lift_floor_frac·m·g"
            )
    return limits


def _rates(c: dict[str, Any], err: Err) -> tuple[float, float, float]:
    """(physics, FTC, APF) rates in Hz: each loop no faster than the one below it."""
    rates = c.get("rates", {})
    ftc_hz = rates.get("ftc_hz", 250.0)
    apf_hz = rates.get("apf_hz", 50.0)
    if apf_hz > ftc_hz:
        raise err("rates.apf_hz", f"must not exceed rates.ftc_hz ({ftc_hz:g}), got {apf_hz:g}")
    phys = c.get("mission", {}).get("physics_rate_hz", 1000.0)
    if phys < ftc_hz:
        raise err("mission.physics_rate_hz", f"must be at least rates.ftc_hz ({ftc_hz:g}), got {phys:g}")
    return phys, ftc_hz, apf_hz


def _controller(
    c: dict[str, Any], plain: dict[str, Any], limits: FeasibleForce, ftc_hz: float, apf_hz: float
) -> ControllerConfig:
    """The controller from the gain sections, the force limits and the loop rates."""
    h = c.get("heading", {})
    est = c.get("estimator", {})
    return ControllerConfig(
        apf=plain["apf"],
        position=plain["position"],
        ftc=plain["ftc"],
        limits=limits,
        leash_m=c.get("reference", {}).get("leash_m", 2.0),
        ftc_rate_hz=ftc_hz,
        apf_rate_hz=apf_hz,
        heading=h.get("mode", "fixed"),
        psi_d_rad=math.radians(h.get("psi_deg", 0.0)),
        rho_source=est.get("rho_source", DEFAULT_RHO_SOURCE),
        wrench=WrenchGains(**{k: v for k, v in est.items() if k != "rho_source"}),
    )


def _height_limits(cr: dict[str, Any], n_obs: int, err: Err) -> tuple[HeightLimit, ...]:
    hl = []
    for i, r in enumerate(cr.get("height_limits", [])):
        if r["obstacle"] > n_obs:
            raise err(f"criteria.height_limits[{i}].obstacle", f"no obstacle {r['obstacle']} (mission has {n_obs})")
        hl.append(HeightLimit(r["obstacle"], r["max_m"]))
    return tuple(hl)


def _window_limits(cr: dict[str, Any], n_win: int, err: Err) -> tuple[WindowLimit, ...]:
    """One row per existing fault window, each bounding z3, z4 or both."""
    wl: list[WindowLimit] = []
    for i, r in enumerate(cr.get("fault_window_limits", [])):
        key = f"criteria.fault_window_limits[{i}]"
        if r["window"] > n_win:
            raise err(f"{key}.window", f"no fault window {r['window']} (mission has {n_win})")
        if "max_z3_m" not in r and "max_z4" not in r:
            raise err(key, "needs max_z3_m, max_z4 or both")
        if any(w.window == r["window"] for w in wl):
            raise err(f"{key}.window", f"fault window {r['window']} already has a row")
        wl.append(WindowLimit(r["window"], r.get("max_z3_m"), r.get("max_z4")))
    return tuple(wl)


def _criteria(cr: dict[str, Any], n_obs: int, n_win: int, err: Err) -> Criteria:
    """[criteria] → Criteria: its keys are the dataclass's fields, the two row lists built here."""
    hl = _height_limits(cr, n_obs, err)
    wl = _window_limits(cr, n_win, err)
    for key in ("first_trap_time_s", "peak_height_m"):
        if key in cr and cr[key][0] > cr[key][1]:
            raise err(f"criteria.{key}", f"range must be [low, high], got {list(cr[key])}")
    simple = {k: v for k, v in cr.items() if k not in ("height_limits", "fault_window_limits")}
    return Criteria(height_limits=hl, fault_window_limits=wl, **simple)


def load_mission(path: str | Path) -> Mission:
    """Read, merge, validate and build a mission; raises ConfigError on any problem."""
    shown = str(path)
    doc = _load_merged(Path(path), shown)
    c = validate(doc)

    def err(key: str, reason: str) -> ConfigError:
        return ConfigError(f"{doc.where(key)}: {key}: {reason}")

    ms = c.get("mission", {})
    if "duration_s" not in ms:
        raise err("mission.duration_s", "missing")
    vp = _vehicle(c.get("vehicle", {}), err)
    obstacles = _rows(c, "obstacles", _obstacle, err)
    faults = _rows(c, "faults", _fault, err)
    dists = _rows(c, "disturbances", _disturbance, err)
    target = _target(c.get("target", {}), err)
    plain = {sec: cls(**c.get(sec, {})) for sec, cls in _PLAIN_SECTIONS.items()}
    limits = _limits(c.get("reference", {}), vp, err)
    phys, ftc_hz, apf_hz = _rates(c, err)
    return Mission(
        name=ms.get("name", Path(path).stem),
        source=shown,
        duration_s=ms["duration_s"],
        physics_rate_hz=phys,
        seed=ms.get("seed", 0),
        vehicle=vp,
        controller=_controller(c, plain, limits, ftc_hz, apf_hz),
        obstacles=obstacles,
        target=target,
        faults=FaultSchedule(faults),
        disturbances=DisturbanceSchedule(dists),
        noise=plain["noise"],
        criteria=_criteria(c.get("criteria", {}), len(obstacles), len(faults), err),
        start=c.get("start", {}).get("position", (0.0, 0.0, 0.0)),
        sensors=plain["sensors"],
    )
