"""One campaign row from one flown run: the one place that says what success is and how a
failure is classed. Pure numpy on the run's log; the local runner, the Dask runner, a batch
executor and `mission run --from-campaign` all call `campaign_row`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.mission.metrics import compute_metrics, inside_cylinder
from companion.modes.record import RunResult
from quadmodel.mission import Criteria

SUCCESS_FINAL_Z1_M = 0.5  # success: no collision and a final |z1| below this
CRITERIA = Criteria(no_collision=True, final_tracking_error_m=SUCCESS_FINAL_Z1_M)  # what a re-flight checks
TRAP_MERGE_S = 1.0  # trap flags this close together are one trap episode
RHO_TAIL = 0.25  # ρ̂ error: over the last quarter of each fault window
GROUND_M = 1.0  # a failed run that ends below this height came down
TOP_BAND_M = 1.0  # a collision this close below an obstacle's top while descending: from above
DESCENT_MPS = 0.5

# The log columns campaign_row reads (here and through compute_metrics): all a batch keeps.
LOG_COLUMNS_USED = ("t", "p", "v", "p_d", "p_target", "z4", "rho", "rho_hat", "rho_w", "rho_sd", "ctrl_saturated",
                    "plant_saturated", "trapped", "tick_s")  # fmt: skip

FAILURE_CLASSES = ("collision: trap", "collision: top", "collision: side", "ground", "stall", "final error")

# (column, type) in the order rows are written; None in a float column: not applicable
# (no fault, no obstacle below the vehicle); inf in a convergence column: never settled.
ROW_COLUMNS: tuple[tuple[str, type], ...] = (
    ("campaign", str),
    ("run", int),
    ("variant", str),
    ("seed", int),
    ("success", bool),
    ("failure", str),
    ("collisions", int),
    ("ref_in_obstacle", bool),
    ("min_surface_clearance_m", float),
    ("final_z1_m", float),
    ("peak_height_m", float),
    ("traps", int),
    ("trap_escapes", int),
    ("fault_motors", int),
    ("rho_min", float),
    ("rho_err", float),
    ("rho_conv_s", float),
    ("est_err", float),
    ("est_conv_s", float),
    ("saturation_s", float),
    ("wall_s", float),
    ("scenario", str),
)
COLUMNS = tuple(c for c, _ in ROW_COLUMNS)
TYPES = dict(ROW_COLUMNS)


def succeeded(m: dict[str, Any]) -> bool:
    """Campaign success from a run's metrics: finished, no collision, final |z1| < 0.5 m."""
    return bool(m["completed"]) and not m["collided"] and m["final_tracking_error_m"] < SUCCESS_FINAL_Z1_M


def trap_episodes(t: np.ndarray, trapped: np.ndarray, merge_s: float = TRAP_MERGE_S) -> list[tuple[float, Any]]:
    """(start, end) of each stretch with the trap flag up, stretches less than merge_s apart
    joined; end None when the run ends trapped."""
    out: list[list[Any]] = []
    on = np.flatnonzero(np.diff(np.concatenate(([0], trapped.astype(np.int8), [0]))))
    for a, b in zip(on[::2], on[1::2]):
        start = float(t[a])
        end = float(t[b]) if b < len(t) else None
        if out and out[-1][1] is not None and start - out[-1][1] < merge_s:
            out[-1][1] = end
        else:
            out.append([start, end])
    return [(a, b) for a, b in out]


def failure_class(m: dict[str, Any], r: RunResult) -> str:
    """'' for a success; else the first collision's kind (trap: while trapped or within a
    second of it; top: descending into the top metre of the cylinder; side: any other),
    ground (came down), stall (held at an obstacle or trapped at the end) or final error
    (in open space but not on the target)."""
    if succeeded(m):
        return ""
    if r.collisions:
        c = r.collisions[0]
        t = r.log["t"]
        ob = r.mission.obstacles[c.obstacle]
        k = min(int(np.searchsorted(t, c.t)), len(t) - 1)
        if (r.log["trapped"][(t >= c.t - 1.0) & (t <= c.t)] > 0.5).any():
            return "collision: trap"
        if r.log["v"][k, 2] < -DESCENT_MPS and c.position[2] > ob.z_o - TOP_BAND_M:
            return "collision: top"
        return "collision: side"
    p = r.log["p"][-1]
    if p[2] < GROUND_M:
        return "ground"
    if r.log["trapped"][-1] > 0.5:
        return "stall"
    for ob in r.mission.obstacles:
        if math.hypot(p[0] - ob.x, p[1] - ob.y) < ob.r_p and p[2] < ob.z_o + ob.r_c:
            return "stall"
    return "final error"


