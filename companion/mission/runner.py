"""In-process mission runner: the companion's controller flying sim_bridge's truth
model in lockstep. No I/O; returns the run's log for the metrics and the plots."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from companion.control.controller import Controller
from companion.estimation.fault_monitor import EventBook
from companion.modes.record import RunLog, RunResult, log_row
from mavio.wire import decode_commands, decode_state, encode_commands, encode_state
from quadmodel.mission import Mission
from quadmodel.world import Collision
from sim_bridge.engine import SimEngine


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
