"""The batch runner: N missions flown together, the whole closed loop — sensors, wire
rounding, target, controller, plant — stepped as arrays over scenarios. Each stage is the
single-run source executed over arrays (quadmodel/arraymode.py); only event bookkeeping
(trap flags, the fault monitor, collisions) is per scenario. Gives each mission's
RunResult, the same as run_mission's for it (tests/sim_bridge/test_batch.py), except the timings: one
controller update and one wall clock serve the whole batch, so each log's tick time is the
batch's tick and `batch_scenarios` / `batch_wall_s` say so; compute_metrics reports them under
"batch" (per batch) and not as the scenario's own. RunResult.wall_time_s is the batch's wall
time shared out (÷ N), what a campaign's wall-per-run figure adds up."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np

from companion.estimation.fault_monitor import EventBook
from companion.mission.runner import collision_events
from companion.modes.record import LOG_COLUMNS, RunLog, RunResult, column_slices
from quadmodel.mission import Mission
from sim_bridge.batch import BatchPlant, padded_obstacles

LOG_BLOCK = 64  # ticks of log rows gathered before they are transposed into each scenario's log


def batch_key(ms: Mission) -> tuple:
    """Missions with equal keys can share a batch: one vehicle, physics rate, control rate."""
    return (ms.vehicle, ms.physics_rate_hz, ms.controller.ftc_rate_hz)


def lockstep_key(ms: Mission) -> tuple:
    """What must be equal for missions to fly in one array (within a batch_key): the
    controller's configuration, the noise model and the duration."""
    return (*batch_key(ms), ms.controller, ms.noise, ms.duration_s)


def run_batch(
    missions: Sequence[Mission],
    variant: str = "improved",
    progress: Callable[[int, int], None] | None = None,
    columns: tuple[str, ...] | None = None,
) -> list[RunResult]:
    """Fly every mission with `variant`; progress(ticks done, ticks) about once a simulated
    second. Missions may differ in everything but batch_key (start, target path, obstacles,
    faults, disturbances, seed; duration and gains split them into separate arrays).
    `columns` names the log columns to keep (default all): a log is ~5 MB per 40 s run, and
    fresh memory costs time to map."""
    mss = [m.variant(variant) for m in missions]
    if len({batch_key(m) for m in mss}) > 1:
        raise ValueError("run_batch: missions differ in vehicle, physics rate or control rate; group them by batch_key")
    if mss and mss[0].vehicle.thrust_curve_k != 0.0:
        raise ValueError("run_batch: the batch simulator flies linear thrust curves only (thrust_curve_k = 0)")
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(mss):
        groups.setdefault(lockstep_key(m), []).append(i)
    out: list[RunResult | None] = [None] * len(mss)
    for idx in groups.values():
        for i, r in zip(idx, _fly([mss[i] for i in idx], variant, progress, columns)):
            out[i] = r
    return out  # type: ignore[return-value]


