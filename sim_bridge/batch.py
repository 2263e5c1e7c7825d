"""N scenarios' truth models stepped together (issue #6's batch simulator): every value
that is one float per scenario is an array over scenarios, and the physics is the very
source of quadmodel/dynamics.py and faults.py run over those arrays (quadmodel/arraymode.py).

Per-scenario schedules (faults, disturbances) and obstacle fields are padded to a common
shape with entries that never act (windows that never open, cylinders far away), so the
arrays line up. Only bookkeeping stays per scenario: a ground impact or a collision is
recorded for the scenarios it happened to, with the single-run World.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from quadmodel import arraymode
from quadmodel.dynamics import PlantState
from quadmodel.mission import Mission
from quadmodel.world import World, cylinder

INF = math.inf


def _col(values: Sequence[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def padded_faults(A, mss: Sequence[Mission]):
    """One FaultSchedule over arrays: window slot j holds each scenario's j-th window (a
    window that never opens where a scenario has fewer); the last open window still wins."""
    n = max((len(m.faults.windows) for m in mss), default=0)
    ws = []
    for j in range(n):
        got = [m.faults.windows[j] if j < len(m.faults.windows) else None for m in mss]
        ws.append(A.faults.FaultWindow(
            _col([w.start_s if w else INF for w in got]), _col([w.end_s if w else INF for w in got]),
            tuple(_col([w.rho[i] if w else 1.0 for w in got]) for i in range(4)),
        ))  # fmt: skip
    return A.faults.FaultSchedule(tuple(ws))


def padded_disturbances(A, mss: Sequence[Mission]):
    """One DisturbanceSchedule over arrays, slots per kind in each scenario's own order."""
    ws = []
    for kind, width in (("paper", 4), ("force", 3), ("torque", 3)):
        per = [[w for w in m.disturbances.windows if w.kind == kind] for m in mss]
        for j in range(max((len(p) for p in per), default=0)):
            got = [p[j] if j < len(p) else None for p in per]
            bias = any(w is not None and w.bias for w in got)
            ws.append(A.faults.DisturbanceWindow(
                kind, _col([w.start_s if w else INF for w in got]), _col([w.end_s if w else INF for w in got]),
                tuple(_col([w.amplitude[i] if w else 0.0 for w in got]) for i in range(width)),
                _col([w.omega_rad_s if w else 0.0 for w in got]), _col([w.phase_rad if w else 0.0 for w in got]),
                tuple(_col([w.bias[i] if w and w.bias else 0.0 for w in got]) for i in range(width)) if bias else (),
            ))  # fmt: skip
    return A.faults.DisturbanceSchedule(tuple(ws))


# A cylinder that never acts: far outside every field, below the ground.
_FAR = (1e6, 1e6, -1.0, 1.0, 0.5)


def padded_obstacles(A, mss: Sequence[Mission]) -> tuple:
    """Obstacle slot j holds each scenario's j-th obstacle (one that never acts where a
    scenario has fewer): the fields sum over slots in each scenario's own order."""
    n = max((len(m.obstacles) for m in mss), default=0)
    out = []
    for j in range(n):
        got = [_FAR if j >= len(m.obstacles) else _shape(m.obstacles[j]) for m in mss]
        out.append(A.world.Obstacle(*(_col(c) for c in zip(*got))))
    return tuple(out)


def _shape(o) -> tuple[float, float, float, float, float]:
    return (o.x, o.y, o.z_o, o.r_p, o.r_c)


class BatchPlant:
    """The truth models of N scenarios (one vehicle, physics rate and control interval),
    advanced one control interval at a time."""

    def __init__(self, mss: Sequence[Mission], interval_steps: int) -> None:
        if not mss:
            raise ValueError("a batch needs at least one scenario")
        A = self.A = arraymode.modules()
        self.n = len(mss)
        P = mss[0].vehicle
        self.plant = A.dynamics.QuadrotorPlant(P)
        self.dt = 1.0 / mss[0].physics_rate_hz
        self.steps = interval_steps
        rest = [PlantState.at_rest(m.start) for m in mss]
        self.x = [_col([s.x[i] for s in rest]) for i in range(13)]
        self.f = [_col([s.f[i] for s in rest]) for i in range(4)]
        self.landed = np.array([s.landed for s in rest])
        self.faults = padded_faults(A, mss)
        self.dists = padded_disturbances(A, mss)
        self.worlds = [World(m.obstacles) for m in mss]
        self.impacts: list[list[tuple[float, float]]] = [[] for _ in mss]
        n_ob = max((len(m.obstacles) for m in mss), default=0)
        self._cyl = []  # (x, y, z_o, r_c²) per obstacle slot; a padding cylinder is never entered
        for j in range(n_ob):
            got = [(1e6, 1e6, -INF, 0.0) if j >= len(m.obstacles) else cylinder(m.obstacles[j]) for m in mss]
            self._cyl.append(tuple(_col(c) for c in zip(*got)))
        self._inside = np.zeros(self.n, dtype=bool)  # some World has a cylinder entered
        self.k = 0  # control intervals done

    def step(self, thrusts: list) -> np.ndarray:
        """Hold each scenario's motor setpoints (N, arrays over scenarios) for one control
        interval (quadmodel/dynamics.py's advance, over arrays). Returns where a command was clipped."""
        plant, dt, where = self.plant, self.dt, np.where
        c, sat = plant.clip(thrusts)
        x, f, landed = self.x, self.f, self.landed
        k0 = self.k * self.steps
        # the collision test only in intervals where some cylinder is within reach (World.may_enter's
        # test, over the arrays)
        W = self.A.world
        reach = W.reach_m(x[3], x[4], x[5], self.steps, dt)
        near = self._inside.copy()
        for cyl in self._cyl:
            near |= W.within(cyl, x[0], x[1], x[2], reach)
        check = bool(near.any())
        for j in range(self.steps):
            t = (k0 + j) * dt
            ks = plant._inputs(x, f, c, dt, self.faults.rho(t), self.dists.at(t))
            xn, fn = plant.rk4_free(x, f, c, dt, ks[0], ks[1], ks[2], ks[3])
            down = xn[2] <= 0.0
            if down.any():  # the ground plane where a step ended at z ≤ 0
                xg, _, lg, impact = plant.ground(xn, fn, x, landed, dt)
                xn = [where(down, a, b) for a, b in zip(xg, xn)]
                landed = down & lg
                for i in np.flatnonzero(down & (impact > 0.0)).tolist():
                    self.impacts[i].append((t + dt, float(impact[i])))
            else:
                landed = np.zeros(self.n, dtype=bool)
            x, f = xn, fn
            if check:
                self._collisions(t + dt, x)
        self.x, self.f, self.landed = x, f, landed
        self.k += 1
        return np.asarray(sat)

    def _collisions(self, t: float, x: list) -> None:
        """World.check where a scenario is inside a collision cylinder or just left one."""
        px, py, pz = x[0], x[1], x[2]
        hit = self._inside.copy()
        for cyl in self._cyl:
            hit |= self.A.world.inside(cyl, px, py, pz)  # World.check's test, over the arrays
        if not hit.any():
            return
        for i in np.flatnonzero(hit).tolist():
            self._inside[i] = self.worlds[i].check(t, (float(px[i]), float(py[i]), float(pz[i])))
