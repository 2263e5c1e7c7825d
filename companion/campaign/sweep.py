"""Sweep files (TOML) and the seeded scenarios they describe.

A sweep names a base mission (vehicle, gains, noise model) and says what to randomize:
the target path, the obstacle field, the fault schedule, the disturbances, the duration.
Run k's scenario is drawn from numpy's SeedSequence(campaign seed, spawn_key=(k,)), so it
is the same whatever the number of workers, the order runs finish in, or how many runs
the campaign has; each aspect (noise seed, target, obstacles, faults, disturbances) has
its own child stream, so switching one table on or off leaves the others' draws alone.

A scenario is a plain JSON-able dict: with the base mission it rebuilds the run exactly
(`build_mission`), and it is what a campaign row stores.

Generator rules that keep success possible (the success test is no collision and a final
|z1| < 0.5 m):
- no obstacle's safety circle (r_p) comes within `clear_start_m` of the start position;
- none comes within `clear_end_m` of the target's path over the last `clear_end_s`
  seconds, so the target ends in open space with time to converge;
- collision cylinders of scattered obstacles keep at least `min_gap_m` between their
  surfaces (a trap pair has its own gap, drawn from `trap_pair_gap_m`);
- an obstacle that cannot be placed under these rules in 50 draws is left out (the
  scenario lists the obstacles actually placed).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from quadmodel.faults import DisturbanceSchedule, DisturbanceWindow, FaultSchedule, FaultWindow
from quadmodel.mission import VARIANTS, Criteria, Mission
from quadmodel.schema import ConfigError, _read_toml, integer, load_mission, num, string, vec
from quadmodel.target import Segment, TargetPath
from quadmodel.world import Obstacle

SCENARIO_VERSION = 1
PLACE_TRIES = 50  # draws per obstacle before it is left out

Range = tuple[float, float]


# --- checkers ----------------------------------------------------------------


def span(lo: float | None = None, hi: float | None = None, whole: bool = False):
    """A range [low, high] (or one number, meaning both); whole: integers."""
    item = integer() if whole else num()

    def check(v: Any) -> Range:
        vals = v if isinstance(v, list) else [v]
        if len(vals) != 2 and isinstance(v, list):
            raise ValueError(f"must be [low, high] or one number, got {v!r}")
        out = []
        for x in vals:
            x = item(x)
            if lo is not None and x < lo:
                raise ValueError(f"must be ≥ {lo:g}, got {x:g}")
            if hi is not None and x > hi:
                raise ValueError(f"must be ≤ {hi:g}, got {x:g}")
            out.append(x)
        a, b = (out[0], out[0]) if len(out) == 1 else (out[0], out[1])
        if a > b:
            raise ValueError(f"range must be [low, high], got {v!r}")
        return (a, b)

    return check


def prob(v: Any) -> float:
    return num(0.0, 1.0)(v)


TABLES: dict[str, dict[str, Any]] = {
    "campaign": {
        "name": string(),
        "base": string(),
        "runs": integer(1),
        "seed": integer(0),
        "variants": vec(None, string(VARIANTS)),
        "duration_s": span(0.5, 3600.0),
    },
    "target": {
        "segments": span(1, 20, whole=True),
        "speed_mps": span(0.0, 20.0),
        "heading_deg": span(-360.0, 360.0),
        "turn_deg": span(-180.0, 180.0),
        "height": span(0.5, 500.0),
    },
    "obstacles": {
        "count": span(0, 100, whole=True),
        "placement": string(("path", "box")),
        "along_s": span(0.0),
        "offset_m": span(),
        "x": span(),
        "y": span(),
        "height": span(0.1),
        "r_p": span(0.05),
        "r_c": span(0.01),
        "trap_pair_probability": prob,
        "trap_pair_at_s": span(0.0),
        "trap_pair_gap_m": span(0.0),
        "clear_start_m": num(0.0),
        "clear_end_s": num(0.0),
        "clear_end_m": num(0.0),
        "min_gap_m": num(0.0),
    },
    "faults": {
        "probability": prob,
        "windows": span(1, 10, whole=True),
        "motors": span(1, 4, whole=True),
        "rho": span(0.0, 1.0),
        "onset_s": span(0.0),
        "duration_s": span(0.0),
    },
    "disturbances": {
        "probability": prob,
        "kind": string(("paper", "force", "torque")),
        "amplitude": span(),
        "bias": span(),
        "omega_rad_s": span(0.0),
        "onset_s": span(0.0),
        "duration_s": span(0.0),
    },
}

REQUIRED = {
    "campaign": ("base", "runs", "seed", "variants"),
    "target": ("speed_mps", "heading_deg"),
    "obstacles": ("count", "height", "r_p", "r_c"),
    "faults": ("motors", "rho", "onset_s"),
    "disturbances": ("amplitude", "onset_s"),
}


# --- the sweep -----------------------------------------------------------------


@dataclass(frozen=True)
class Sweep:
    source: str  # the sweep file, as given
    name: str
    base_ref: str  # the base mission's path as rows record it (relative to the cwd when below it)
    base: Mission
    fingerprint: str  # of the built base mission: a re-flight checks it
    runs: int
    seed: int
    variants: tuple[str, ...]
    duration_s: Range
    target: dict[str, Any] | None
    obstacles: dict[str, Any] | None
    faults: dict[str, Any] | None
    disturbances: dict[str, Any] | None


def fingerprint(ms: Mission) -> str:
    """A short hash of everything in a built mission but its name and source file."""
    return hashlib.sha256(repr(replace(ms, name="", source="")).encode()).hexdigest()[:16]


def path_ref(p: Path) -> str:
    """The path relative to the current directory when it lies below it, else absolute."""
    p = p.resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


Err = Callable[[str, str], ConfigError]


def _check_tables(raw: dict[str, Any], err: Err) -> dict[str, dict[str, Any]]:
    """Every section and key known, every value checked and converted, the required keys there."""
    conv: dict[str, dict[str, Any]] = {}
    for sec, val in raw.items():
        if sec not in TABLES:
            raise err(sec, f"unknown section (known: {', '.join(TABLES)})")
        if not isinstance(val, dict):
            raise err(sec, f"must be a table ([{sec}]), got {type(val).__name__}")
        spec = TABLES[sec]
        out: dict[str, Any] = {}
        for k, v in val.items():
            if k not in spec:
                raise err(f"{sec}.{k}", f"unknown key (known: {', '.join(spec)})")
            try:
                out[k] = spec[k](v)
            except ValueError as e:
                raise err(f"{sec}.{k}", str(e)) from None
        for k in REQUIRED[sec]:
            if k not in out:
                raise err(f"{sec}.{k}", "missing")
        conv[sec] = out
    return conv


def _check_campaign(conv: dict[str, dict[str, Any]], err: Err) -> dict[str, Any]:
    """[campaign] present, its variants one or more and each named once."""
    if "campaign" not in conv:
        raise err("campaign", "missing (a sweep needs [campaign] with base, runs, seed and variants)")
    c = conv["campaign"]
    variants = c["variants"]
    if not variants:
        raise err("campaign.variants", "must name at least one variant")
    if len(set(variants)) != len(variants):
        raise err("campaign.variants", f"lists a variant twice: {list(variants)}")
    return c


def _complete_target(t: dict[str, Any], d_lo: float, err: Err) -> None:
    """A turn needs a second segment to turn into."""
    if "turn_deg" in t and t.get("segments", (1, 1))[1] < 2:
        raise err("target.turn_deg", "needs segments with a high end of at least 2")
    t.setdefault("segments", (1, 1))
    t.setdefault("turn_deg", (0.0, 0.0))


def _complete_obstacles(o: dict[str, Any], d_lo: float, err: Err) -> None:
    """The placement's own keys (and not the other's), times within the shortest run, defaults."""
    o.setdefault("placement", "path")
    own, other = ("along_s", "offset_m"), ("x", "y")
    if o["placement"] == "box":
        own, other = other, own
    for k in own:
        if k not in o:
            raise err(f"obstacles.{k}", f"missing (placement {o['placement']!r} needs {' and '.join(own)})")
    for k in other:
        if k in o:
            raise err(f"obstacles.{k}", f"not used by placement {o['placement']!r} (it uses {' and '.join(own)})")
    if o["placement"] == "path" and o["along_s"][1] > d_lo:
        raise err("obstacles.along_s", f"must end within the shortest duration ({d_lo:g} s)")
    if o["r_c"][0] >= o["r_p"][0]:
        raise err("obstacles.r_c", f"low end ({o['r_c'][0]:g}) must be below r_p's low end ({o['r_p'][0]:g})")
    o.setdefault("trap_pair_probability", 0.0)
    if o["trap_pair_probability"] > 0.0:
        if "trap_pair_at_s" not in o:
            raise err("obstacles.trap_pair_at_s", "missing (trap_pair_probability > 0 needs it)")
        if o["trap_pair_at_s"][1] > d_lo:
            raise err("obstacles.trap_pair_at_s", f"must end within the shortest duration ({d_lo:g} s)")
    o.setdefault("trap_pair_at_s", (0.0, 0.0))
    o.setdefault("trap_pair_gap_m", (0.0, 0.0))
    o.setdefault("clear_start_m", 0.5)
    o.setdefault("clear_end_s", 5.0)
    o.setdefault("clear_end_m", 0.5)
    o.setdefault("min_gap_m", 0.0)
    if o["clear_end_s"] > d_lo:
        raise err("obstacles.clear_end_s", f"must not exceed the shortest duration ({d_lo:g} s)")


def _complete_faults(f: dict[str, Any], d_lo: float, err: Err) -> None:
    """Every onset inside the shortest run; a fault lasts a positive time."""
    f.setdefault("probability", 1.0)
    f.setdefault("windows", (1, 1))
    if f["onset_s"][1] >= d_lo:
        raise err("faults.onset_s", f"must end before the shortest duration ({d_lo:g} s), got {f['onset_s'][1]:g}")
    if "duration_s" in f and f["duration_s"][0] <= 0.0:
        raise err("faults.duration_s", "must be positive")


def _complete_disturbances(ds: dict[str, Any], d_lo: float, err: Err) -> None:
    """Every onset inside the shortest run; a disturbance lasts a positive time."""
    ds.setdefault("probability", 1.0)
    ds.setdefault("kind", "paper")
    ds.setdefault("omega_rad_s", (1.0, 1.0))
    if ds["onset_s"][1] >= d_lo:
        raise err("disturbances.onset_s", f"must end before the shortest duration ({d_lo:g} s)")
    if "duration_s" in ds and ds["duration_s"][0] <= 0.0:
        raise err("disturbances.duration_s", "must be positive")


# the scenario sections, in the order they are checked: each against the shortest duration,
# its defaults filled in
_COMPLETE: tuple[tuple[str, Callable[[dict[str, Any], float, Err], None]], ...] = (
    ("target", _complete_target),
    ("obstacles", _complete_obstacles),
    ("faults", _complete_faults),
    ("disturbances", _complete_disturbances),
)


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file and load its base mission; ConfigError on any problem."""
    shown = str(path)
    raw = _read_toml(Path(path), shown)

    def err(key: str, reason: str) -> ConfigError:
        return ConfigError(f"{shown}: {key}: {reason}")

    conv = _check_tables(raw, err)
    c = _check_campaign(conv, err)
    base_path = Path(path).parent / c["base"]
    if not base_path.is_file():
        raise err("campaign.base", f"{base_path}: file not found")
    base = load_mission(base_path)  # its own ConfigError names its own file
    dur = c.get("duration_s", (base.duration_s, base.duration_s))
    for sec, complete in _COMPLETE:
        if conv.get(sec) is not None:
            complete(conv[sec], dur[0], err)
    return Sweep(
        source=shown,
        name=c.get("name", Path(path).stem),
        base_ref=path_ref(base_path),
        base=base,
        fingerprint=fingerprint(base),
        runs=c["runs"],
        seed=c["seed"],
        variants=tuple(c["variants"]),
        duration_s=dur,
        target=conv.get("target"),
        obstacles=conv.get("obstacles"),
        faults=conv.get("faults"),
        disturbances=conv.get("disturbances"),
    )