def reference_in_obstacle(r: RunResult) -> bool:
    """Whether the planner's reference p_d itself entered a collision cylinder (below its
    top): a planning failure rather than a tracking one."""
    pd = r.log["p_d"]
    return any(bool(inside_cylinder(pd, ob).any()) for ob in r.mission.obstacles)


def _tail_error(t: np.ndarray, rho: np.ndarray, est: np.ndarray, r: RunResult) -> float | None:
    """max |est − ρ| over motors and the last quarter of each fault window (None: no fault)."""
    t_end = float(t[-1])
    worst = None
    for w in r.mission.faults.windows:
        if w.start_s >= t_end:
            continue
        e = min(w.end_s, t_end)
        sel = (t >= w.start_s + (1.0 - RHO_TAIL) * (e - w.start_s)) & (t < w.end_s) & (t <= t_end)
        if sel.any():
            v = float(np.abs(est[sel] - rho[sel]).max())
            worst = v if worst is None else max(worst, v)
    return None if worst is None else round(worst, 6)


def _worst(times: list[float | None]) -> float | None:
    """The slowest settling time; inf when one never settled; None when there is none."""
    if not times:
        return None
    return math.inf if any(x is None for x in times) else round(max(times), 4)  # type: ignore[type-var]


def campaign_row(r: RunResult, *, campaign: str, run: int, seed: int, scenario: str,
                 m: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """The row for a flown run (`m`: its compute_metrics, when already at hand)."""
    m = compute_metrics(r) if m is None else m
    L, ms = r.log, r.mission
    t = L["t"]
    t_end = float(t[-1])
    eps = trap_episodes(t, L["trapped"] > 0.5)
    windows = [w for w in ms.faults.windows if w.start_s < t_end]
    onsets = {w.start_s for w in windows}
    motors = {i for w in windows for i in range(4) if w.rho[i] < 1.0}
    conv = [x for c in m["rho_convergence_time_s"] if c["onset_s"] < t_end for x in c["motors"]]
    est_conv = [c["settle_s"] for c in m["estimate_convergence"] if c["t_s"] in onsets]
    return {
        "campaign": campaign,
        "run": run,
        "variant": r.variant,
        "seed": seed,
        "success": succeeded(m),
        "failure": failure_class(m, r),
        "collisions": len(m["collisions"]),
        "ref_in_obstacle": reference_in_obstacle(r),
        "min_surface_clearance_m": m["min_surface_clearance_m"],
        "final_z1_m": m["final_tracking_error_m"],
        "peak_height_m": m["peak_height_m"],
        "traps": len(eps),
        "trap_escapes": sum(1 for _, e in eps if e is not None),
        "fault_motors": len(motors),
        "rho_min": min((min(w.rho) for w in windows), default=1.0),
        "rho_err": _tail_error(t, L["rho"], L["rho_hat"], r),
        "rho_conv_s": _worst(conv),
        "est_err": _tail_error(t, L["rho"], L["rho_w"], r),
        "est_conv_s": _worst(est_conv),
        "saturation_s": m["saturation_time_s"],
        "wall_s": round(r.wall_time_s, 4),
        "scenario": scenario,
    }


def parse_value(col: str, text: str) -> Any:
    """A CSV cell back to the row's type ('' is None)."""
    if text == "" and TYPES[col] is not str:
        return None
    typ = TYPES[col]
    if typ is bool:
        if text not in ("True", "False"):
            raise ValueError(f"{col}: expected True or False, got {text!r}")
        return text == "True"
    return typ(text)


def format_value(v: Any) -> str:
    """A row's value as a CSV cell: repr of floats (exact round trip), '' for None."""
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)
