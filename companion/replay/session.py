"""Replay: a recorded flight (tlog or ULog) through the passive estimator, the APF planner
and, for this companion's own sessions, a deterministic re-run of the controller.

Pure orchestration over the readers and the math modules; the CLI prints and writes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.control.controller import Controller
from companion.control.reference import ReferenceGenerator
from companion.estimation.fault_monitor import EventBook
from companion.estimation.wrench import WrenchEstimator
from companion.logs.flightlog import Boot, FlightLog, StateSeries
from companion.logs.tlog_reader import LogError, TlogFile, dialect, read_tlog_all
from companion.mission.metrics import estimate_convergence, surface_clearance
from companion.modes.direct import sidecar_path
from companion.replay.flights import (
    ModelFit,
    MotorEstimate,
    absolute_for_flight,
    all_weak_is_mismatch,
    ensure_boots,
    model_fit,
    relative_for_flight,
)
from companion.replay.passive import PassiveEstimate, estimate_absolute, estimate_relative
from mavio.adapter import StateAdapter
from mavio.wire import decode_state, encode_commands, f32
from quadmodel.mission import Mission
from quadmodel.schema import ConfigError, load_mission
from quadmodel.state import TargetState

COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: what this companion sends as
ESTIMATORS = ("auto", "adaptive", "passive", "relative")
# thrust-curve exponent where no vehicle model says: ArduPilot's MOT_THST_EXPO and PX4's
# THR_MDL_FAC defaults
_DEFAULT_EXPO = {"ArduPilot": 0.65, "PX4": 0.0}


@dataclass
class PlannerReplay:
    """The APF planner run along the recorded path (its virtual mass leashed to it)."""

    t: np.ndarray
    p_ref: np.ndarray  # (N, 3) reference positions p_d the planner would have commanded
    trapped: np.ndarray  # (N,) bool
    clearance: np.ndarray  # (N, n_obstacles) surface clearance of the recorded path (inf above the top)
    collisions: list[dict] = field(default_factory=list)  # where the recorded flight was inside r_c
    goal: str = ""


@dataclass
class RerunResult:
    """Re-running this companion's controller on the recorded inputs."""

    t: np.ndarray
    rho_hat: np.ndarray  # (N, 4)
    u: np.ndarray  # (N, 4) normalized commands
    z3: np.ndarray  # (N,) |p − p_d|
    z4: np.ndarray  # (N,) |z4|
    rho_w: np.ndarray  # (N, 4) the wrench estimate (what RHO1..4 carried)
    rho_sd: np.ndarray  # (N, 4) its σ
    events: list[tuple[float, str]]  # fault events from the estimate
    actuator_compared: int = 0
    actuator_mismatches: int = 0
    actuator_max_abs_diff: float = 0.0
    rho_compared: int = 0
    rho_mismatches: int = 0
    rho_max_abs_diff: float = 0.0

    @property
    def identical(self) -> bool:
        return self.actuator_compared > 0 and self.actuator_mismatches == 0 and self.rho_mismatches == 0


@dataclass
class ReplayResult:
    log: FlightLog
    mission: Mission | None
    mission_note: str
    estimate: PassiveEstimate | None  # the passive estimate chosen (absolute or relative)
    relative: PassiveEstimate | None
    planner: PlannerReplay | None
    rerun: RerunResult | None
    estimator_note: str
    by_sender: dict[str, int] = field(default_factory=dict)
    wrench: WrenchReplay | None = None  # the online wrench estimator along the recorded flight
    per_flight: list[MotorEstimate] = field(default_factory=list)  # relative and absolute, per armed flight
    fit: ModelFit | None = None  # the vehicle model checked against a foreign log
    truth: bool = False  # the mission's fault schedule and target are this log's truth (own session)
    others: list[ReplayResult] = field(default_factory=list)  # further logs in the same file
    live: LiveRerun | None = None  # the offboard live estimator re-run on an autopilot session
    why_no_estimate: str = ""
    truth_shift_s: float = 0.0  # mission time = log t + this (an autopilot session's mission t = 0 epoch)


@dataclass
class LiveRerun:
    """The live (offboard) estimator re-run on an autopilot session's recorded telemetry,
    compared with the RHO1..4 it published then."""

    t: np.ndarray  # published stamps (s, autopilot time)
    rerun: np.ndarray  # (N, 4) the re-run's ρ̂ at each
    published: np.ndarray  # (N, 4) RHO1..4 as published
    events: list[tuple[float, str]]
    published_events: list[tuple[float, str]]
    max_abs_diff: float = 0.0
    p99_abs_diff: float = 0.0


