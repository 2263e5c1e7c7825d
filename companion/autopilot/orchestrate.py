"""`companion mission run MISSION --autopilot px4`: the whole job in one command.

It starts sim-bridge (the truth model, TCP 4560 + instance) and a stock PX4 SITL
(`none_iris` with the parameters the mission's vehicle needs), flies the mission in
OFFBOARD on the vehicle's clock (flight.py), tells sim-bridge when mission t = 0 is so
the faults start then, lands, stops everything it started, and scores the flight on
sim-bridge's truth log.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.autopilot import px4 as px4_sitl
from companion.autopilot.flight import FlightError, FlightRecord, Px4Offboard, fly_mission
from companion.mission.metrics import min_clearance_per_obstacle
from companion.mission.udp_runner import stop
from mavio.link import mavlink
from quadmodel.mission import Mission
from quadmodel.vehicle import full_scale_thrust
from sim_bridge.control import ControlClient

# PX4's MPC_THR_HOVER range: a vehicle whose hover command falls outside it cannot be flown by PX4's
# position controller (its thrust model is clipped there)
PX4_HOVER_RANGE = (0.1, 0.8)
BOOT_MARGIN_S = 300.0  # simulated seconds sim-bridge runs beyond the mission (boot, take-off, landing)
# the live estimate's telemetry rate (vehicle Hz): the companion is outside the lockstep, so it must keep up
ESTIMATOR_RATE_HZ = 100.0
# lockstep's ceiling with PX4: at 5.8× real time on 2 cores the companion fell 0.45 s behind PX4 and collided
LOCKSTEP_MAX_SPEED: float | None = float(os.environ.get("APF_PX4_MAX_SPEED", "0")) or None


class CannotFly(Exception):
    """The mission's vehicle is one this autopilot cannot fly (a usage error: exit 2)."""


@dataclass
class AutopilotOptions:
    autopilot: str = "px4"
    px4_dir: str | None = None
    instance: int = 0
    speed: float | None = None  # None: lockstep, as fast as it goes
    out_dir: Path = Path("out") / "px4"
    seed: int | None = None
    quiet: bool = False
    takeoff_alt_m: float = 2.5
    estimate: bool = True  # run the live effectiveness estimate and publish it
    planner_uses_estimate: bool = True  # … and bound the planner's force by the lift it says is left
    client: str = "pymavlink"  # the OFFBOARD client: "pymavlink" (flight.Px4Offboard) or "mavsdk" (mavsdk_flight)
    # ArduCopter (--autopilot ardupilot-sitl / ardupilot): its build, its own physics' frame, parameters from
    # boot (a --defaults file), a second MAVLink port for a ground station, the kind of setpoint
    ardupilot_dir: str | None = None
    ardupilot_model: str = "+"
    ardupilot_params: dict = field(default_factory=dict)
    gcs: tuple[str, int] | None = None
    setpoint: str = "position"


def check_vehicle(ms: Mission) -> None:
    P = ms.vehicle
    if not math.isfinite(P.f_max):
        raise CannotFly(f"{ms.name}: motors without a thrust limit (f_max = inf); PX4 flies real motors: give "
                        "[vehicle] f_max, e.g. configs/missions/paper-px4.toml")  # fmt: skip
    hover = px4_sitl.hover_command(P)
    lo, hi = PX4_HOVER_RANGE
    if not lo <= hover <= hi:
        tw = len(P.rotors) * full_scale_thrust(P) / (P.m * P.g)
        raise CannotFly(f"{ms.name}: hover command {hover:.3f} (thrust/weight {tw:.1f}) is outside PX4's "
                        f"MPC_THR_HOVER range [{lo:g}, {hi:g}]")  # fmt: skip


