"""Missions flown by a stock ArduCopter in GUIDED (guided.py), started by the companion or by hand.

`companion mission run MISSION --autopilot ardupilot-sitl`: ArduCopter on its own physics
(`run-arducopter +`, at --speedup F, default 5), with no simulator of this project in the
loop, as `--autopilot px4-sih` does for PX4 (sih.py). What ArduCopter's own physics cannot
carry: its vehicle is ArduPilot's SITL quad, not the mission's (the mission's vehicle only
shapes the planner); the obstacles are virtual; the mission's motor faults and disturbances
are not flown (the output says so); there is no truth, so every figure comes from
ArduCopter's estimate (LOCAL_POSITION_NED) and the metrics say "scored_on": "estimate". The
live ρ̂ estimate is off: its model is the mission's vehicle, which is not the one flying.

`companion run MISSION --mode offboard --autopilot ardupilot --connect udpin:HOST:PORT`: the
same GUIDED flight against an ArduCopter someone else started (stock parameters), scored
the same way.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

from companion.autopilot import ardupilot as ap
from companion.autopilot.flight import FlightRecord, fly_mission
from companion.autopilot.guided import ArduCopterGuided
from companion.autopilot.orchestrate import AutopilotOptions
from companion.autopilot.sih import estimate_path_metrics, sih_mission
from quadmodel.mission import Mission

# ArduCopter's own physics is not lockstep with the companion: it runs at --speedup × real
# time whether the companion keeps up or not; at 5× the -O0 build and the companion kept up
# on 2 shared cores (mission real-time factor 3.1–3.8 measured)
SITL_DEFAULT_SPEEDUP = 5.0


def _flight_report(fl: ArduCopterGuided, rec: FlightRecord, tlog: str | None) -> dict:
    return {
        "autopilot_version": rec.autopilot_version,
        "autopilot_statustext": [{"t_s": round(t, 3), "severity": sev, "text": txt} for t, sev, txt in rec.statustext],
        "phases_vehicle_s": {k: round(v, 3) for k, v in rec.phases.items()},
        "events": [{"t_s": round(t, 3), "event": e} for t, e in rec.events],
        "tlog": tlog,
        "truth_log": None,
        "link": rec.link,
        "setpoint": fl.setpoint_kind,
        "streams_legacy": fl.streams_legacy,
        "hover_thrust": fl.hover_thrust,
    }


def _figures(rec: FlightRecord) -> dict:
    """The flight's timings in vehicle seconds: position estimate, take-off, mission start."""
    ph = rec.phases
    out: dict = {}
    if "estimate" in ph:
        out["position_estimate_vehicle_s"] = round(ph["estimate"], 3)
    if "take-off done" in ph and "take-off" in ph:
        out["takeoff_s"] = round(ph["take-off done"] - ph["take-off"], 3)
    return out


def _client(ms: Mission, opt: AutopilotOptions, tlog: str, log) -> ArduCopterGuided:
    """The GUIDED client listening where ArduCopter instance N sends (before anything is started:
    a port in use is a usage error, CannotFly, exit 2)."""
    from companion.autopilot.orchestrate import CannotFly

    port = ap.mavlink_port(opt.instance)
    try:
        return ArduCopterGuided(ms, ("127.0.0.1", port), tlog_path=tlog, log=(lambda s: None) if opt.quiet else log,
                                takeoff_alt_m=opt.takeoff_alt_m, setpoint=opt.setpoint)  # fmt: skip
    except OSError as e:
        raise CannotFly(f"udp 127.0.0.1:{port} (ArduCopter instance {opt.instance}'s MAVLink): {e.strerror}; "
                        "another instance there? pick --instance N") from None  # fmt: skip


