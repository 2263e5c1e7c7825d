"""`companion run MISSION --mode offboard --autopilot px4 --connect udpin:HOST:PORT`: the
OFFBOARD flight against a PX4 someone else started (on sim-bridge, on SIH, on a vehicle),
on the vehicle's clock, with the live estimate published — the same client as
`mission run --autopilot px4`, without the orchestration.

Nothing here knows the simulator's truth or its faults: the figures come from PX4's own
estimate, the obstacles are the mission's (virtual to PX4), and the fault criteria are not
judged (the estimator's reports are listed). Exit 0 only when the mission was flown to its
end and every criterion that can be judged passed.
"""

from __future__ import annotations

import time

from companion.autopilot.flight import FlightRecord, Px4Offboard, fly_mission
from companion.autopilot.orchestrate import ESTIMATOR_RATE_HZ, _latency
from companion.autopilot.sih import estimate_path_metrics
from quadmodel.mission import Mission


def fly_px4_by_hand(ms: Mission, listen: tuple[str, int], tlog: str | None = None, log=print,
                    signing_key: bytes | None = None, takeoff_alt_m: float = 2.5, estimate: bool = True,
                    heartbeat_timeout_s: float = 60.0) -> tuple[dict, FlightRecord]:  # fmt: skip
    """Connect, wait for the estimate, arm, take off, OFFBOARD, the mission, land. Raises
    FlightError (and OSError when the port cannot be bound)."""
    wall0 = time.monotonic()
    fl = Px4Offboard(ms, listen, tlog_path=tlog, log=log, takeoff_alt_m=takeoff_alt_m)
    if signing_key is not None:
        fl.ep.setup_signing(signing_key)
    if estimate:
        from companion.autopilot.live_estimate import LiveEstimator

        fl.estimator = LiveEstimator(ms.vehicle, rate_hz=ESTIMATOR_RATE_HZ)
    log("companion: PX4 in OFFBOARD: obstacles are virtual to it, figures from PX4's estimate, fault criteria "
        "not judged (the simulator's faults are not known here)")  # fmt: skip
    try:
        mission_wall, mission_vehicle = fly_mission(fl, ms.duration_s, log, heartbeat_timeout_s=heartbeat_timeout_s)
    finally:
        fl.close()
    rec = fl.rec
    m = estimate_path_metrics(ms, rec)
    est = fl.estimator.estimate() if fl.estimator is not None else None
    m.update({
        "autopilot": "px4", "scored_on": "estimate", "px4_version": rec.autopilot_version,
        "events": [{"t_s": round(t, 3), "event": e} for t, e in rec.events],
        "px4_statustext": [{"t_s": round(t, 3), "severity": sev, "text": txt} for t, sev, txt in rec.statustext],
        "estimate_final": [round(x, 4) for x in est[0]] if est else None,
        "estimate_sd_final": [round(x, 4) for x in est[1]] if est else None,
        "estimator_fault_events": [{"t_s": round(t, 3), "motor": mo, "text": tx}
                                   for t, mo, tx in rec.estimator_events],
        "tlog": tlog, "link": rec.link, "setpoint_latency_ms": _latency(rec.latency_ms),
        "wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
        "mission_real_time_factor": round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None,
    })  # fmt: skip
    return m, rec