def _free_udp_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Epoch:
    """sim-bridge's control port from the flight's side (sim_bridge.control): mission t = 0,
    acknowledged; and the vehicle time the companion has processed, which the lockstep
    paces itself to while `pace` is on (the companion is outside the lockstep)."""

    def __init__(self, port: int) -> None:
        self.client = ControlClient(port)

    @property
    def pace(self) -> bool:
        return self.client.gate

    @pace.setter
    def pace(self, on: bool) -> None:
        self.client.gate = on

    def __call__(self, t0_s: float) -> None:
        try:
            ok = self.client.epoch(t0_s)
        except TimeoutError:
            raise FlightError("sim-bridge did not acknowledge the mission start within 5 s") from None
        if not ok:
            raise FlightError(f"sim-bridge refused the mission start at {t0_s:.3f} s")

    def clock(self, vehicle_s: float) -> None:
        self.client.clock(vehicle_s)

    def close(self) -> None:
        self.client.close()


class Px4Session:
    """sim-bridge and PX4 SITL started for a mission, with the flight client attached;
    a context manager: everything it started is stopped on the way out, sim-bridge first
    (it writes the truth log)."""

    def __init__(self, mission_path: str, ms: Mission, opt: AutopilotOptions, log=print) -> None:
        check_vehicle(ms)  # before looking for PX4: a vehicle it cannot fly is the first thing to say
        self.src = px4_sitl.locate(opt.px4_dir)
        self.ms, self.opt, self.log = ms, opt, log
        self.out = Path(opt.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.truth_path = self.out / "truth.npz"
        if self.truth_path.exists():
            self.truth_path.unlink()
        self.control_port = _free_udp_port()
        self.sb_cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", mission_path, "--tcp", "--instance",
                       str(opt.instance), "--duration", f"{ms.duration_s + BOOT_MARGIN_S:g}", "--peer-timeout", "60",
                       "--no-gcs", "--truth-log", str(self.truth_path),
                       "--control", f"udp:127.0.0.1:{self.control_port}"]  # fmt: skip
        if opt.seed is not None:
            self.sb_cmd += ["--seed", str(opt.seed)]
        if opt.speed is not None:
            self.sb_cmd += ["--speed", f"{opt.speed:g}"]
        elif LOCKSTEP_MAX_SPEED is not None:  # lockstep, capped
            self.sb_cmd += ["--max-speed", f"{LOCKSTEP_MAX_SPEED:g}"]
        self.params = {**px4_sitl.COMPANION_PARAMS, **px4_sitl.vehicle_params(ms.vehicle),
                       "MIS_TAKEOFF_ALT": opt.takeoff_alt_m}  # fmt: skip
        self.sb: subprocess.Popen | None = None
        self.px4: px4_sitl.Px4Process | None = None
        self.flight: Px4Offboard | None = None
        self.epoch: Epoch | None = None

    def __enter__(self) -> Px4Session:
        opt = self.opt
        try:
            sb_out = (self.out / "sim-bridge.out").open("w")
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            self.sb = subprocess.Popen(self.sb_cmd, stdout=sb_out, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, env=env)  # fmt: skip
            sb_out.close()
            self.epoch = Epoch(self.control_port)
            cls: type = Px4Offboard
            if opt.client == "mavsdk":
                from companion.autopilot.mavsdk_flight import MavsdkPx4Offboard

                cls = MavsdkPx4Offboard
            self.flight = cls(self.ms, ("127.0.0.1", 14540 + opt.instance), tlog_path=str(self.out / "session.tlog"),
                              log=(lambda s: None) if opt.quiet else self.log,
                              takeoff_alt_m=opt.takeoff_alt_m)  # fmt: skip
            self.flight.on_start = self.epoch
            self.flight.on_clock = self.epoch.clock
            if opt.estimate:
                from companion.autopilot.live_estimate import LiveEstimator

                self.flight.estimator = LiveEstimator(self.ms.vehicle, rate_hz=ESTIMATOR_RATE_HZ)
                self.flight.planner_uses_estimate = opt.planner_uses_estimate
            px4 = self.px4 = px4_sitl.start(self.src, "none_iris", opt.instance, self.out / "px4-work", self.params,
                                            speed=opt.speed)  # fmt: skip
            self.flight.why_not_ready = lambda: "; ".join(dict.fromkeys(
                m.split("Preflight Fail: ")[-1] for m in px4.messages()[-20:] if "Preflight Fail" in m))  # fmt: skip
            self.log(f"companion: PX4 SITL (none_iris, instance {opt.instance}) on sim-bridge; PX4 output in "
                     f"{px4.stdout_path}")  # fmt: skip
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.flight is not None:
            self.flight.close()
        if self.epoch is not None:
            self.epoch.close()
        if self.sb is not None:
            stop(self.sb, grace_s=20.0)  # first: it writes the truth log (on SIGTERM)
        if self.px4 is not None:
            self.px4.stop()

    def report(self) -> dict:
        """What the autopilot said and where its records are (after close)."""
        rec, px4 = self.flight.rec, self.px4
        ulog = px4.ulog_path() if px4 is not None else None
        return {
            "autopilot": "px4",
            "autopilot_client": self.opt.client,
            "px4_version": rec.autopilot_version,
            "px4_messages": px4.messages() if px4 is not None else [],
            "px4_ulog": str(ulog) if ulog else None,
            "px4_statustext": [{"t_s": round(t, 3), "severity": sev, "text": txt} for t, sev, txt in rec.statustext],
            "phases_vehicle_s": {k: round(v, 3) for k, v in rec.phases.items()},
            "events": [{"t_s": round(t, 3), "event": e} for t, e in rec.events],
            "tlog": str(self.out / "session.tlog"),
            "truth_log": str(self.truth_path),
            "link": rec.link,
            "setpoint_latency_ms": _latency(rec.latency_ms),
        }