def fly_ardupilot_sitl(ms: Mission, opt: AutopilotOptions, log=print) -> tuple[dict, FlightRecord]:
    """Start ArduCopter on its own physics, fly the mission in GUIDED, land, stop; returns
    (metrics, record). Raises ArduPilotNotFound, FlightError."""
    src = ap.locate(opt.ardupilot_dir)
    flown = sih_mission(ms)
    dropped = len(ms.faults.windows) + len(ms.disturbances.windows)
    log(f"companion: ArduCopter's own physics (model {opt.ardupilot_model}): obstacles are virtual, "
        f"{f'{dropped} fault/disturbance window(s) of the mission not flown (no faults)' if dropped else 'no faults'}"
        ", figures from ArduCopter's estimate")  # fmt: skip
    speedup = opt.speed if opt.speed is not None else SITL_DEFAULT_SPEEDUP
    out = Path(opt.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "arducopter-work"
    shutil.rmtree(work / "logs", ignore_errors=True)  # the DataFlash log reported is this flight's
    extra: tuple[str, ...] = ()
    if opt.gcs is not None:  # a second MAVLink port (SERIAL1) for a ground station beside the companion
        extra = ("--serial1", f"udpclient:{opt.gcs[0]}:{opt.gcs[1]}")
    wall0 = time.monotonic()
    tlog = str(out / "session.tlog")
    fl = _client(flown, opt, tlog, log)
    proc = None
    try:
        proc = ap.start(src, opt.ardupilot_model, opt.instance, work, dict(opt.ardupilot_params) or None,
                        speedup=speedup, extra=extra)  # fmt: skip
        log(f"companion: ArduCopter SITL (model {opt.ardupilot_model}, instance {opt.instance}, MAVLink to UDP "
            f"{ap.mavlink_port(opt.instance)}) at --speedup {speedup:g}; its output in {proc.stdout_path}")  # fmt: skip
        mission_wall, mission_vehicle = fly_mission(fl, flown.duration_s, log, opt.quiet)
    finally:
        fl.close()
        if proc is not None:
            proc.stop()
    rec = fl.rec
    m = estimate_path_metrics(flown, rec)
    m.update(_flight_report(fl, rec, tlog))
    m.update(_figures(rec))
    dataflash = proc.dataflash_log() if proc is not None else None
    m.update({"autopilot": "ardupilot-sitl", "scored_on": "estimate", "faults_flown": False,
              "ardupilot_model": opt.ardupilot_model, "ardupilot_params": dict(opt.ardupilot_params),
              "dataflash_log": str(dataflash) if dataflash else None, "sim_speed_factor": speedup,
              "arducopter_output": str(proc.stdout_path) if proc is not None else None})  # fmt: skip
    rtf = round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None
    m.update({"wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
              "mission_real_time_factor": rtf})  # fmt: skip
    return m, rec


def fly_by_hand(ms: Mission, listen: tuple[str, int], setpoint: str = "position", tlog: str | None = None,
                heartbeat_timeout_s: float = 10.0, log=print) -> tuple[dict, FlightRecord]:  # fmt: skip
    """The GUIDED flight against an ArduCopter already running (its MAVLink to `listen`), scored
    on its estimate. Raises FlightError."""
    wall0 = time.monotonic()
    flown = sih_mission(ms)
    log("companion: ArduCopter in GUIDED: obstacles are virtual to it, figures from ArduCopter's estimate, fault "
        "criteria not judged (the simulator's faults, if any, are not known here)")  # fmt: skip
    fl = ArduCopterGuided(flown, listen, tlog_path=tlog, log=log, setpoint=setpoint)
    try:
        mission_wall, mission_vehicle = fly_mission(fl, flown.duration_s, log, heartbeat_timeout_s=heartbeat_timeout_s)
    finally:
        fl.close()
    rec = fl.rec
    m = estimate_path_metrics(flown, rec)
    m.update(_flight_report(fl, rec, tlog))
    m.update(_figures(rec))
    m.update({"autopilot": "ardupilot", "scored_on": "estimate", "faults_flown": False,
              "wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
              "mission_real_time_factor": round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None})
    return m, rec


# sim-bridge holds the JSON lockstep to at most this × real time: the companion is outside the
# lockstep and must keep up (PX4's ceiling, orchestrate.LOCKSTEP_MAX_SPEED, is 4.5×)
JSON_MAX_SPEED = 4.0
JSON_SPEEDUP = 100.0  # ArduPilot's own pacing: far above, so sim-bridge's ceiling is the one that holds


def fly_ardupilot(mission_path: str, ms: Mission, opt: AutopilotOptions, log=print) -> tuple[dict, FlightRecord]:
    """`--autopilot ardupilot`: sim-bridge's JSON physics (--ardupilot-json --instance N, the truth)
    and a stock ArduCopter (`run-arducopter JSON N`, parameters from the mission's vehicle),
    the mission flown in GUIDED on the vehicle's clock with t = 0 told to sim-bridge (the
    faults start then) and the live ρ̂ published; ArduCopter stopped first, then sim-bridge
    (it writes the truth log); scored on the truth. Raises ArduPilotNotFound, CannotFly,
    FlightError."""
    from companion.autopilot.orchestrate import Epoch, _free_udp_port

    params = _json_vehicle_params(ms, opt)
    src = ap.locate(opt.ardupilot_dir)
    out = Path(opt.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth.npz"
    truth.unlink(missing_ok=True)
    work = out / "arducopter-work"
    shutil.rmtree(work / "logs", ignore_errors=True)
    control_port = _free_udp_port()
    speed = opt.speed if opt.speed is not None else JSON_MAX_SPEED
    sb_cmd = _sim_bridge_cmd(mission_path, ms, opt, truth, control_port, speed)
    extra: tuple[str, ...] = ()
    if opt.gcs is not None:
        extra = ("--serial1", f"udpclient:{opt.gcs[0]}:{opt.gcs[1]}")
    tlog = str(out / "session.tlog")
    wall0 = time.monotonic()
    fl = _client(ms, opt, tlog, log)
    _attach_live_estimator(fl, ms, opt)
    sb = proc = epoch = None
    try:
        sb = _start_sim_bridge(sb_cmd, out / "sim-bridge.out")
        epoch = Epoch(control_port)
        fl.on_start = epoch
        proc = ap.start(src, "JSON", opt.instance, work, params, speedup=JSON_SPEEDUP, extra=extra)
        log(f"companion: ArduCopter SITL (JSON, instance {opt.instance}) on sim-bridge's JSON physics (UDP "
            f"{ap.json_port(opt.instance)}), lockstep at most {speed:g}× real time; its output in "
            f"{proc.stdout_path}")  # fmt: skip
        fl.on_clock = epoch.clock

        def pace(on: bool) -> None:
            epoch.pace = on

        mission_wall, mission_vehicle = fly_mission(fl, ms.duration_s, log, opt.quiet, pace=pace)
    finally:
        _stop_json_flight(fl, epoch, proc, sb)
    m = _json_flight_metrics(ms, opt, fl, truth, tlog, params, proc, speed)
    rtf = round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None
    m.update({"wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
              "mission_real_time_factor": rtf})  # fmt: skip
    return m, fl.rec


def _json_vehicle_params(ms: Mission, opt: AutopilotOptions) -> dict:
    """ArduCopter's parameters for the mission's vehicle (a vehicle it cannot fly is CannotFly, exit 2)."""
    from companion.autopilot.ardupilot_vehicle import UnflyableVehicle, vehicle_params
    from companion.autopilot.orchestrate import CannotFly

    try:
        return {**vehicle_params(ms.vehicle), **opt.ardupilot_params}
    except UnflyableVehicle as e:
        raise CannotFly(f"{ms.name}: {e}") from None


def _sim_bridge_cmd(mission_path: str, ms: Mission, opt: AutopilotOptions, truth: Path, control_port: int,
                    speed: float) -> list[str]:  # fmt: skip
    """sim-bridge's command line: the JSON physics for instance N, the truth log, the epoch's control port."""
    import sys

    from companion.autopilot.orchestrate import BOOT_MARGIN_S

    sb_cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", mission_path, "--ardupilot-json", "--instance",
              str(opt.instance), "--duration", f"{ms.duration_s + BOOT_MARGIN_S:g}", "--peer-timeout", "60",
              "--truth-log", str(truth), "--control", f"udp:127.0.0.1:{control_port}", "--speed", f"{speed:g}"]
    if opt.seed is not None:
        sb_cmd += ["--seed", str(opt.seed)]
    return sb_cmd


def _attach_live_estimator(fl: ArduCopterGuided, ms: Mission, opt: AutopilotOptions) -> None:
    """With --estimate: the live ρ̂ estimator on the client (its model is the mission's vehicle, which flies here)."""
    from companion.autopilot.orchestrate import ESTIMATOR_RATE_HZ
    from sim_bridge.ardupilot_json import motor_channels

    if opt.estimate:
        from companion.autopilot.live_estimate import LiveEstimator

        fl.estimator = LiveEstimator(ms.vehicle, rate_hz=ESTIMATOR_RATE_HZ, motor_channels=motor_channels(ms.vehicle))
        fl.planner_uses_estimate = opt.planner_uses_estimate


def _start_sim_bridge(sb_cmd: list[str], out_path: Path) -> subprocess.Popen:
    """sim-bridge started, its output to out_path, unbuffered so the file is current."""
    import os

    with out_path.open("w") as sb_out:
        return subprocess.Popen(sb_cmd, stdout=sb_out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip


def _stop_json_flight(fl: ArduCopterGuided, epoch, proc, sb: subprocess.Popen | None) -> None:
    """Close the client and the epoch, stop ArduCopter, then sim-bridge (it writes the truth log on SIGTERM)."""
    from companion.mission.udp_runner import stop

    fl.close()
    if epoch is not None:
        epoch.close()
    if proc is not None:  # first, while sim-bridge still answers its frames
        proc.stop()
    if sb is not None:
        stop(sb, grace_s=20.0)  # writes the truth log on SIGTERM


def _json_flight_metrics(ms: Mission, opt: AutopilotOptions, fl: ArduCopterGuided, truth: Path, tlog: str,
                         params: dict, proc, speed: float) -> dict:  # fmt: skip
    """The flight scored on sim-bridge's truth, with the report, the figures and (--estimate) the ρ̂ metrics."""
    from companion.autopilot.orchestrate import estimate_metrics, truth_metrics

    rec = fl.rec
    m = truth_metrics(ms, truth, rec)
    m.update(_flight_report(fl, rec, tlog))
    m.update(_figures(rec))
    dataflash = proc.dataflash_log() if proc is not None else None
    m.update({"autopilot": "ardupilot", "scored_on": "truth", "truth_log": str(truth),
              "ardupilot_params": params, "dataflash_log": str(dataflash) if dataflash else None,
              "lockstep_max_speed": speed,
              "arducopter_output": str(proc.stdout_path) if proc is not None else None})  # fmt: skip
    if opt.estimate:
        m.update(estimate_metrics(ms, Path(tlog), rec))
        m["planner_uses_estimate"] = opt.planner_uses_estimate
    return m
