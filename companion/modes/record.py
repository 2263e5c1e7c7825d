"""The record of a run, the same for every path that flies one (in-process, batch, direct mode
over MAVLink): the per-tick log's columns and one row of it, and the result the metrics, plots
and campaigns read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadmodel.frames import quat_to_euler
from quadmodel.mission import Mission
from quadmodel.state import VehicleState
from quadmodel.world import Collision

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