# --- drawing a scenario ----------------------------------------------------------


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _i(rng: np.random.Generator, r: Range) -> int:
    return int(rng.integers(int(r[0]), int(r[1]) + 1))


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd) + 0.0  # + 0.0: no "-0.0" in the JSON


def run_seed_sequence(campaign_seed: int, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(entropy=campaign_seed, spawn_key=(run,))


def draw_scenario(sw: Sweep, run: int) -> dict[str, Any]:
    """Run `run`'s scenario: a pure function of (sweep, run)."""
    s_noise, s_target, s_obst, s_fault, s_dist = run_seed_sequence(sw.seed, run).spawn(5)
    base = sw.base
    rng_t = np.random.default_rng(s_target)
    duration = _r(_u(rng_t, sw.duration_s), 3)
    target = _draw_target(sw.target, base.target, duration, rng_t)
    path = target_path(target)
    if sw.obstacles is None:
        obstacles = [[o.x, o.y, o.z_o, o.r_p, o.r_c] for o in base.obstacles]
    else:
        obstacles = _draw_obstacles(sw.obstacles, path, base.start, duration, np.random.default_rng(s_obst))
    if sw.faults is None:
        faults = [[w.start_s, _fin(w.end_s), list(w.rho)] for w in base.faults.windows]
    else:
        faults = _draw_faults(sw.faults, duration, np.random.default_rng(s_fault))
    if sw.disturbances is None:
        dists = [_dist_dict(w) for w in base.disturbances.windows]
    else:
        dists = _draw_disturbances(sw.disturbances, duration, np.random.default_rng(s_dist))
    return {
        "v": SCENARIO_VERSION,
        "campaign": sw.name,
        "campaign_seed": sw.seed,
        "run": run,
        "base": sw.base_ref,
        "base_fingerprint": sw.fingerprint,
        "seed": int(np.random.default_rng(s_noise).integers(0, 2**31 - 1)),
        "duration_s": duration,
        "target": target,
        "obstacles": obstacles,
        "faults": faults,
        "disturbances": dists,
    }


def _fin(x: float) -> float | None:
    return None if math.isinf(x) else x


def _dist_dict(w: DisturbanceWindow) -> dict[str, Any]:
    return {"kind": w.kind, "start_s": w.start_s, "end_s": _fin(w.end_s), "amplitude": list(w.amplitude),
            "omega_rad_s": w.omega_rad_s, "phase_rad": w.phase_rad, "bias": list(w.bias)}  # fmt: skip


def _draw_target(spec: dict[str, Any] | None, base: TargetPath, duration: float, rng) -> dict[str, Any]:
    if spec is None:
        segs = [[_fin(s.until_s), s.velocity[0], s.velocity[1]] for s in base.segments]
        return {"start": list(base.start), "height": base.height_m, "segments": segs}
    n = _i(rng, spec["segments"])
    cuts = sorted(_r(x, 3) for x in rng.uniform(0.0, duration, n - 1))
    heading = math.radians(_u(rng, spec["heading_deg"]))
    segs = []
    for j in range(n):
        if j:
            heading += math.radians(_u(rng, spec["turn_deg"]))
        speed = _u(rng, spec["speed_mps"])
        until = cuts[j] if j < n - 1 else None
        segs.append([until, _r(speed * math.cos(heading)), _r(speed * math.sin(heading))])
    height = _r(_u(rng, spec["height"]), 3) if "height" in spec else base.height_m
    return {"start": list(base.start), "height": height, "segments": segs}


def target_path(t: dict[str, Any]) -> TargetPath:
    segs = tuple(Segment(math.inf if u is None else u, (vx, vy)) for u, vx, vy in t["segments"])
    return TargetPath(tuple(t["start"]), t["height"], segs)


def _path_points(path: TargetPath, t0: float, t1: float) -> list[tuple[float, float]]:
    """The target's (x, y) polyline over [t0, t1] (vertices where its segments change)."""
    ts = [t0] + [s.until_s for s in path.segments if t0 < s.until_s < t1] + [t1]
    return [path.at(t).p[:2] for t in ts]


def _dist_to_polyline(x: float, y: float, pts: list[tuple[float, float]]) -> float:
    best = math.hypot(x - pts[0][0], y - pts[0][1])
    for (ax, ay), (bx, by) in zip(pts, pts[1:]):
        dx, dy = bx - ax, by - ay
        L2 = dx * dx + dy * dy
        s = 0.0 if L2 == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / L2))
        best = min(best, math.hypot(x - ax - s * dx, y - ay - s * dy))
    return best


