"""`companion mission run MISSION --autopilot px4-sih`: the mission flown by a stock PX4 on its
own physics (SIH, `sihsim_quadx`), with no simulator of this project in the loop.

What it is for: the same OFFBOARD flight as `--autopilot px4` against the simulator PX4's
developers ship, so a difference between the two points at sim-bridge or at PX4, not at
the companion. SIH is given the mission's vehicle (mass, inertia, arm, thrust, motor lag,
drag; px4.sih_params), so the live estimate's model holds. What SIH cannot carry: the
obstacles are virtual (the APF plans around them, nothing stops the vehicle), there are no
motor faults or disturbances (the mission's are dropped, and the output says so), and there
is no truth: every figure comes from PX4's own estimate (LOCAL_POSITION_NED), which the
metrics JSON states as "scored_on": "estimate".
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.autopilot import px4 as px4_sitl
from companion.autopilot.flight import FlightRecord, Px4Offboard, fly_mission
from companion.autopilot.orchestrate import (
    ESTIMATOR_RATE_HZ,
    AutopilotOptions,
    CannotFly,
    _latency,
    estimate_metrics,
    path_metrics,
)
from quadmodel.faults import DisturbanceSchedule, FaultSchedule
from quadmodel.mission import Mission
from quadmodel.world import World

# SIH is not lockstep: it runs at PX4_SIM_SPEED_FACTOR × real time whether the companion keeps
# up or not. On a loaded 2-core machine (load 4) the setpoints reached PX4 24 ms after they were
# sent at 2× (median and p90) and 128 ms median, 1.1 s p90 at 4× (a collision with a virtual obstacle).
SIH_DEFAULT_SPEED = 2.0


def sih_mission(ms: Mission) -> Mission:
    """The mission as SIH can fly it: no faults, no disturbances."""
    return replace(ms, faults=FaultSchedule(), disturbances=DisturbanceSchedule())


def estimate_path_metrics(ms: Mission, rec: FlightRecord) -> dict:
    """path_metrics on PX4's estimate as the companion saw it (one row per setpoint), with
    collisions counted against the virtual obstacles' cylinders."""
    t = np.array(rec.t, dtype=float)
    p = np.array(rec.p, dtype=float).reshape(-1, 3)
    world = World(ms.obstacles)
    for ti, pi in zip(t, p, strict=True):
        world.check(float(ti), (float(pi[0]), float(pi[1]), float(pi[2])))
    return path_metrics(ms, t, p, [(c.t, c.obstacle) for c in world.collisions], rec)


def fly_px4_sih(ms: Mission, opt: AutopilotOptions, log=print) -> tuple[dict, FlightRecord]:
    """Start PX4 SIH, fly the mission in OFFBOARD, land, stop; returns (metrics, record).
    Raises Px4NotFound, CannotFly, FlightError."""
    try:
        sih = px4_sitl.sih_params(ms.vehicle)
    except px4_sitl.SihCannotFly as e:
        raise CannotFly(f"{ms.name}: {e}") from None
    src = px4_sitl.locate(opt.px4_dir)
    flown = sih_mission(ms)
    dropped = len(ms.faults.windows) + len(ms.disturbances.windows)
    if dropped:
        log(f"companion: PX4 SIH has no motor faults or disturbances: {dropped} window(s) of the mission "
            "are not flown; obstacles are virtual; figures are from PX4's estimate")  # fmt: skip
    speed = opt.speed if opt.speed is not None else SIH_DEFAULT_SPEED
    out = Path(opt.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = {**px4_sitl.COMPANION_PARAMS, **px4_sitl.vehicle_params(ms.vehicle), **sih,
              "MIS_TAKEOFF_ALT": opt.takeoff_alt_m}  # fmt: skip
    wall0 = time.monotonic()
    fl = Px4Offboard(flown, ("127.0.0.1", 14540 + opt.instance), tlog_path=str(out / "session.tlog"),
                     log=(lambda s: None) if opt.quiet else log, takeoff_alt_m=opt.takeoff_alt_m)  # fmt: skip
    proc = None
    try:
        if opt.estimate:
            from companion.autopilot.live_estimate import LiveEstimator

            fl.estimator = LiveEstimator(ms.vehicle, rate_hz=ESTIMATOR_RATE_HZ)
            fl.planner_uses_estimate = opt.planner_uses_estimate
        proc = px4_sitl.start(src, "sihsim_quadx", opt.instance, out / "px4-work", params, speed=speed)
        fl.why_not_ready = lambda: "; ".join(dict.fromkeys(
            m.split("Preflight Fail: ")[-1] for m in proc.messages()[-20:] if "Preflight Fail" in m))  # fmt: skip
        log(f"companion: PX4 SIH (sihsim_quadx, instance {opt.instance}) at {speed:g}× real time; PX4 output in "
            f"{proc.stdout_path}")  # fmt: skip
        mission_wall, mission_vehicle = fly_mission(fl, ms.duration_s, log, opt.quiet)
    finally:
        fl.close()
        if proc is not None:
            proc.stop()
    rec = fl.rec
    m = estimate_path_metrics(flown, rec)
    ulog = proc.ulog_path() if proc is not None else None
    m.update({
        "autopilot": "px4-sih",
        "scored_on": "estimate",
        "faults_flown": False,
        "sih_params": sih,
        "px4_version": rec.autopilot_version,
        "px4_messages": proc.messages() if proc is not None else [],
        "px4_ulog": str(ulog) if ulog else None,
        "px4_statustext": [{"t_s": round(t, 3), "severity": sev, "text": txt} for t, sev, txt in rec.statustext],
        "phases_vehicle_s": {k: round(v, 3) for k, v in rec.phases.items()},
        "events": [{"t_s": round(t, 3), "event": e} for t, e in rec.events],
        "tlog": str(out / "session.tlog"),
        "truth_log": None,
        "link": rec.link,
        "setpoint_latency_ms": _latency(rec.latency_ms),
        "sim_speed_factor": speed,
    })  # fmt: skip
    if opt.estimate:
        m.update(estimate_metrics(flown, Path(m["tlog"]), rec))
        m["planner_uses_estimate"] = opt.planner_uses_estimate
    rtf = round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None
    m.update({"wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
              "mission_real_time_factor": rtf})  # fmt: skip
    return m, rec