def _latency(ms: list[int]) -> dict | None:
    """Vehicle ms from a setpoint's sending to PX4 reporting it in force (its 10 Hz echo)."""
    if not ms:
        return None
    a = np.array(ms, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max()), "n": len(a)}


def fly_px4(mission_path: str, ms: Mission, opt: AutopilotOptions, log=print) -> tuple[dict, FlightRecord]:
    """Start, fly, stop; returns (metrics, record). Raises Px4NotFound, CannotFly, FlightError."""
    wall0 = time.monotonic()
    with Px4Session(mission_path, ms, opt, log) as ses:
        fl = ses.flight

        def pace(on: bool) -> None:  # from the take-off the companion flies: the lockstep waits for it
            ses.epoch.pace = on

        mission_wall, mission_vehicle = fly_mission(fl, ms.duration_s, log, opt.quiet, pace=pace)
    m = truth_metrics(ms, ses.truth_path, fl.rec)
    m.update(ses.report())
    if opt.estimate:
        m.update(estimate_metrics(ms, Path(m["tlog"]), fl.rec))
        m["planner_uses_estimate"] = opt.planner_uses_estimate
    rtf = round(mission_vehicle / mission_wall, 2) if mission_wall > 0 else None
    m.update({"wall_time_s": round(time.monotonic() - wall0, 2), "mission_wall_s": round(mission_wall, 2),
              "mission_real_time_factor": rtf})  # fmt: skip
    return m, fl.rec


def truth_metrics(ms: Mission, truth_path: Path, rec: FlightRecord) -> dict:
    """SPEC §9 figures of an autopilot-flown mission, from sim-bridge's truth (mission time)."""
    z = np.load(truth_path)
    meta = json.loads(str(z["meta"]))
    if meta.get("mission_epoch_s") is None:
        raise FlightError("sim-bridge's truth log has no mission start (it never got the epoch command)")
    epoch = float(meta["mission_epoch_s"])
    collisions = [(c["t"] - epoch, c["obstacle"]) for c in meta["collisions"]]
    m = path_metrics(ms, z["t"] - epoch, z["x"][:, 0:3], collisions, rec)
    m.update({"mission_epoch_s": round(epoch, 4), "sim_time_s": round(float(z["t"][-1]), 3) if len(z["t"]) else 0.0,
              "truth_intervals": int(len(z["t"])),
              "lockstep_waits_for_companion": meta.get("client_gate")})  # fmt: skip
    return m