def _fly(mss: list[Mission], variant: str, progress, columns: tuple[str, ...] | None) -> list[RunResult]:
    from quadmodel import arraymode

    A = arraymode.modules()
    ms0, n = mss[0], len(mss)
    P, C = ms0.vehicle, ms0.controller
    steps = max(1, int(round(ms0.physics_rate_hz / C.ftc_rate_hz)))
    interval_us = int(round(steps * 1e6 / ms0.physics_rate_hz))
    n_ticks = int(round(ms0.duration_s * 1e6 / interval_us)) + 1
    plant = BatchPlant(mss, steps)
    ctrl = A.controller.Controller(P, C, padded_obstacles(A, mss))
    sensor = _BatchSensor(A, ms0.noise, [m.seed for m in mss], steps * plant.dt, n_ticks)
    target = _padded_target(A, mss)
    faults = plant.faults
    monitors = _Monitors(A, n)
    books = monitors.books
    trapped_prev = np.zeros(n, dtype=bool)
    # The log, compact (fresh memory is slow to map here): floats per scenario only for the
    # columns that need them; time and tick time once for all, flags as booleans, and ρ(t)
    # and the target's position recomputed from the mission when read.
    wanted = column_slices(columns)
    flat = [name for name, w in LOG_COLUMNS for _ in range(w)]
    euler = None if "euler" in wanted else (0.0, 0.0, 0.0)  # not kept: not computed
    slices = column_slices(tuple(c for c in wanted if c not in DERIVED))
    keep = [j for j, name in enumerate(flat) if name in slices]  # entries of log_row's row kept
    flag_names = [c for c in FLAGS if c in wanted]
    flag_at = [flat.index(c) for c in flag_names]
    log = np.empty((n, n_ticks, len(keep)))  # each scenario's log contiguous, for its metrics
    block = np.empty((LOG_BLOCK, len(keep), n))  # rows as written, one tick contiguous
    flags = np.empty((len(flag_names), n_ticks, n), dtype=bool)
    t_col, tick_col = np.empty(n_ticks), np.empty(n_ticks)
    VS = A.state.VehicleState
    every = max(1, int(round(C.ftc_rate_hz)))
    t_wall0 = time.perf_counter()
    with np.errstate(all="ignore"):  # the side of a where() not taken may divide by zero
        for k in range(n_ticks):
            us = k * interval_us
            x = plant.x
            truth = VS(us * 1e-6, (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]),
                       (x[10], x[11], x[12]))  # fmt: skip
            st = A.wire.decode_state(A.wire.encode_state(sensor.measure(truth), us))
            t = st.t
            tgt = target.at(t)
            t0 = time.perf_counter()
            step = ctrl.update(st, tgt)
            tick_s = time.perf_counter() - t0  # the whole batch's update
            f_cmd = A.wire.decode_commands(A.wire.encode_commands(step.f, P), P)
            trapped = np.broadcast_to(np.asarray(step.ref.trapped, dtype=bool), (n,))
            for i in np.flatnonzero(trapped != trapped_prev).tolist():  # where the flag changed
                books[i].trap(t, bool(trapped[i]))
            trapped_prev = trapped.copy()
            monitors.update(t, step.wrench)
            rho = faults.rho(t)
            sat = plant.step(f_cmd) if k < n_ticks - 1 else False
            row = A.record.log_row(t, truth, step, tgt, rho, f_cmd, plant.f, sat, tick_s, euler)
            log_k = block[k % LOG_BLOCK]
            for c, j in enumerate(keep):
                log_k[c] = row[j]
            for c, j in enumerate(flag_at):
                flags[c, k] = row[j]
            t_col[k], tick_col[k] = t, tick_s
            if k % LOG_BLOCK == LOG_BLOCK - 1 or k == n_ticks - 1:  # transposed a block at a time
                k0 = k - k % LOG_BLOCK
                log[:, k0 : k + 1, :] = block[: k + 1 - k0].transpose(2, 0, 1)
            if progress is not None and k % every == 0:
                progress(k, n_ticks)
    batch_wall = time.perf_counter() - t_wall0
    wall = batch_wall / n
    reanchors = np.broadcast_to(np.asarray(ctrl.ref.reanchor_count), (n,))
    out = []
    for i, m in enumerate(mss):
        world = plant.worlds[i]
        ev = books[i].events + collision_events(world.collisions)
        ev.sort()
        extra: dict = {"t": t_col, "tick_s": tick_col}
        for c, name in enumerate(flag_names):
            extra[name] = partial(_as_float, flags[c, :, i])
        extra["rho"] = partial(_rho_column, A, m, t_col)
        extra["p_target"] = partial(_target_column, A, m, t_col)
        log_i = RunLog(log[i], slices, {c: v for c, v in extra.items() if c in wanted})
        log_i.extra.update(batch_scenarios=n, batch_wall_s=batch_wall)  # not columns: the batch's figures
        out.append(RunResult(m, variant, log_i, list(world.collisions), plant.impacts[i], wall, int(reanchors[i]),
                             True, ev))  # fmt: skip
    return out


# Columns a batch does not keep as floats per scenario (see _fly).
FLAGS = ("ctrl_saturated", "plant_saturated", "trapped")
DERIVED = ("t", "tick_s", "rho", "p_target", *FLAGS)


def _as_float(a: np.ndarray) -> np.ndarray:
    return a.astype(np.float64)


