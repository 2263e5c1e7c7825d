"""The batch runner: N missions flown together, their plants stepped as arrays over
scenarios (sim_bridge/batch.py), each companion its own Controller. Gives each
mission's RunResult, the same as run_mission's for it (tests/test_batch.py)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from companion.mission.model import Mission
from companion.mission.runner import Flight, RunResult
from sim_bridge.batch import BatchPlant
from sim_bridge.engine import SimEngine


def batch_key(ms: Mission) -> tuple:
    """Missions with equal keys can share a batch: one vehicle, physics rate, control rate."""
    return (ms.vehicle, ms.physics_rate_hz, ms.controller.ftc_rate_hz)


def run_batch(
    missions: Sequence[Mission],
    variant: str = "improved",
    progress: Callable[[int, int], None] | None = None,
) -> list[RunResult]:
    """Fly every mission with `variant`; progress(tick, ticks) about once a simulated second.
    Missions may differ in everything but batch_key; a mission that ends early keeps its
    state while the others fly on."""
    mss = [m.variant(variant) for m in missions]
    if len({batch_key(m) for m in mss}) > 1:
        raise ValueError("run_batch: missions differ in vehicle, physics rate or control rate; group them by batch_key")
    flights = [Flight(m, SimEngine.for_rate(m, m.controller.ftc_rate_hz)) for m in mss]
    plant = BatchPlant([f.sim for f in flights])
    ticks = np.array([f.n_ticks for f in flights])
    n_max = int(ticks.max())
    every = max(1, int(round(mss[0].controller.ftc_rate_hz)))
    t_wall0 = time.perf_counter()
    walls = [0.0] * len(flights)
    for k in range(n_max):
        active = ticks > k  # this tick is flown
        cmds = [f.control() if a else [0.0, 0.0, 0.0, 0.0] for f, a in zip(flights, active)]
        stepping = ticks - 1 > k  # and the plant moves after it
        sats = plant.step(cmds, stepping) if stepping.any() else [False] * len(flights)
        for i, f in enumerate(flights):
            if active[i]:
                f.record(sats[i] if stepping[i] else False)
                if not stepping[i]:
                    walls[i] = time.perf_counter() - t_wall0
        if progress is not None and k % every == 0:
            progress(k, n_max)
    return [f.result(variant, w) for f, w in zip(flights, walls)]
