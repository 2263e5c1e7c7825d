"""`companion mission run --autopilot NAME`: which autopilot flies the mission, and where."""

from __future__ import annotations

from companion.autopilot.ardupilot_mission import fly_ardupilot, fly_ardupilot_sitl
from companion.autopilot.flight import FlightRecord
from companion.autopilot.orchestrate import AutopilotOptions, fly_px4
from companion.autopilot.sih import fly_px4_sih
from quadmodel.mission import Mission


def fly(mission_path: str, ms: Mission, opt: AutopilotOptions, log=print) -> tuple[dict, FlightRecord]:
    """The mission flown by opt.autopilot: "px4" (PX4 SITL on sim-bridge, scored on the truth),
    "px4-sih" (PX4's own physics, scored on its estimate), "ardupilot" (ArduCopter on
    sim-bridge's JSON physics, on the truth) or "ardupilot-sitl" (ArduCopter's own physics)."""
    if opt.autopilot == "px4-sih":
        return fly_px4_sih(ms, opt, log)
    if opt.autopilot == "ardupilot-sitl":  # ArduCopter's own physics, scored on its estimate
        return fly_ardupilot_sitl(ms, opt, log)
    if opt.autopilot == "ardupilot":  # ArduCopter on sim-bridge's JSON physics, scored on the truth
        return fly_ardupilot(mission_path, ms, opt, log)
    return fly_px4(mission_path, ms, opt, log)