def _rho_column(A, m: Mission, t: np.ndarray) -> np.ndarray:
    """ρ(t) at the log's times: faults.rho, the single run's source, over the time array."""
    r = A.faults.FaultSchedule(m.faults.windows).rho(t)
    return np.column_stack(np.broadcast_arrays(*r, t)[:4])


def _target_column(A, m: Mission, t: np.ndarray) -> np.ndarray:
    """The target's position at the log's times (TargetPath.at over the time array)."""
    path = m.target
    p = A.target.TargetPath(path.start, path.height_m, path.segments).at(t).p
    return np.column_stack(np.broadcast_arrays(*p))


class _Monitors:
    """One EventBook (its FaultMonitor) per scenario, called only where its update can do
    something: where some motor meets its rule's condition (fault_monitor.motor_condition,
    over the arrays) or holds a pending start. Elsewhere update() would change nothing and
    report nothing, so the events are the single run's. The monitors' own state is mirrored
    into arrays after each call."""

    def __init__(self, A, n: int) -> None:
        self.books = [EventBook() for _ in range(n)]
        m = self.books[0].monitor
        self.threshold, self.margin = m.threshold, m.margin
        self.condition = A.fault_monitor.motor_condition  # the rule's source, over arrays
        self.faulty = np.zeros((4, n), dtype=bool)  # motor i of scenario k reported
        self.pending = np.zeros((4, n), dtype=bool)  # … or its hold time running

    def update(self, t: float, we) -> None:
        n = self.faulty.shape[1]
        R = np.array(np.broadcast_arrays(*we.rho, np.zeros(n)))[:4]
        S = np.array(np.broadcast_arrays(*we.sd, np.zeros(n)))[:4]
        cond = self.condition(self.faulty, R, S, self.threshold, self.margin)
        todo = np.flatnonzero((cond | self.pending).any(axis=0))
        for k in todo.tolist():
            book = self.books[k]
            book.faults(t, R[:, k].tolist(), S[:, k].tolist())
            mon = book.monitor
            for i in range(4):
                self.faulty[i, k] = i in mon.faulty
                self.pending[i, k] = mon.pending(i)


class _BatchSensor:
    """quadmodel/sensors.py's NoisySensor over arrays, each scenario drawing from its own
    seeded generator in the single run's block order."""

    def __init__(self, A, model, seeds: list[int], dt: float, n_draws: int) -> None:
        cls = A.sensors.NoisySensor
        self.s = s = cls(model, 0, dt)
        self.rngs = [np.random.default_rng(seed) for seed in seeds]
        self.block = s.block
        self._left = n_draws  # draws still to come: the last block is drawn only as far as it is used
        self._buf = np.empty((len(seeds), 0, 12))
        self._i = 0
        s._white = self._white  # the only difference: where the white noise comes from

    def _white(self) -> list:
        if self._i >= self._buf.shape[1]:  # each scenario's next block, as its single run draws it
            rows = max(1, min(self.block, self._left))
            self._buf = np.empty((len(self.rngs), rows, 12))
            for r, b in zip(self.rngs, self._buf):
                r.standard_normal(out=b)  # the same values as the single run's first `rows` rows
            self._left -= rows
            self._i = 0
        w = np.ascontiguousarray(self._buf[:, self._i, :].T)
        self._i += 1
        return list(w)

    def measure(self, truth):
        return self.s.measure(truth)


def _padded_target(A, mss: list[Mission]):
    """One TargetPath over arrays: segment slot j holds each path's j-th segment (padding
    after a path's last, open-ended segment is never reached)."""
    n_seg = max(len(m.target.segments) for m in mss)
    segs = []
    for j in range(n_seg):
        got = [m.target.segments[j] if j < len(m.target.segments) else None for m in mss]
        vx = np.array([s.velocity[0] if s else 0.0 for s in got])
        vy = np.array([s.velocity[1] if s else 0.0 for s in got])
        segs.append(A.target.Segment(np.array([s.until_s if s else np.inf for s in got]), (vx, vy)))
    start = (np.array([m.target.start[0] for m in mss]), np.array([m.target.start[1] for m in mss]))
    return A.target.TargetPath(start, np.array([m.target.height_m for m in mss]), tuple(segs))
