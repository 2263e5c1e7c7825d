"""N scenarios' truth models stepped together (issue #6's batch simulator): the rigid-body
state is held as arrays over scenarios and integrated with the very source of
sim_bridge/dynamics.py — `rk4_free`, `deriv`, `_inputs` — executed over numpy arrays.

The per-scenario parts that branch stay scalar and reuse the single-run code: motor
clipping, ρ(t) and the disturbance schedule, the ground plane (only for the scenarios
that reached z ≤ 0 in a step) and the collision test (only for scenarios near an
obstacle). Each SimEngine keeps its own sensors, world and clock, so a batch of N gives
the trajectories of N single runs.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from companion import fastpath
from sim_bridge.dynamics import NO_DISTURBANCE, PlantState
from sim_bridge.engine import SimEngine

# `math` for the source copy: sqrt over arrays (IEEE, so the same bits as math.sqrt);
# exp only ever sees the scalar dt/τ.
_ARRAY_MATH = SimpleNamespace(sqrt=np.sqrt, exp=math.exp)


def _array_dynamics():
    src = fastpath.source_module("sim_bridge.dynamics")
    src.math = _ARRAY_MATH
    src.max = np.maximum  # disturbance_body_rates' guard, elementwise
    return src


class BatchPlant:
    """Steps the plants of `engines` (same vehicle parameters, physics rate and control
    interval) one control interval at a time, in place."""

    def __init__(self, engines: list[SimEngine]) -> None:
        if not engines:
            raise ValueError("a batch needs at least one scenario")
        e0 = engines[0]
        for e in engines:
            if e.mission.vehicle != e0.mission.vehicle:
                raise ValueError("a batch needs one vehicle: group scenarios by vehicle parameters")
            if (e.dt_phys, e.interval_steps) != (e0.dt_phys, e0.interval_steps):
                raise ValueError("a batch needs one physics rate and control interval")
        self.engines = engines
        self.n = len(engines)
        self.plant = _array_dynamics().QuadrotorPlant(e0.mission.vehicle)  # interpreted, over arrays
        self.scalar = e0.plant  # the single-run plant: clipping and the ground plane
        self.dt = e0.dt_phys
        self.steps = e0.interval_steps
        self.lagless = e0.mission.vehicle.motor_tau <= 0.0
        self._no_dist = all(not e.mission.disturbances.windows for e in engines)
        self.X = np.array([e.state.x for e in engines], dtype=float).T.copy()  # (13, N)
        self.F = np.array([e.state.f for e in engines], dtype=float).T.copy()  # (4, N)
        self.landed = np.array([e.state.landed for e in engines], dtype=bool)
        self.k = e0.k  # control intervals done (all scenarios in lockstep)
        # ρ_i(t) is piecewise constant: it can only change at a window's start or end
        self._edges = sorted({b for e in engines for w in e.mission.faults.windows for b in (w.start_s, w.end_s)})
        self._next_edge = 0
        self._R: tuple[np.ndarray, ...] | None = None

    def _rho(self, t: float) -> tuple[np.ndarray, ...]:
        """ρ(t) of every scenario; re-evaluated only when t passed a window's start or end."""
        i = self._next_edge
        edges = self._edges
        if self._R is None or (i < len(edges) and edges[i] <= t):
            while i < len(edges) and edges[i] <= t:
                i += 1
            self._next_edge = i
            R = np.array([e.mission.faults.rho(t) for e in self.engines], dtype=float).T
            self._R = (R[0], R[1], R[2], R[3])
        return self._R

    def _dist(self, t: float):
        if self._no_dist:
            return NO_DISTURBANCE
        ds = [e.mission.disturbances.at(t) for e in self.engines]
        D = np.array([d.D for d in ds], dtype=float).T
        Fo = np.array([d.force for d in ds], dtype=float).T
        To = np.array([d.torque for d in ds], dtype=float).T
        return SimpleNamespace(D=(D[0], D[1], D[2], D[3]), force=(Fo[0], Fo[1], Fo[2]), torque=(To[0], To[1], To[2]))

    def step(self, thrusts: list[list[float]], active: np.ndarray | None = None) -> list[bool]:
        """Hold each scenario's motor setpoints (N) for one control interval. Returns, per
        scenario, whether a command was clipped. `active` masks scenarios that still fly
        (the others keep their state)."""
        clipped = [self.scalar.clip(f) for f in thrusts]
        C = np.array([c for c, _ in clipped], dtype=float).T
        Cl = [C[0], C[1], C[2], C[3]]
        X, F, dt, n = self.X, self.F, self.dt, self.steps
        engines = self.engines
        # the collision test only where a cylinder is within reach this interval (as the single run)
        reach = 2.0 * np.sqrt(X[3] * X[3] + X[4] * X[4] + X[5] * X[5]) * (n * dt) + 0.1
        xs0 = X.T.tolist()
        rl = reach.tolist()
        near = [i for i, e in enumerate(engines)
                if (active is None or active[i]) and e.world.near(xs0[i], rl[i])]  # fmt: skip
        x_rows = [X[j] for j in range(13)]
        f_rows = [F[j] for j in range(4)]
        landed = self.landed
        k0 = self.k * n
        for j in range(n):
            t = (k0 + j) * dt
            ks = self.plant._inputs(x_rows, f_rows, Cl, dt, self._rho(t), self._dist(t))
            xn, fn = self.plant.rk4_free(x_rows, f_rows, Cl, dt, ks[0], ks[1], ks[2], ks[3])
            Xn = np.array(xn)
            Fn = np.array(fn) if not self.lagless else C.copy()
            ground = Xn[2] <= 0.0
            new_landed = np.zeros(self.n, dtype=bool)
            idx = np.flatnonzero(ground)
            if len(idx):  # the ground plane, scalar, only where a step ended at z ≤ 0
                xs_new, fs_new = Xn[:, idx].T.tolist(), Fn[:, idx].T.tolist()
                xs_old = np.array(x_rows)[:, idx].T.tolist()
                out = []
                for j_, i in enumerate(idx.tolist()):
                    xi, _, li, impact = self.scalar.ground(xs_new[j_], fs_new[j_], xs_old[j_], bool(landed[i]))
                    out.append(xi)
                    new_landed[i] = li
                    if impact > 0.0:
                        engines[i].impacts.append((t + dt, impact))
                Xn[:, idx] = np.array(out).T
            if active is not None and not active.all():
                Xn[:, ~active] = np.array(x_rows)[:, ~active]
                Fn[:, ~active] = np.array(f_rows)[:, ~active]
                new_landed[~active] = landed[~active]
            landed = new_landed
            x_rows = [Xn[r] for r in range(13)]
            f_rows = [Fn[r] for r in range(4)]
            for i in near:
                engines[i].world.check(t + dt, Xn[:, i].tolist())
        self.X = np.array(x_rows)
        self.F = np.array(f_rows)
        self.landed = landed
        self.k += 1
        xs, fs = self.X.T.tolist(), self.F.T.tolist()
        for i, e in enumerate(engines):
            if active is None or active[i]:
                e.state = PlantState(xs[i], fs[i], bool(landed[i]))
                e.k += 1
        return [sat for _, sat in clipped]