def _frame(path: TargetPath, t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The target's position at t and the unit normal to its direction of travel."""
    st = path.at(t)
    vx, vy = st.v[0], st.v[1]
    sp = math.hypot(vx, vy)
    ux, uy = (vx / sp, vy / sp) if sp > 1e-9 else (0.0, 1.0)
    return (st.p[0], st.p[1]), (-uy, ux)


def _draw_obstacles(spec: dict[str, Any], path: TargetPath, start, duration: float, rng) -> list[list[float]]:
    end_pts = _path_points(path, max(0.0, duration - spec["clear_end_s"]), duration)

    def allowed(x: float, y: float, r_p: float) -> bool:
        if math.hypot(x - start[0], y - start[1]) < r_p + spec["clear_start_m"]:
            return False
        return _dist_to_polyline(x, y, end_pts) >= r_p + spec["clear_end_m"]

    def shape() -> tuple[float, float, float]:
        h = _r(_u(rng, spec["height"]), 3)
        r_p = _r(_u(rng, spec["r_p"]), 3)
        hi = min(spec["r_c"][1], 0.95 * r_p)
        r_c = _r(_u(rng, (spec["r_c"][0], max(hi, spec["r_c"][0]))), 3)
        return h, r_p, r_c

    out: list[list[float]] = []
    if rng.uniform() < spec["trap_pair_probability"]:
        for _ in range(PLACE_TRIES):
            (px, py), (nx, ny) = _frame(path, _u(rng, spec["trap_pair_at_s"]))
            h, r_p, r_c = shape()
            half = r_c + 0.5 * _u(rng, spec["trap_pair_gap_m"])
            pair = [[_r(px + sgn * half * nx, 3), _r(py + sgn * half * ny, 3), h, r_p, r_c] for sgn in (-1.0, 1.0)]
            if all(allowed(o[0], o[1], r_p) for o in pair):
                out.extend(pair)
                break
    for _ in range(_i(rng, spec["count"])):
        for _ in range(PLACE_TRIES):
            if spec["placement"] == "path":
                (px, py), (nx, ny) = _frame(path, _u(rng, spec["along_s"]))
                off = _u(rng, spec["offset_m"])
                x, y = px + off * nx, py + off * ny
            else:
                x, y = _u(rng, spec["x"]), _u(rng, spec["y"])
            x, y = _r(x, 3), _r(y, 3)
            h, r_p, r_c = shape()
            if not allowed(x, y, r_p):
                continue
            if any(math.hypot(x - o[0], y - o[1]) < r_c + o[4] + spec["min_gap_m"] for o in out):
                continue
            out.append([x, y, h, r_p, r_c])
            break
    return out


def _draw_faults(spec: dict[str, Any], duration: float, rng) -> list[list[Any]]:
    if rng.uniform() >= spec["probability"]:
        return []
    n = _i(rng, spec["windows"])
    onsets = sorted(_r(_u(rng, spec["onset_s"]), 3) for _ in range(n))
    out: list[list[Any]] = []
    for j, on in enumerate(onsets):
        k = _i(rng, spec["motors"])
        motors = sorted(int(m) for m in rng.choice(4, size=k, replace=False))
        rho = [1.0] * 4
        for m in motors:
            rho[m] = _r(_u(rng, spec["rho"]), 3)
        end = on + _u(rng, spec["duration_s"]) if "duration_s" in spec else math.inf
        if j + 1 < n:
            end = min(end, onsets[j + 1])
        if end <= on:
            continue  # two equal onsets: the later window wins anyway
        out.append([on, None if math.isinf(end) or end >= duration else _r(end, 3), rho])
    return out


def _draw_disturbances(spec: dict[str, Any], duration: float, rng) -> list[dict[str, Any]]:
    if rng.uniform() >= spec["probability"]:
        return []
    n = 4 if spec["kind"] == "paper" else 3
    on = _r(_u(rng, spec["onset_s"]), 3)
    end = on + _u(rng, spec["duration_s"]) if "duration_s" in spec else math.inf
    return [{
        "kind": spec["kind"],
        "start_s": on,
        "end_s": None if end >= duration else _r(end, 3),
        "amplitude": [_r(_u(rng, spec["amplitude"])) for _ in range(n)],
        "omega_rad_s": _r(_u(rng, spec["omega_rad_s"])),
        "phase_rad": _r(rng.uniform(0.0, 2.0 * math.pi)),
        "bias": [_r(_u(rng, spec["bias"])) for _ in range(n)] if "bias" in spec else [],
    }]  # fmt: skip


# --- the mission a scenario describes ---------------------------------------------


def build_mission(base: Mission, sc: dict[str, Any], criteria: Criteria) -> Mission:
    """The base mission with the scenario's world, target, faults, disturbances, duration
    and noise seed, judged by `criteria`. Pure: the same inputs give the same mission."""
    inf = math.inf
    return replace(
        base,
        name=f"{sc['campaign']}-run{sc['run']}",
        duration_s=float(sc["duration_s"]),
        seed=int(sc["seed"]),
        obstacles=tuple(Obstacle(*map(float, o)) for o in sc["obstacles"]),
        target=target_path(sc["target"]),
        faults=FaultSchedule(tuple(
            FaultWindow(float(a), inf if b is None else float(b), tuple(map(float, r)))  # type: ignore[arg-type]
            for a, b, r in sc["faults"]
        )),
        disturbances=DisturbanceSchedule(tuple(
            DisturbanceWindow(d["kind"], float(d["start_s"]), inf if d["end_s"] is None else float(d["end_s"]),
                              tuple(map(float, d["amplitude"])), float(d["omega_rad_s"]), float(d["phase_rad"]),
                              tuple(map(float, d["bias"])))
            for d in sc["disturbances"]
        )),
        criteria=criteria,
    )  # fmt: skip


def resolve_base(ref: str, near: Path | None = None) -> Path:
    """Where a row's base mission is now: as recorded (relative to the current directory
    or absolute), else relative to `near` (the rows file's folder)."""
    p = Path(ref)
    if p.is_file() or p.is_absolute() or near is None:
        return p
    alt = Path(near) / ref
    return alt if alt.is_file() else p



def _toml(v: Any) -> str:
    """A TOML value; None (an open end in a scenario) is inf."""
    if v is None:
        return "inf"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml(x) for x in v) + "]"