def path_metrics(ms: Mission, t: np.ndarray, p: np.ndarray, collisions: list[tuple[float, int]],
                 rec: FlightRecord) -> dict:  # fmt: skip
    """The figures of a flown path (t: mission time (N,), p: ENU (N, 3), the whole flight):
    clearance to each obstacle while below its top, take-off and landing included; the
    trap (from the planner's record) and its escape; peak height and final |z1| over the
    mission. collisions: (mission time, obstacle index) of each entry into a cylinder."""
    mission = (t >= 0.0) & (t <= ms.duration_s)
    tm, pm = t[mission], p[mission]
    clear = min_clearance_per_obstacle(p, ms.obstacles)
    surf = [None if c is None else c - ob.r_c for c, ob in zip(clear, ms.obstacles)]
    known = [s for s in surf if s is not None]
    p_t = np.array([ms.target.at(float(ti)).p for ti in tm]) if len(tm) else np.zeros((0, 3))
    z1 = np.linalg.norm(pm - p_t, axis=1) if len(tm) else np.zeros(0)
    tr = np.array(rec.trapped, dtype=bool)
    rt = np.array(rec.t)
    first_trap = float(rt[tr.argmax()]) if tr.any() else None
    escaped = None
    if tr.any():
        last = rt[np.where(tr)[0][-1]]
        after = (tm > last) & (z1 < 0.5)
        escaped = float(tm[after][0]) if after.any() else None
    return {
        "mission": ms.name,
        "completed": bool(len(tm) and tm[-1] >= ms.duration_s - 0.05),
        "collided": bool(collisions),
        "collisions": [{"t_s": round(tc, 3), "obstacle": i + 1} for tc, i in collisions],
        "min_clearance_per_obstacle_m": [None if c is None else round(c, 4) for c in clear],
        "min_surface_clearance_m": round(min(known), 4) if known else None,
        "first_trap_time_s": None if first_trap is None else round(first_trap, 3),
        "trap_escaped_time_s": None if escaped is None else round(escaped, 3),
        "peak_height_m": round(float(pm[:, 2].max()), 4) if len(tm) else None,
        "final_tracking_error_m": round(float(z1[-1]), 4) if len(tm) else None,
    }