@dataclass
class WrenchReplay:
    t: np.ndarray
    rho: np.ndarray  # (N, 4)
    sd: np.ndarray  # (N, 4)
    events: list[tuple[float, str]]
    notes: list[str] = field(default_factory=list)  # what was not booked as a fault, and why


def wrench_along(state: StateSeries, motors, P, boots: tuple[Boot, ...] | list[Boot] = (),
                 foreign: bool = False) -> WrenchReplay:  # fmt: skip
    """The live wrench estimator and fault monitor over a recorded flight (any vehicle
    with a known model): commands through the thrust curve and lag, then the same
    update the companion runs each tick. Each boot starts a fresh estimator (a reboot
    carries nothing over). On a foreign log (no record of this companion's session) every
    motor reported at the same tick is the model or the telemetry not fitting there (a gap,
    a thrust cut), not four faults: one note instead, and those motors' reports dropped
    until they recover."""
    from companion.replay.passive import applied_thrusts

    t = state.t
    f_a = applied_thrusts(motors, t, P)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.004
    starts = sorted(b.t_start for b in list(boots)[1:])
    events: list[tuple[float, str]] = []
    est, book = WrenchEstimator(P, dt), EventBook([])
    rho, sd, notes, together = [], [], [], set()
    for k in range(len(t)):
        if starts and t[k] >= starts[0]:
            starts.pop(0)
            est, book, together = WrenchEstimator(P, dt), EventBook([]), set()
        e = est.update(tuple(state.v[k]), tuple(state.q[k]), tuple(state.omega[k]), float(state.p[k, 2]),
                       list(f_a[k - 1] if k else f_a[0]))  # fmt: skip
        rho.append(e.rho)
        sd.append(e.sd)
        reports = book.faults(float(t[k]), e.rho, e.sd)
        if foreign and sum(kind == "fault" for kind, _, _ in reports) == len(e.rho):
            together = {i for _, i, _ in reports}
            notes.append(f"{t[k]:.2f} s: every motor dropped together (to {min(e.rho):.2f}–{max(e.rho):.2f}): "
                         "the vehicle model or the telemetry does not fit there, not a motor fault")  # fmt: skip
            continue
        for _, i, text in reports:
            if i in together:
                together.discard(i)
                continue
            events.append((float(t[k]), text))
    return WrenchReplay(t, np.array(rho), np.array(sd), events, notes)


def _find_mission(path: Path, mission_path: str | None) -> tuple[Mission | None, str, dict]:
    """The mission given, else the one the session's sidecar names."""
    meta = {}
    side = sidecar_path(path)
    if side.is_file():
        try:
            meta = json.loads(side.read_text())
        except (OSError, ValueError):
            meta = {}
    src = mission_path or meta.get("mission")
    if not src:  # an autopilot session's run directory: metrics.json names the mission it flew
        named = _mission_from_run_dir(path)
        if named is not None:
            src, meta = str(named), {"mission": str(named), "from": "metrics.json"}
    epoch = _run_dir_epoch(path)
    if epoch is not None:
        meta = {**meta, "epoch_s": epoch}
    if not src:
        return None, "no mission: no vehicle model, no obstacles (relative estimate only)", meta
    try:
        ms = load_mission(src)
    except ConfigError as e:
        if mission_path:
            raise
        return None, f"the session's mission {src} no longer loads ({e}); relative estimate only", meta
    how = "given" if mission_path else (f"named by {Path(path).parent / 'metrics.json'}" if meta.get("from")
                                        else f"from the session record {side.name}")  # fmt: skip
    return ms.variant(meta.get("variant", "improved")), f"mission {ms.name} ({src}, {how})", meta


def _run_dir_epoch(path: Path) -> float | None:
    """The autopilot time of mission t = 0 (metrics.json's mission_epoch_s), where the run says."""
    mfile = path.parent / "metrics.json"
    try:
        v = json.loads(mfile.read_text()).get("mission_epoch_s") if mfile.is_file() else None
    except (OSError, ValueError, AttributeError):
        return None
    return float(v) if isinstance(v, (int, float)) else None


def _mission_from_run_dir(path: Path) -> Path | None:
    """`mission run --out DIR` writes DIR/session.tlog and DIR/metrics.json with the mission's
    name; the mission file is configs/missions/NAME.toml of this project, where it exists."""
    mfile = path.parent / "metrics.json"
    if not mfile.is_file():
        return None
    try:
        name = json.loads(mfile.read_text()).get("mission")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(name, str) or not name or "/" in name:
        return None
    cand = Path(__file__).resolve().parents[2] / "configs" / "missions" / f"{name}.toml"
    return cand if cand.is_file() else None


