"""SPEC §9 metrics of a run, and the mission's pass/fail verdict. Pure numpy on the log.

Conventions: |z3| and |z4| are Euclidean norms of the error vectors; horizontal
clearance is the distance from the vehicle to an obstacle's axis while below its
top (a collision is a clearance under r_c), and `min_surface_clearance_m`
subtracts r_c.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.modes.record import RunResult
from quadmodel.dynamics import SOFT_TOUCHDOWN_MPS

CONVERGE_TOL = 0.05  # ρ̂ within this of ρ counts as converged


# Clearance geometry (SPEC §9), the one statement metrics, replay and the campaign outcome use:
# a cylinder (x, y, r_c, top z_o) counts only below its top.


def axis_distance(p: np.ndarray, ob) -> np.ndarray:
    """Horizontal distance of each position (N, 3) from the obstacle's axis."""
    return np.hypot(p[:, 0] - ob.x, p[:, 1] - ob.y)


def axis_clearance(p: np.ndarray, ob) -> np.ndarray:
    """The axis distance below the obstacle's top, inf above it."""
    return np.where(p[:, 2] < ob.z_o, axis_distance(p, ob), np.inf)


def surface_clearance(p: np.ndarray, ob) -> np.ndarray:
    """Distance to the cylinder's surface (axis clearance − r_c; negative inside, inf above the top)."""
    return axis_clearance(p, ob) - ob.r_c


def inside_cylinder(p: np.ndarray, ob) -> np.ndarray:
    """Where the position is inside the collision cylinder (within r_c, below the top)."""
    return axis_clearance(p, ob) < ob.r_c


def min_clearance_per_obstacle(p: np.ndarray, obstacles) -> list[float | None]:
    """Each obstacle's least axis clearance over the path (None: never below its top)."""
    out: list[float | None] = []
    for ob in obstacles:
        below = p[:, 2] < ob.z_o
        out.append(float(axis_distance(p, ob)[below].min()) if below.any() else None)
    return out


def _opt(x: float | None, nd: int = 6) -> float | None:
    return None if x is None else round(float(x), nd)


def estimate_convergence(t, rho, rho_w, ms) -> list[dict[str, Any]]:
    """For each change of the true ρ (a fault's onset or its end): how long until every
    motor's published estimate is within CONVERGE_TOL of the new ρ and stays there until
    the next change (None: it never settles)."""
    changes = sorted({w.start_s for w in ms.faults.windows} | {w.end_s for w in ms.faults.windows})
    changes = [c for c in changes if c < t[-1]]
    out = []
    for j, c in enumerate(changes):
        end = changes[j + 1] if j + 1 < len(changes) else t[-1] + 1.0
        seg = (t >= c) & (t < end)
        if not seg.any():
            continue
        err = np.abs(rho_w[seg] - rho[seg]).max(axis=1)
        bad = np.where(err > CONVERGE_TOL)[0]
        tt = t[seg]
        if len(bad) == 0:
            settle = 0.0
        elif bad[-1] == len(tt) - 1:
            settle = None
        else:
            settle = float(tt[bad[-1] + 1] - c)
        out.append({"t_s": c, "rho": [round(float(x), 4) for x in rho[seg][0]],
                    "settle_s": None if settle is None else round(settle, 4)})  # fmt: skip
    return out


