"""In-process mission runner: the companion's controller flying sim_bridge's truth
model in lockstep. No I/O; returns the run's log for the metrics and the plots."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.controller import Controller
from companion.fault_monitor import FaultMonitor
from companion.frames import quat_to_euler
from companion.mission.model import Mission
from companion.state import VehicleState
from companion.wire import decode_commands, decode_state, encode_commands, encode_state
from sim_bridge.engine import SimEngine
from sim_bridge.world import Collision

# Columns of the per-tick log, in order; each name maps to a slice of the array.
LOG_COLUMNS: tuple[tuple[str, int], ...] = (
    ("t", 1),
    ("p", 3),
    ("v", 3),
    ("euler", 3),
    ("p_d", 3),
    ("p_target", 3),
    ("z4", 4),
    ("e", 4),
    ("rho", 4),
    ("rho_hat", 4),
    ("rho_w", 4),  # the wrench estimator's ρ (the published estimate) …
    ("rho_sd", 4),  # … and its standard deviation
    ("dbar_hat", 4),
    ("f_cmd", 4),
    ("f_act", 4),
    ("ctrl_saturated", 1),
    ("plant_saturated", 1),
    ("trapped", 1),
    ("V2", 1),
    ("tick_s", 1),
)


def _slices() -> dict[str, slice]:
    out, i = {}, 0
    for name, n in LOG_COLUMNS:
        out[name] = slice(i, i + n)
        i += n
    return out


SLICES = _slices()


@dataclass
class RunLog:
    data: np.ndarray  # (ticks, columns) per LOG_COLUMNS

    def __getitem__(self, name: str) -> np.ndarray:
        a = self.data[:, SLICES[name]]
        return a[:, 0] if a.shape[1] == 1 else a


@dataclass
class RunResult:
    mission: Mission
    variant: str
    log: RunLog
    collisions: list[Collision]
    ground_impacts: list[tuple[float, float]]  # (t, speed m/s)
    wall_time_s: float
    reanchors: int
    completed: bool = True
    events: list[tuple[float, str]] = field(default_factory=list)
    tlog: str | None = None  # the recorded MAVLink session, when flown over MAVLink
    link: dict | None = None  # link statistics and the simulator's summary, when flown over MAVLink
    interrupted: bool = False  # stopped by SIGINT/SIGTERM before the end


def run_mission(
    mission: Mission,
    variant: str = "improved",
    progress: Callable[..., None] | None = None,
) -> RunResult:
    """Fly `mission` with `variant` in-process; progress(t, duration, new_events) is called
    about once a simulated second. State and commands cross the same wire encoding as over
    MAVLink."""
    ms = mission.variant(variant)
    P = ms.vehicle
    C = ms.controller
    ctrl = Controller(P, C, ms.obstacles)
    sim = SimEngine.for_rate(ms, C.ftc_rate_hz)
    n_ticks = int(round(ms.duration_s * 1e6 / sim.interval_us)) + 1
    rows: list[tuple] = []
    events: list[tuple[float, str]] = []
    trapped_prev = False
    monitor = FaultMonitor()
    next_progress = 1.0
    shown = 0
    perf = time.perf_counter
    t_wall0 = perf()
    for k in range(n_ticks):
        truth = sim.truth()
        st = decode_state(encode_state(sim.measured(truth), sim.time_usec))
        t = st.t
        target = ms.target.at(t)
        t0 = perf()
        step = ctrl.update(st, target)
        tick_s = perf() - t0
        f_cmd = decode_commands(encode_commands(step.f, P), P)
        if step.ref.trapped != trapped_prev:
            events.append((t, "trap detected" if step.ref.trapped else "trap left"))
            trapped_prev = step.ref.trapped
        for _, _, text in monitor.update(t, step.wrench.rho, step.wrench.sd):
            events.append((t, text))
        rho = ms.faults.rho(t)
        plant_sat = False
        if k < n_ticks - 1:
            plant_sat = sim.step(f_cmd).plant_saturated
        rows.append(log_row(t, truth, step, target, rho, f_cmd, sim.state.f, plant_sat, tick_s))
        if progress is not None and t >= next_progress:
            progress(t, ms.duration_s, events[shown:])
            shown = len(events)
            next_progress += 1.0
    wall = perf() - t_wall0
    return finish(ms, variant, rows, sim, events, wall, ctrl.ref.reanchor_count)


def log_row(t, truth: VehicleState | None, step, target, rho, f_cmd, f_act, plant_sat: bool, tick_s: float) -> tuple:
    """One row of the per-tick log, in LOG_COLUMNS order. Without the truth (the companion's
    side of a MAVLink run) its columns are zeros, filled from the simulator's log later."""
    out = step.ftc
    tp = (truth.p, truth.v, quat_to_euler(truth.q)) if truth is not None else _NO_TRUTH
    return (
        t, *tp[0], *tp[1], *tp[2], *step.ref.p_d, *target.p, *out.z4, *out.e, *rho,
        *out.rho_hat, *step.wrench.rho, *step.wrench.sd, *out.dbar_hat, *f_cmd, *f_act,
        float(out.alloc.saturated), float(plant_sat),
        float(step.ref.trapped), out.V2, tick_s,
    )  # fmt: skip


_NO_TRUTH = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def finish(ms: Mission, variant: str, rows, sim: SimEngine, events, wall: float, reanchors: int) -> RunResult:
    for c in sim.world.collisions:
        events.append((c.t, f"collision with obstacle {c.obstacle + 1}"))
    events.sort()
    return RunResult(
        ms, variant, RunLog(np.array(rows, dtype=float)), list(sim.world.collisions), list(sim.impacts), wall,
        reanchors, True, events,
    )  # fmt: skip