def planner_along(state: StateSeries, ms: Mission, aligned: bool, lookahead_s: float = 2.0) -> PlannerReplay:
    """Run the reference generator on the recorded state. The goal is the mission's target
    where the log is on the mission's clock (this companion's sessions), else the
    recorded path `lookahead_s` ahead."""
    P, C = ms.vehicle, ms.controller
    gen = ReferenceGenerator(P.m, P.K, P.g, ms.obstacles, C.apf, C.repulsion_form, C.limits, C.leash_m)
    f_tot = Controller(P, C, ms.obstacles).f_total_max()
    t, p, v = state.t, state.p, state.v
    n = len(t)
    p_ref = np.empty((n, 3))
    trapped = np.zeros(n, dtype=bool)
    for k in range(n):
        if aligned:
            tg = ms.target.at(float(t[k]))
        else:
            j = min(int(np.searchsorted(t, t[k] + lookahead_s)), n - 1)
            tg = TargetState(tuple(p[j]), tuple(v[j]), (0.0, 0.0, 0.0))
        gen.force_update(tuple(p[k]), tuple(v[k]), tg.p, tg.v, tg.a, f_tot)
        out = gen.output()
        p_ref[k] = out.p_d
        trapped[k] = out.trapped
        if k + 1 < n:
            gen.propagate(float(t[k + 1] - t[k]))
    clearance = np.full((n, len(ms.obstacles)), np.inf)
    collisions = []
    for i, ob in enumerate(ms.obstacles):
        clearance[:, i] = surface_clearance(p, ob)
        inside = clearance[:, i] < 0.0
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            collisions.append({"obstacle": i + 1, "t_start_s": float(t[a]), "t_end_s": float(t[b - 1]),
                               "min_clearance_m": float(clearance[a:b, i].min()),
                               "position": [float(x) for x in p[a]]})  # fmt: skip
    goal = "the mission's target path" if aligned else f"the recorded path {lookahead_s:g} s ahead"
    return PlannerReplay(t, p_ref, trapped, clearance, collisions, goal)