def scenario_toml(sc: dict[str, Any], base_path: Path) -> str:
    """A mission file for the scenario: it includes the base mission and replaces its world,
    target, faults and disturbances (for `sim-bridge serve`, which reads a file). The base's
    criteria merge in; height limits and fault-window limits, which name obstacles and fault
    windows by number, are dropped."""
    t = sc["target"]
    segs = ", ".join(f"{{ until_s = {_toml(u)}, velocity = {_toml([vx, vy])} }}" for u, vx, vy in t["segments"])
    out = [f"# campaign {sc['campaign']}, run {sc['run']} (written by `mission run --from-campaign`)"]
    out += [f"{k} = []" for k in ("obstacles", "faults", "disturbances") if not sc[k]]
    out += ["[mission]", f"name = {_toml(sc['campaign'] + '-run' + str(sc['run']))}",
            f"duration_s = {_toml(float(sc['duration_s']))}", f"seed = {int(sc['seed'])}",
            f"include = [{_toml(str(Path(base_path).resolve()))}]", "",
            "[target]", f"start = {_toml(t['start'])}", f"height = {_toml(float(t['height']))}",
            f"segments = [{segs}]", "",
            "[criteria]", "height_limits = []", "fault_window_limits = []", ""]  # fmt: skip
    for x, y, h, r_p, r_c in sc["obstacles"]:
        out += ["[[obstacles]]", f"x = {_toml(x)}", f"y = {_toml(y)}", f"height = {_toml(h)}", f"r_p = {_toml(r_p)}",
                f"r_c = {_toml(r_c)}", ""]  # fmt: skip
    for a, b, rho in sc["faults"]:
        out += ["[[faults]]", f"start_s = {_toml(a)}", f"end_s = {_toml(b)}", f"rho = {_toml(rho)}", ""]
    for d in sc["disturbances"]:
        out += ["[[disturbances]]", f"kind = {_toml(d['kind'])}", f"start_s = {_toml(d['start_s'])}",
                f"end_s = {_toml(d['end_s'])}", f"amplitude = {_toml(d['amplitude'])}",
                f"omega_rad_s = {_toml(d['omega_rad_s'])}", f"phase_rad = {_toml(d['phase_rad'])}",
                f"bias = {_toml(d['bias'])}", ""]  # fmt: skip
    return "\n".join(out)