def published_estimate(tlog: Path, t0_vehicle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The ρ̂ the companion published (NAMED_VALUE_FLOAT RHO1..4 it sent, read back from the
    session's tlog) as (mission time (K,), ρ̂ (K, 4))."""
    from pymavlink import mavutil  # type: ignore[import-untyped]

    rows: dict[int, list[float]] = {}
    log = mavutil.mavlink_connection(str(tlog))  # the default dialect (a dialect= argument is process-wide)
    while (msg := log.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER):
            continue
        name = msg.name if isinstance(msg.name, str) else msg.name.decode()
        name = name.rstrip("\x00")
        if name in ("RHO1", "RHO2", "RHO3", "RHO4"):
            rows.setdefault(msg.time_boot_ms, [math.nan] * 4)[int(name[3]) - 1] = msg.value
    ks = sorted(rows)
    return np.array(ks, dtype=float) * 1e-3 - t0_vehicle_s, np.array([rows[k] for k in ks]).reshape(-1, 4)


def estimate_metrics(ms: Mission, tlog: Path, rec: FlightRecord) -> dict:
    """How the published estimate met each fault onset: the first time after it that every
    motor is within the criterion's tolerance of the true ρ (and stays there to the
    window's end), the error then; and the fault events the estimator reported."""
    tol = ms.criteria.fault_estimate_tol or 0.1
    t, rho_hat = published_estimate(tlog, rec.t0_vehicle_s or 0.0)
    onsets = []
    for w in ms.faults.windows:
        seg = (t >= w.start_s) & (t < min(w.end_s, ms.duration_s))
        if not seg.any():
            onsets.append({"onset_s": w.start_s, "settle_s": None, "samples": 0})
            continue
        truth = np.array(w.rho)
        err = np.abs(rho_hat[seg] - truth).max(axis=1)
        bad = np.where(~(err <= tol))[0]
        ts = t[seg]
        settle = 0.0 if len(bad) == 0 else (None if bad[-1] == len(ts) - 1 else float(ts[bad[-1] + 1] - w.start_s))
        onsets.append({"onset_s": w.start_s, "rho": list(w.rho), "settle_s": None if settle is None else
                       round(settle, 3), "max_error_after_2s": round(float(err[ts >= w.start_s + 2.0].max()), 4)
                       if (ts >= w.start_s + 2.0).any() else None, "samples": int(seg.sum())})  # fmt: skip
    faults = [e for e in rec.estimator_events if "recovered" not in e[2]]
    return {
        "estimate_final": [round(float(x), 4) for x in rho_hat[-1]] if len(t) else None,
        "estimate_sd_final": [round(float(x), 4) for x in rec.rho_sd[-1]] if rec.rho_sd else None,
        "estimate_onsets": onsets,
        "estimate_tolerance": tol,
        "estimator_fault_events": [{"t_s": round(te, 3), "motor": mo, "text": tx} for te, mo, tx in faults],
        "estimate_published_samples": int(len(t)),
    }


def evaluate_autopilot(m: dict, ms: Mission) -> list[tuple[str, bool, str]]:
    c = ms.criteria
    out = [("completed", m["completed"], "mission flown to its end" if m["completed"] else "not flown to its end")]
    if c.no_collision:
        on = m.get("scored_on", "truth")  # PX4 SIH: its estimate, against virtual obstacles
        out.append((f"no collision ({on})", not m["collided"], f"{len(m['collisions'])} collision(s)"))
    if c.min_surface_clearance_m is not None:
        v = m["min_surface_clearance_m"]
        out.append((f"min surface clearance ≥ {c.min_surface_clearance_m:g} m", v is not None and
                    v >= c.min_surface_clearance_m, f"{v}"))  # fmt: skip
    if c.trap_escaped:
        ok = m["first_trap_time_s"] is not None and m["trap_escaped_time_s"] is not None
        out.append(("trap detected and escaped", ok,
                    f"trap at {m['first_trap_time_s']} s, rejoined at {m['trap_escaped_time_s']} s"))  # fmt: skip
    if c.fault_estimate_tol is not None and "estimate_onsets" in m:
        within = c.fault_estimate_within_s
        for o in m["estimate_onsets"]:
            ok = o["settle_s"] is not None and o["settle_s"] <= within
            name = f"ρ̂ within {c.fault_estimate_tol:g} of ρ within {within:g} s of the fault at {o['onset_s']:g} s"
            out.append((name, ok, f"settled after {o['settle_s']} s"))
        flown = ms.faults.windows if m.get("faults_flown", True) else ()  # SIH flies no faults
        faulted = {i + 1 for w in flown for i, r in enumerate(w.rho) if r < 1.0}
        ev = m["estimator_fault_events"]
        motors = [e["motor"] for e in ev]
        ok = sorted(motors) == sorted(faulted)  # one report per faulted motor, none for a healthy one
        out.append(("one fault report per faulted motor, none otherwise", ok,
                    f"reports on motor(s) {motors or 'none'}; faulted {sorted(faulted) or 'none'}"))  # fmt: skip
    if c.final_tracking_error_m is not None:
        v = m["final_tracking_error_m"]
        out.append((f"final |z1| < {c.final_tracking_error_m:g} m", v is not None and v < c.final_tracking_error_m,
                    f"{v}"))  # fmt: skip
    return out