def rerun_session(log: TlogFile, ms: Mission) -> RerunResult | None:
    """Feed a direct-mode session's recorded state messages, in their order, to a fresh
    controller; compare its commands and ρ̂ with what the session sent."""
    M = dialect
    ids = {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
           M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
           M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}  # fmt: skip
    P, C = ms.vehicle, ms.controller
    ctrl = Controller(P, C, ms.obstacles)
    adapter = StateAdapter()
    t, rho, u, z3, z4, rho_w, sd = [], [], [], [], [], [], []
    book = EventBook()  # the fault reports, as the session booked them (no trap events here)
    by_us: dict[int, list[float]] = {}
    rho_by_ms: dict[int, tuple] = {}
    sent_u: dict[int, list[float]] = {}
    sent_rho: dict[tuple[int, int], float] = {}
    for _, msg in log.messages(ids):
        comp = msg.get_srcComponent()
        kind = msg.get_type()
        if comp == COMPANION_COMPONENT:
            if kind == "HIL_ACTUATOR_CONTROLS":
                sent_u[msg.time_usec] = list(msg.controls[:4])
            elif kind == "NAMED_VALUE_FLOAT":
                name = msg.format_attr("name")  # (.name is pymavlink's deprecated class name)
                if name.startswith("RHO") and name[3:].isdigit():
                    sent_rho[(msg.time_boot_ms, int(name[3:]) - 1)] = msg.value
            continue
        fields = adapter.feed(msg)
        if fields is None:
            continue
        st = decode_state(fields)
        step = ctrl.update(st, ms.target.at(st.t))
        cmd = encode_commands(step.f, P)
        by_us[fields.time_usec] = cmd
        rho_by_ms[fields.time_usec // 1000] = step.wrench.rho  # what RHO1..4 carry
        t.append(st.t)
        rho.append(step.ftc.rho_hat)
        u.append(cmd)
        z3.append(math.dist(st.p, step.ref.p_d))
        z4.append(math.sqrt(sum(x * x for x in step.ftc.z4)))
        rho_w.append(step.wrench.rho)
        sd.append(step.wrench.sd)
        book.faults(st.t, step.wrench.rho, step.wrench.sd)
    if not sent_u or not t:
        return None
    r = RerunResult(np.array(t), np.array(rho), np.array(u), np.array(z3), np.array(z4), np.array(rho_w),
                    np.array(sd), book.events)  # fmt: skip
    for us, rec in sent_u.items():
        mine = by_us.get(us)
        if mine is None:
            continue
        r.actuator_compared += 1
        diff = max(abs(a - b) for a, b in zip(mine, rec))
        r.actuator_max_abs_diff = max(r.actuator_max_abs_diff, diff)
        r.actuator_mismatches += diff != 0.0
    for (ms_, i), val in sent_rho.items():
        mine = rho_by_ms.get(ms_)
        if mine is None:
            continue
        r.rho_compared += 1
        diff = abs(f32([mine[i]])[0] - val)  # NAMED_VALUE_FLOAT carries float32
        r.rho_max_abs_diff = max(r.rho_max_abs_diff, diff)
        r.rho_mismatches += diff != 0.0
    return r


def live_rerun(log: TlogFile, ms: Mission, vehicle_system: int | None) -> LiveRerun | None:
    """Re-run the offboard live estimator (companion.autopilot.live_estimate) on every message the
    autopilot sent, in log order, and at each RHO1..4 this companion published then, take
    the re-run's ρ̂: they should agree (the tlog records what was received and sent in order)."""
    from companion.autopilot.live_estimate import LiveEstimator

    est = LiveEstimator(ms.vehicle)
    t, mine, sent, pub_events = [], [], [], []
    group: dict[int, float] = {}
    group_ms = None
    for _, msg in log.messages(set(dialect.mavlink_map)):
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if comp == COMPANION_COMPONENT:
            kind = msg.get_type()
            if kind == "NAMED_VALUE_FLOAT":
                name = msg.format_attr("name")
                if name.startswith("RHO") and name[3:].isdigit():
                    if group_ms is not None and msg.time_boot_ms != group_ms:
                        group = {}
                    if not group:
                        rho, _, _ = est.estimate()
                        mine.append(rho)
                        t.append(msg.time_boot_ms * 1e-3)
                    group_ms = msg.time_boot_ms
                    group[int(name[3:])] = msg.value
                    if len(group) == 4:
                        sent.append([group[i] for i in (1, 2, 3, 4)])
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                if text.startswith("motor"):
                    pub_events.append((est.time, text.rstrip("\x00")))
            continue
        if vehicle_system is not None and src != vehicle_system:
            continue
        est.feed(msg)
    n = min(len(mine), len(sent))
    if n == 0:
        return None
    a, b = np.array(mine[:n]), np.array(sent[:n])
    d = np.abs(np.array(f32(a.ravel().tolist())) - b.ravel())
    return LiveRerun(np.array(t[:n]), a, b, [(e.t, e.text) for e in est.events], pub_events,
                     float(d.max()), float(np.percentile(d, 99)))  # fmt: skip


def replay(path: str | Path, mission_path: str | None = None, estimator: str = "auto",
           progress: Callable[[float], None] | None = None) -> ReplayResult:  # fmt: skip
    """Everything `companion replay` reports, for every log in the file (the first one's
    result carries the others in .others)."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r}: one of {', '.join(ESTIMATORS)}")
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    ms, mission_note, meta = _find_mission(path, mission_path)
    suffix = path.suffix.lower()
    if suffix == ".ulg":
        from companion.logs.ulog_reader import read_ulog

        try:
            parts = [(read_ulog(path, progress), None)]
        except ValueError as e:
            raise LogError(str(e)) from None
    elif suffix == ".bin":
        from companion.logs.dataflash_reader import read_dataflash

        parts = [(read_dataflash(path, progress), None)]
    else:
        parts = read_tlog_all(path, progress)
    results = [_replay_one(log, tfile, ms, mission_note, meta, estimator) for log, tfile in parts]
    first = results[0]
    first.others = results[1:]
    return first


def _replay_one(log: FlightLog, tfile: TlogFile | None, ms: Mission | None, mission_note: str, meta: dict,
                estimator: str) -> ReplayResult:  # fmt: skip
    """One log of the file: its session kind, the re-runs, the motor estimates and the planner along it."""
    ensure_boots(log)
    _require_telemetry(log)
    by_sender = _count_by_sender(tfile)
    own, published, sidecar, shift, truth = _session_truth(log, tfile, ms, meta)
    notes: list[str] = []
    rerun, live = _reruns(log, tfile, ms, estimator, own, published, notes)
    fit = None
    if ms is not None and not truth and log.state is not None and estimator != "relative":
        fit = model_fit(log.state, log.motors, ms.vehicle, log.flights)
        if not fit.fits:
            log.warnings.append(fit.note)
    est, rel, wrench, fit, per_flight, why = _motor_estimates(log, ms, estimator, truth, fit, notes)
    planner = None
    if ms is not None and log.state is not None and len(log.state) > 1:
        aligned = own or sidecar
        planner = planner_along(log.state, ms, aligned)
    r = ReplayResult(log, ms, mission_note, est, rel, planner, rerun, "; ".join(notes), by_sender, wrench)
    r.per_flight, r.fit, r.truth, r.live, r.why_no_estimate = per_flight, fit, truth, live, why
    r.truth_shift_s = shift
    return r


def _require_telemetry(log: FlightLog) -> None:
    """A log with neither a state nor motor outputs has nothing to replay: LogError."""
    if log.state is None and log.motors is None:
        raise LogError(f"{log.path}: no vehicle telemetry (no state, no motor outputs) in "
                       f"{log.valid_messages} valid messages"
                       + (f" (log {log.log_index} of {log.logs_in_file})" if log.logs_in_file > 1 else ""))


def _count_by_sender(tfile: TlogFile | None) -> dict[str, int]:
    """Messages per "system/component" in a tlog (empty for other logs)."""
    by_sender: dict[str, int] = {}
    if tfile is not None:
        for r in tfile.scan.records:
            key = f"{r[4]}/{r[5]}"
            by_sender[key] = by_sender.get(key, 0) + 1
    return by_sender


def _session_truth(log: FlightLog, tfile: TlogFile | None, ms: Mission | None,
                   meta: dict) -> tuple[bool, bool, bool, float, bool]:  # fmt: skip
    """Whose session the log is: (own direct-mode, published ρ̂, sidecar, mission-time shift, mission is truth)."""
    own = tfile is not None and log.counts.get("HIL_ACTUATOR_CONTROLS", 0) > 0
    nvf = dialect.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
    published = tfile is not None and any(r[5] == COMPANION_COMPONENT and r[3] == nvf for r in tfile.scan.records)
    # this companion's own session: a direct-mode record, or an autopilot session whose mission
    # clock is known (metrics.json's epoch); the log's t then maps to mission time t + shift
    sidecar = bool(meta) and "from" not in meta and "epoch_s" not in meta
    shift = 0.0
    if published and meta.get("epoch_s") is not None and log.boots:
        b = log.boots[0]
        shift = (b.clock_start_s - b.t_start) - meta["epoch_s"]
    truth = ms is not None and (own or sidecar or (published and meta.get("epoch_s") is not None))
    return own, published, sidecar, shift, truth


def _reruns(log: FlightLog, tfile: TlogFile | None, ms: Mission | None, estimator: str, own: bool,
            published: bool, notes: list[str]) -> tuple[RerunResult | None, LiveRerun | None]:  # fmt: skip
    """The deterministic re-runs where the log allows: this companion's controller, the live estimator."""
    rerun = live = None
    if own and ms is not None and estimator in ("auto", "adaptive"):
        rerun = rerun_session(tfile, ms)
        if rerun is not None:
            notes.append(f"adaptive law: re-ran this companion's controller on {len(rerun.t)} recorded states")
    if estimator == "adaptive" and rerun is None:
        notes.append("adaptive re-run not possible (needs this companion's direct-mode log and its mission)")
    if published and not own and ms is not None and estimator in ("auto", "adaptive"):
        live = live_rerun(tfile, ms, log.vehicle.system)
        if live is not None:
            notes.append(f"live estimator re-run on the recorded telemetry: {len(live.t)} published ρ̂ compared, "
                         f"max |Δ| {live.max_abs_diff:.2g}")  # fmt: skip
    return rerun, live


def _motor_estimates(
    log: FlightLog, ms: Mission | None, estimator: str, truth: bool, fit: ModelFit | None, notes: list[str]
) -> tuple[PassiveEstimate | None, PassiveEstimate | None, WrenchReplay | None, ModelFit | None, list[MotorEstimate],
           str]:  # fmt: skip
    """The passive estimates, relative and (the model fitting) absolute: (est, rel, wrench, fit, per flight, why)."""
    est = rel = wrench = None
    per_flight: list[MotorEstimate] = []
    if log.motors is None:
        why = "no motor outputs in the log: no motor estimate"
        notes.append(why)
        return est, rel, wrench, fit, per_flight, why
    if not log.flights:
        why = "no armed flight in the log: no motor estimate"
        notes.append(why)
        return est, rel, wrench, fit, per_flight, why
    model_ok = ms is not None and (fit is None or fit.fits)
    expo = ms.vehicle.thrust_curve_k if model_ok else log.params.get(
        "MOT_THST_EXPO", _DEFAULT_EXPO.get(log.vehicle.autopilot_name, 0.5))  # the log's own, where it says
    rel = estimate_relative(log.motors, log.state, thrust_curve_k=expo)
    per_flight += [relative_for_flight(log.motors, log.state, fl, expo) for fl in log.flights]
    if model_ok and log.state is not None and estimator != "relative":
        est, wrench, fit = _absolute_estimate(log, ms, truth, fit, notes, per_flight)
    elif ms is None:
        notes.append("no vehicle model (no --mission): relative estimate only")
    if est is None:
        est = rel
    notes.append(f"passive estimator, {est.note}")
    return est, rel, wrench, fit, per_flight, ""


def _absolute_estimate(log: FlightLog, ms: Mission, truth: bool, fit: ModelFit | None, notes: list[str],
                       per_flight: list[MotorEstimate]) -> tuple[PassiveEstimate | None, WrenchReplay | None,
                                                                 ModelFit | None]:  # fmt: skip
    """The absolute estimate on the mission's model, dropped where every flight says the model is wrong; the wrench
    estimator along it: (est, wrench, fit)."""
    est = estimate_absolute(log.state, log.motors, ms.vehicle)
    abs_fl = [absolute_for_flight(est, log.state, fl) for fl in log.flights]
    mismatch = None if truth else all_weak_is_mismatch(abs_fl)
    if mismatch:
        log.warnings.append(mismatch + "; no absolute estimate or fault events from this model")
        fit = fit or ModelFit(False, mismatch)
        fit.fits, fit.note = False, mismatch
        return None, None, fit
    per_flight += abs_fl
    wrench = None
    if np.isfinite(est.rho).any():
        wrench = wrench_along(log.state, log.motors, ms.vehicle, log.boots, foreign=not truth)
        notes.append(f"wrench estimator (online, as flown): {len(wrench.events)} fault event(s)")
        log.warnings += [f"wrench estimator at {n}" for n in wrench.notes]
    else:
        notes.append(f"wrench estimator not run: {abs_fl[0].why_empty}")
    return est, wrench, fit


def summary(r: ReplayResult) -> dict:
    """The JSON a replay writes (and prints in short)."""
    L = r.log
    out: dict = {
        "log": L.path, "format": L.format, "duration_s": round(L.duration_s, 3),
        "vehicle": {"system": L.vehicle.system, "component": L.vehicle.component, "type": L.vehicle.type_name,
                    "mav_type": L.vehicle.mav_type, "autopilot": L.vehicle.autopilot_name},
        "messages": L.counts, "valid_messages": L.valid_messages,
        "bad_crc_packets": {str(k): v for k, v in L.bad_crc.items()},
        "damaged_regions": [{"offset": d.offset, "length": d.length, "reason": d.reason} for d in L.damaged],
        "partial_tail_bytes": L.partial_tail, "warnings": L.warnings, "events": L.events[:1000],
        "mission": r.mission_note, "estimator": r.estimator_note, "by_sender": r.by_sender,
        "state_samples": 0 if L.state is None else len(L.state),
        "motors": None if L.motors is None else {"source": L.motors.source, "samples": len(L.motors.t)},
        "imu": None if L.imu is None else {"source": L.imu.source,
                                           "samples": len(L.imu.t)},
    }  # fmt: skip
    for key, e in (("estimate", r.estimate), ("relative", r.relative)):
        if e is None:
            continue
        tail = e.rho[len(e.rho) * 2 // 3 :]
        med = np.array([np.nanmedian(c) if np.isfinite(c).any() else np.nan for c in tail.T])
        fl = [f for f in r.per_flight if f.mode == e.mode and f.rho is not None]
        w = fl[-1].weakest if fl else None  # only where significantly the weakest, in the last flight
        out[key] = {"mode": e.mode, "note": e.note, "median_last_third": [None if np.isnan(x) else round(float(x), 4)
                                                                           for x in med],
                    "weakest_motor": w}  # fmt: skip
    if r.wrench is not None:
        wr = r.wrench
        out["wrench"] = {"final": [round(float(x), 4) for x in wr.rho[-1]],
                         "sd_final": [round(float(x), 4) for x in wr.sd[-1]], "fault_events": wr.events}  # fmt: skip
        if r.truth and r.mission.faults.windows:
            tm = wr.t + r.truth_shift_s  # on the mission's clock
            true = np.array([r.mission.faults.rho(float(x)) for x in tm])
            out["wrench"]["estimate_convergence"] = estimate_convergence(tm, true, wr.rho, r.mission)
    out["logs_in_file"], out["log_index"] = L.logs_in_file, L.log_index
    out["boots"] = [{"boot": b.index, "t_start_s": round(b.t_start, 3), "t_end_s": round(b.t_end, 3),
                     "vehicle_clock_s": [round(b.clock_start_s, 3), round(b.clock_end_s, 3)],
                     "state_samples": b.state_samples} for b in L.boots]  # fmt: skip
    out["flights"] = [{"flight": f.index, "boot": f.boot, "t_start_s": round(f.t_start, 3),
                       "t_end_s": round(f.t_end, 3), "arming_recorded": f.armed_recorded} for f in L.flights]
    out["per_flight_estimates"] = [e.as_dict() for e in r.per_flight]
    if r.why_no_estimate:
        out["no_estimate"] = r.why_no_estimate
    out["truth_from_mission"] = r.truth
    if r.fit is not None:
        out["model_fit"] = {"fits": r.fit.fits, "note": r.fit.note, **r.fit.checks}
    if r.live is not None:
        lv = r.live
        out["live_rerun"] = {"compared": len(lv.t), "max_abs_diff": lv.max_abs_diff,
                             "p99_abs_diff": lv.p99_abs_diff, "fault_events": lv.events,
                             "published_fault_events": lv.published_events,
                             "final_rerun": [round(float(x), 4) for x in lv.rerun[-1]],
                             "final_published": [round(float(x), 4) for x in lv.published[-1]]}  # fmt: skip
    if r.others:
        out["other_logs"] = [summary(o) for o in r.others]
    if r.planner is not None:
        pl = r.planner
        mins = [float(np.min(pl.clearance[:, i])) if len(pl.t) else None for i in range(pl.clearance.shape[1])]
        out["planner"] = {"goal": pl.goal, "collisions": pl.collisions,
                          "min_surface_clearance_m": [None if (m is None or math.isinf(m)) else round(m, 4)
                                                      for m in mins],
                          "trapped_s": round(float(np.sum(np.diff(pl.t, append=pl.t[-1])[pl.trapped])), 3)}  # fmt: skip
    if r.rerun is not None:
        rr = r.rerun
        out["rerun"] = {"states": len(rr.t), "actuator_compared": rr.actuator_compared,
                        "actuator_mismatches": rr.actuator_mismatches,
                        "actuator_max_abs_diff": rr.actuator_max_abs_diff, "rho_compared": rr.rho_compared,
                        "rho_mismatches": rr.rho_mismatches, "rho_max_abs_diff": rr.rho_max_abs_diff,
                        "identical": rr.identical, "fault_events": rr.events,
                        "estimate_convergence": estimate_convergence(
                            rr.t, np.array([r.mission.faults.rho(float(x)) for x in rr.t]), rr.rho_w, r.mission),
                        "rho_hat_final": [round(float(x), 6) for x in rr.rho_hat[-1]]}  # fmt: skip
    return out


def write_csv(r: ReplayResult, path: str | Path) -> Path:
    """One row per state sample: state, estimate held at that time, planner reference."""
    s = r.log.state
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if s is None:
        path.write_text("t_s\n")
        return path
    cols = {"t_s": s.t}
    for i, a in enumerate("xyz"):
        cols[f"p_{a}_m"] = s.p[:, i]
    for i, a in enumerate("xyz"):
        cols[f"v_{a}_mps"] = s.v[:, i]
    for i, a in enumerate("wxyz"):
        cols[f"q_{a}"] = s.q[:, i]
    if r.estimate is not None and len(r.estimate.t):
        idx = np.clip(np.searchsorted(r.estimate.t, s.t, side="right") - 1, 0, len(r.estimate.t) - 1)
        for i in range(r.estimate.rho.shape[1]):
            cols[f"rho_{r.estimate.mode}_{i + 1}"] = r.estimate.rho[idx, i]
    if r.planner is not None:
        for i, a in enumerate("xyz"):
            cols[f"p_ref_{a}_m"] = r.planner.p_ref[:, i]
        for i in range(r.planner.clearance.shape[1]):
            cols[f"clearance_{i + 1}_m"] = r.planner.clearance[:, i]
    data = np.column_stack(list(cols.values()))
    np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
    return path


def report_data(r: ReplayResult, metrics: dict | None = None, title: str | None = None,
                flight: int | None = None):  # fmt: skip
    """The report page's data for a replay (the best ρ estimate available: the re-run's
    adaptive law, else the passive one), of the whole log or of armed flight `flight` (1-based)."""
    d = _report_data(r, metrics, title)
    L = r.log
    if flight is None:
        d.shows = f"all of the log ({len(L.boots)} boot(s), {len(L.flights)} armed flight(s))"
        d.title += f" · {d.shows}"
        return d
    fl = L.flights[flight - 1]
    a, b = fl.t_start, fl.t_end
    d.shows = f"flight {fl.index} of {len(L.flights)} (boot {fl.boot}, {a:.1f}–{b:.1f} s)"
    d.title += f" · {d.shows}"

    def cut(t, *arrays):
        if t is None:
            return (None, *arrays)
        m = (t >= a) & (t <= b)
        return (t[m], *[None if x is None else x[m] for x in arrays])

    d.t, d.p, d.p_target, d.p_ref, d.z1, d.z3, d.z4 = cut(d.t, d.p, d.p_target, d.p_ref, d.z1, d.z3, d.z4)
    d.rho_t, d.rho_hat, d.rho_true = cut(d.rho_t, d.rho_hat, d.rho_true)
    d.motor_t, d.motor_u = cut(d.motor_t, d.motor_u)
    d.events = [e for e in d.events if a <= e[0] <= b]
    d.fault_windows = [(max(x, a), min(y, b)) for x, y in d.fault_windows if y > a and x < b]
    return d


def _report_data(r: ReplayResult, metrics: dict | None = None, title: str | None = None):
    from companion.replay.report import Obstacle, ReportData

    L, ms = r.log, r.mission
    s = L.state
    t = s.t if s is not None else np.zeros(0)
    p = s.p if s is not None else np.zeros((0, 3))
    d = ReportData(title or f"{Path(L.path).name} · {L.vehicle.type_name}, {L.vehicle.autopilot_name}", L.path, t, p)
    d.warnings = list(L.warnings)
    if ms is not None:
        d.obstacles = [Obstacle(o.x, o.y, o.r_c, o.z_o) for o in ms.obstacles]
        if r.truth:  # the mission's fault schedule is truth only for this companion's own sessions
            sh = r.truth_shift_s
            d.fault_windows = [(w.start_s - sh, min(w.end_s - sh, L.duration_s)) for w in ms.faults.windows]
    aligned = r.planner is not None and r.planner.goal.startswith("the mission")
    if r.planner is not None:
        d.p_ref = r.planner.p_ref
        d.z3 = np.linalg.norm(p - r.planner.p_ref, axis=1)
    if aligned and len(t):
        d.p_target = np.array([ms.target.at(float(x)).p for x in t])
        d.z1 = np.linalg.norm(p - d.p_target, axis=1)
    if r.rerun is not None:
        d.rho_t, d.rho_hat, d.rho_label = r.rerun.t, r.rerun.rho_hat, "ρ̂ (adaptive law, re-run on the recorded inputs)"
        d.z4 = np.interp(t, r.rerun.t, r.rerun.z4) if len(t) else None
    elif r.estimate is not None:
        e = r.estimate
        d.rho_t, d.rho_hat = e.t, e.rho
        d.rho_label = "ρ̂ (passive, absolute)" if e.mode == "absolute" else "relative effectiveness (passive)"
    if d.rho_t is not None and ms is not None and r.truth:
        d.rho_true = np.array([ms.faults.rho(float(x) + r.truth_shift_s) for x in d.rho_t])
    if L.motors is not None:
        d.motor_t, d.motor_u, d.motor_label = L.motors.t, L.motors.u, f"motor command (0..1) from {L.motors.source}"
    d.events = list(L.events)
    if r.planner is not None:
        for c in r.planner.collisions:
            d.events.append((c["t_start_s"], f"collision: inside obstacle {c['obstacle']} (r_c)"))
    d.events.sort()
    link = {"messages by type": L.counts, "messages by sender (system/component)": r.by_sender,
            "damage": {"bad-CRC packets": sum(L.bad_crc.values()), "damaged regions": len(L.damaged),
                       "incomplete last record (bytes)": L.partial_tail}}  # fmt: skip
    d.link = link
    m = {"duration (s)": L.duration_s, "valid messages": L.valid_messages, "estimator": r.estimator_note,
         "mission": r.mission_note}  # fmt: skip
    sm = summary(r)
    for key in ("estimate", "relative"):
        if key in sm:
            m[f"{key}: median of the last third"] = sm[key]["median_last_third"]
            m[f"{key}: weakest motor"] = sm[key]["weakest_motor"]
    if "planner" in sm:
        m["planner: min surface clearance (m)"] = sm["planner"]["min_surface_clearance_m"]
        m["planner: recorded path inside an obstacle"] = len(sm["planner"]["collisions"])
    if "rerun" in sm:
        m["re-run identical to the session"] = sm["rerun"]["identical"]
    if metrics:
        for k, v in metrics.items():
            if k not in ("checks", "link", "fault_windows", "events"):
                m[f"run: {k}"] = v
    d.metrics = m
    return d