def compute_metrics(r: RunResult) -> dict[str, Any]:
    """SPEC §9 metrics of a run: a JSON-ready dict, its keys in the report's order."""
    L, ms = r.log, r.mission
    t = L["t"]
    p = L["p"]
    z1 = np.linalg.norm(p - L["p_target"], axis=1)
    z3 = np.linalg.norm(p - L["p_d"], axis=1)
    z4 = np.linalg.norm(L["z4"], axis=1)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0

    clearance = _clearance_metrics(p, ms.obstacles)
    tracking = _trap_metrics(t, p, z1, L["trapped"])
    est = estimate_convergence(t, L["rho"], L["rho_w"], ms)
    fault_events = [(float(te), text) for te, text in r.events if text.startswith("motor ")]
    rho, rho_hat = L["rho"], L["rho_hat"]
    windows, conv = _fault_window_metrics(t, z3, z4, rho, rho_hat, ms)

    ticks = L["tick_s"]
    ctrl_period = dt
    m: dict[str, Any] = {
        "mission": ms.name,
        "variant": r.variant,
        "completed": r.completed,
        "collided": bool(r.collisions),
        "collisions": [
            {"t_s": round(c.t, 4), "obstacle": c.obstacle + 1, "position_m": [round(x, 4) for x in c.position]}
            for c in r.collisions
        ],
        "ground_impacts": [{"t_s": round(a, 4), "speed_mps": round(b, 4)} for a, b in r.ground_impacts],
        **clearance,
        **tracking,
        "fault_windows": windows,
        "rho_true_final": [round(float(x), 6) for x in rho[-1]],
        "rho_hat_final": [round(float(x), 6) for x in rho_hat[-1]],
        "estimate_final": [round(float(x), 6) for x in L["rho_w"][-1]],
        "estimate_sd_final": [round(float(x), 6) for x in L["rho_sd"][-1]],
        "estimate_convergence": est,
        "fault_events": fault_events,
        "rho_error_rms": [round(float(x), 6) for x in np.sqrt(np.mean((rho_hat - rho) ** 2, axis=0))],
        "rho_convergence_time_s": conv,
        "saturation_time_s": round(float(np.sum(np.maximum(L["ctrl_saturated"], L["plant_saturated"])) * dt), 4),
        "reanchors": r.reanchors,
        "tick_mean_us": round(float(ticks.mean() * 1e6), 3),
        "tick_max_us": round(float(ticks.max() * 1e6), 3),
        "missed_deadlines": int(np.sum(ticks > ctrl_period)),
        "link": r.link,
        "sim_time_s": round(float(t[-1]), 6),
        "wall_time_s": round(r.wall_time_s, 4),
        "real_time_factor": round(float(t[-1]) / r.wall_time_s, 2) if r.wall_time_s > 0 else None,
        "events": [{"t_s": round(a, 4), "event": b} for a, b in r.events],
    }
    _report_batch_timing(m, r, float(t[-1]))
    return m


def _clearance_metrics(p: np.ndarray, obstacles) -> dict[str, Any]:
    """The clearance keys of the metrics: least clearance overall, per obstacle, to the surface, height near each."""
    clear = min_clearance_per_obstacle(p, obstacles)
    height_near = []
    for ob in obstacles:
        near = axis_distance(p, ob) < ob.r_p
        height_near.append(float(p[near, 2].max()) if near.any() else None)
    finite_clear = [c for c in clear if c is not None]
    min_clear = min(finite_clear) if finite_clear else None
    surf = [c - ob.r_c for c, ob in zip(clear, obstacles) if c is not None]
    return {
        "min_clearance_m": _opt(min_clear),
        "min_clearance_per_obstacle_m": [_opt(c) for c in clear],
        "min_surface_clearance_m": _opt(min(surf)) if surf else None,
        "max_height_within_rp_m": [_opt(h) for h in height_near],
    }


def _trap_metrics(t: np.ndarray, p: np.ndarray, z1: np.ndarray, trapped_flag: np.ndarray) -> dict[str, Any]:
    """The trap and tracking keys: first trap, peak height, rejoin after the last trap, tracking error."""
    trapped = trapped_flag > 0.5
    first_trap = float(t[trapped.argmax()]) if trapped.any() else None
    # rejoined: first time after the last trap that |z1| < 0.5 m
    after = np.ones_like(trapped) if not trapped.any() else (t > t[np.where(trapped)[0][-1]])
    rej = np.where(after & (z1 < 0.5))[0]
    rejoin_t = float(t[rej[0]]) if len(rej) else None
    rms_after = float(np.sqrt(np.mean(z1[rej[0] :] ** 2))) if len(rej) else None
    return {
        "first_trap_time_s": _opt(first_trap, 4),
        "peak_height_m": _opt(float(p[:, 2].max())),
        "rejoin_time_s": _opt(rejoin_t, 4),
        "final_tracking_error_m": _opt(float(z1[-1]), 9),
        "rms_tracking_error_after_rejoin_m": _opt(rms_after, 9),
    }


