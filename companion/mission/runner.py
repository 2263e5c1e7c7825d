"""In-process mission runner: the companion's controller flying sim_bridge's truth
model in lockstep. No I/O; returns the run's log for the metrics and the plots."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.controller import Controller
from companion.fault_monitor import EventBook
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


def column_slices(names: tuple[str, ...] | None = None) -> dict[str, slice]:
    """Where each log column lies in a row holding `names` (default: all of LOG_COLUMNS), in
    LOG_COLUMNS order."""
    out, i = {}, 0
    for name, n in LOG_COLUMNS:
        if names is None or name in names:
            out[name] = slice(i, i + n)
            i += n
    return out


SLICES = column_slices()


@dataclass
class RunLog:
    data: np.ndarray  # (ticks, columns) per LOG_COLUMNS, or the subset `slices` names
    slices: dict[str, slice] = field(default_factory=lambda: SLICES)
    # columns kept outside `data` (the batch runner's compact logs): an array, or a function
    # that computes it (a column that follows from the mission and the time)
    extra: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        x = self.extra.get(name)
        if x is not None:
            return x() if callable(x) else x
        try:
            a = self.data[:, self.slices[name]]
        except KeyError:
            have = ", ".join([*self.slices, *self.extra])
            raise KeyError(f"log column {name!r} was not recorded (this log has {have})") from None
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


class Flight:
    """One scenario's companion side and bookkeeping around a SimEngine, one tick at a time
    (the batch runner, companion/mission/batch_runner.py, does the same over arrays)."""

    def __init__(self, ms: Mission, sim: SimEngine) -> None:
        self.ms = ms
        self.sim = sim
        self.ctrl = Controller(ms.vehicle, ms.controller, ms.obstacles)
        self.n_ticks = int(round(ms.duration_s * 1e6 / sim.interval_us)) + 1
        self.rows: list[tuple] = []
        self.book = EventBook()
        self.events: list[tuple[float, str]] = self.book.events
        self._tick: tuple = ()

    def control(self) -> list[float]:
        """The companion's tick on the simulator's state now: the motor commands (N) as
        they come off the wire."""
        ms, sim, ctrl = self.ms, self.sim, self.ctrl
        truth = sim.truth()
        st = decode_state(encode_state(sim.measured(truth), sim.time_usec))
        t = st.t
        target = ms.target.at(t)
        t0 = time.perf_counter()
        step = ctrl.update(st, target)
        tick_s = time.perf_counter() - t0
        f_cmd = decode_commands(encode_commands(step.f, ms.vehicle), ms.vehicle)
        self.book.trap(t, step.ref.trapped)
        self.book.faults(t, step.wrench.rho, step.wrench.sd)
        self._tick = (t, truth, step, target, ms.faults.rho(t), f_cmd, tick_s)
        return f_cmd

    def record(self, plant_sat: bool) -> float:
        """Log the tick after the plant moved (or did not, on the last tick). Returns its time."""
        t, truth, step, target, rho, f_cmd, tick_s = self._tick
        self.rows.append(log_row(t, truth, step, target, rho, f_cmd, self.sim.state.f,
                                 plant_sat, tick_s))  # fmt: skip
        return t

    def result(self, variant: str, wall: float) -> RunResult:
        return finish(self.ms, variant, self.rows, self.sim, self.events, wall, self.ctrl.ref.reanchor_count)


def run_mission(
    mission: Mission,
    variant: str = "improved",
    progress: Callable[..., None] | None = None,
) -> RunResult:
    """Fly `mission` with `variant` in-process; progress(t, duration, new_events) is called
    about once a simulated second. State and commands cross the same wire encoding as over
    MAVLink."""
    ms = mission.variant(variant)
    sim = SimEngine.for_rate(ms, ms.controller.ftc_rate_hz)
    fl = Flight(ms, sim)
    n_ticks = fl.n_ticks
    next_progress = 1.0
    shown = 0
    t_wall0 = time.perf_counter()
    for k in range(n_ticks):
        f_cmd = fl.control()
        plant_sat = False
        if k < n_ticks - 1:
            plant_sat = sim.step(f_cmd).plant_saturated
        t = fl.record(plant_sat)
        if progress is not None and t >= next_progress:
            progress(t, ms.duration_s, fl.events[shown:])
            shown = len(fl.events)
            next_progress += 1.0
    return fl.result(variant, time.perf_counter() - t_wall0)


def log_row(t, truth: VehicleState | None, step, target, rho, f_cmd, f_act, plant_sat: bool, tick_s: float,
            euler: tuple[float, float, float] | None = None) -> tuple:  # fmt: skip
    """One row of the per-tick log, in LOG_COLUMNS order. Without the truth (the companion's
    side of a MAVLink run) its columns are zeros, filled from the simulator's log later.
    Over arrays (the batch runner) each entry is a column over scenarios; `euler` stands in
    for the truth's Euler angles where a caller does not keep them."""
    out = step.ftc
    tp = (truth.p, truth.v, quat_to_euler(truth.q) if euler is None else euler) if truth is not None else _NO_TRUTH
    return (
        t, *tp[0], *tp[1], *tp[2], *step.ref.p_d, *target.p, *out.z4, *out.e, *rho,
        *out.rho_hat, *step.wrench.rho, *step.wrench.sd, *out.dbar_hat, *f_cmd, *f_act,
        out.alloc.saturated * 1.0, plant_sat * 1.0,
        step.ref.trapped * 1.0, out.V2, tick_s,
    )  # fmt: skip


_NO_TRUTH = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def collision_events(collisions: list[Collision]) -> list[tuple[float, str]]:
    """Each collision as the event every runner lists (in-process, batch, over UDP)."""
    return [(c.t, f"collision with obstacle {c.obstacle + 1}") for c in collisions]


def finish(ms: Mission, variant: str, rows, sim: SimEngine, events, wall: float, reanchors: int) -> RunResult:
    events += collision_events(sim.world.collisions)
    events.sort()
    return RunResult(
        ms, variant, RunLog(np.array(rows, dtype=float)), list(sim.world.collisions), list(sim.impacts), wall,
        reanchors, True, events,
    )  # fmt: skip