def _fault_window_metrics(
    t: np.ndarray, z3: np.ndarray, z4: np.ndarray, rho: np.ndarray, rho_hat: np.ndarray, ms
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per fault window: the |z3|/|z4| peaks and RMS inside it, and each motor's ρ̂ convergence time."""
    windows = []
    conv: list[dict[str, Any]] = []
    for w in ms.faults.windows:
        inside = (t >= w.start_s) & (t <= w.end_s)
        windows.append(
            {
                "start_s": w.start_s,
                "end_s": w.end_s,
                "max_z3_m": _opt(z3[inside].max() if inside.any() else None, 9),
                "max_z4": _opt(z4[inside].max() if inside.any() else None, 9),
                "rms_z3_m": _opt(np.sqrt(np.mean(z3[inside] ** 2)) if inside.any() else None, 9),
                "rms_z4": _opt(np.sqrt(np.mean(z4[inside] ** 2)) if inside.any() else None, 9),
            }
        )
        during = (t >= w.start_s) & (t < w.end_s)  # the fault itself, not the sample after it clears
        conv.append({"onset_s": w.start_s, "motors": _motor_convergence(t, rho, rho_hat, during, w.start_s)})
    return windows, conv


def _motor_convergence(
    t: np.ndarray, rho: np.ndarray, rho_hat: np.ndarray, during: np.ndarray, start_s: float
) -> list[float | None]:
    """Each motor's time from the onset until ρ̂ stays within CONVERGE_TOL of ρ (None: never, or no samples)."""
    per_motor: list[float | None] = []
    for i in range(4):
        err = np.abs(rho_hat[during, i] - rho[during, i])
        tt = t[during]
        bad = np.where(err > CONVERGE_TOL)[0]
        if len(tt) == 0:
            per_motor.append(None)
        elif len(bad) == 0:
            per_motor.append(0.0)
        elif bad[-1] == len(tt) - 1:
            per_motor.append(None)  # still outside the band at the window's end
        else:
            per_motor.append(round(float(tt[bad[-1] + 1] - start_s), 4))
    return per_motor


def _report_batch_timing(m: dict[str, Any], r: RunResult, t_end: float) -> None:
    """Flown in a batch: move the batch's shared tick and wall clock under "batch", not as this scenario's."""
    L = r.log
    n_batch = L.extra.get("batch_scenarios")
    if n_batch is not None:
        # flown in a batch: the tick and the wall clock were the batch's, not this scenario's
        # (RunResult.wall_time_s is the batch's shared out); reported as such, not as its own
        wall_b = float(L.extra["batch_wall_s"])
        m["batch"] = {
            "scenarios": int(n_batch),
            "tick_mean_us": m["tick_mean_us"], "tick_max_us": m["tick_max_us"],
            "missed_deadlines": m["missed_deadlines"], "wall_time_s": round(wall_b, 4),
            "real_time_factor": round(t_end / wall_b, 2) if wall_b > 0 else None,
            "wall_per_scenario_s": round(r.wall_time_s, 4),
        }  # fmt: skip
        for key in ("tick_mean_us", "tick_max_us", "missed_deadlines", "wall_time_s", "real_time_factor"):
            m[key] = None


def evaluate(m: dict[str, Any], r: RunResult) -> list[tuple[str, bool, str]]:
    """The mission's own criteria: (name, passed, detail) for each check it asks for."""
    c = r.mission.criteria
    out: list[tuple[str, bool, str]] = []

    def add(name: str, ok: bool, detail: str) -> None:
        out.append((name, bool(ok), detail))

    add("completed", m["completed"], "run finished" if m["completed"] else "run was interrupted")
    if c.no_collision:
        add("no collision", not m["collided"], f"{len(m['collisions'])} collision(s)")
    if c.min_clearance_m is not None:
        v = m["min_clearance_m"]
        add(f"min clearance > {c.min_clearance_m:g} m", v is not None and v > c.min_clearance_m, f"{v}")
    if c.min_surface_clearance_m is not None:
        v = m["min_surface_clearance_m"]
        add(f"min surface clearance ≥ {c.min_surface_clearance_m:g} m", v is not None and
            v >= c.min_surface_clearance_m, f"{v}")  # fmt: skip
    if c.no_crash:
        hard = [g for g in m["ground_impacts"] if g["speed_mps"] > SOFT_TOUCHDOWN_MPS]
        worst = max((g["speed_mps"] for g in m["ground_impacts"]), default=0.0)
        add(f"no touchdown over {SOFT_TOUCHDOWN_MPS:g} m/s", not hard,
            f"{len(hard)} hard, fastest {worst:.3g} m/s" + (f" at {hard[0]['t_s']:g} s" if hard else ""))
    if c.first_trap_time_s is not None:
        v = m["first_trap_time_s"]
        lo, hi = c.first_trap_time_s
        add(f"first trap in [{lo:g}, {hi:g}] s", v is not None and lo <= v <= hi, f"{v}")
    if c.trap_escaped:
        ok = m["first_trap_time_s"] is not None and m["rejoin_time_s"] is not None
        add("trap detected and escaped", ok, f"trap at {m['first_trap_time_s']} s, rejoined at {m['rejoin_time_s']} s")
    if c.peak_height_m is not None:
        v = m["peak_height_m"]
        lo, hi = c.peak_height_m
        add(f"peak height in [{lo:g}, {hi:g}] m", lo <= v <= hi, f"{v}")
    if c.final_tracking_error_m is not None:
        v = m["final_tracking_error_m"]
        add(f"final |z1| < {c.final_tracking_error_m:g} m", v < c.final_tracking_error_m, f"{v:.3g}")
    for h in c.height_limits:
        v = m["max_height_within_rp_m"][h.obstacle - 1]
        add(f"height < {h.max_m:g} m near obstacle {h.obstacle}", v is None or v < h.max_m, f"{v}")
    for w in m["fault_windows"]:
        tag = f"[{w['start_s']:g}, {w['end_s']:g}] s"
        if c.fault_window_max_z3_m is not None:
            add(
                f"max |z3| ≤ {c.fault_window_max_z3_m:g} m in {tag}",
                w["max_z3_m"] is not None and w["max_z3_m"] <= c.fault_window_max_z3_m,
                f"{w['max_z3_m']:.3g}",
            )
        if c.fault_window_max_z4 is not None:
            add(
                f"max |z4| ≤ {c.fault_window_max_z4:g} in {tag}",
                w["max_z4"] is not None and w["max_z4"] <= c.fault_window_max_z4,
                f"{w['max_z4']:.3g}",
            )
    if c.fault_estimate_tol is not None:
        out.extend(_estimate_checks(m, r, c.fault_estimate_tol, c.fault_estimate_within_s))
    for lim in c.fault_window_limits:
        w = m["fault_windows"][lim.window - 1]
        tag = f"[{w['start_s']:g}, {w['end_s']:g}] s"
        for key, bound, label in ((w["max_z3_m"], lim.max_z3_m, "|z3|"), (w["max_z4"], lim.max_z4, "|z4|")):
            if bound is not None:
                unit = " m" if label == "|z3|" else ""
                add(f"max {label} ≤ {bound:g}{unit} in {tag}", key is not None and key <= bound,
                    "—" if key is None else f"{key:.3g}")  # fmt: skip
    return out


def _estimate_checks(m: dict[str, Any], r: RunResult, tol: float, within: float) -> list[tuple[str, bool, str]]:
    """The published estimate (the wrench estimator's ρ, what RHO1..4 carry) against the
    truth, and the fault monitor's reports against the faults flown: from `within` s after
    each change of ρ (take-off, a fault's onset, its end) until the next, |ρ_w − ρ| ≤ tol on
    every motor; each window's faulted motors (ρ < 1) reported once inside it, no other
    report. A monitor that flags every motor fails a single-motor fault; one that flags
    nothing fails any fault, and a false alarm fails a fault-free flight."""
    L, ms = r.log, r.mission
    t, rho, rho_w = L["t"], L["rho"], L["rho_w"]
    out = []
    changes = sorted({0.0} | {w.start_s for w in ms.faults.windows} | {w.end_s for w in ms.faults.windows})
    changes = [x for x in changes if x < t[-1]]
    for j, x in enumerate(changes):
        end = changes[j + 1] if j + 1 < len(changes) else t[-1] + 1.0
        seg = (t >= x + within) & (t < end)
        if not seg.any():
            continue
        err = float(np.abs(rho_w[seg] - rho[seg]).max())
        out.append((f"estimate within {tol:g} of ρ from {within:g} s after {x:g} s", err <= tol, f"max {err:.3g}"))
    onsets = [(te, int(text.split()[1])) for te, text in m["fault_events"] if "recovered" not in text]
    windows = ms.faults.windows
    got, want = [], []
    for w in windows:
        want.append(sorted(i + 1 for i, x in enumerate(w.rho) if x < 1.0))
        got.append(sorted(k for te, k in onsets if w.start_s <= te < w.end_s))
    stray = sorted(k for te, k in onsets if not any(w.start_s <= te < w.end_s for w in windows))
    detail = "; ".join(f"[{w.start_s:g}, {w.end_s:g}] s: motor(s) {g or 'none'} of {x or 'none'}"
                       for w, g, x in zip(windows, got, want))  # fmt: skip
    detail = (detail + "; " if detail else "") + f"outside the faults: {stray or 'none'}"
    out.append(("one fault report per faulted motor, none otherwise", got == want and not stray, detail))
    return out
