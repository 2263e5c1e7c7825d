"""Per-flight estimates for replay: what one armed flight says about each motor, with its
σ and sample count, or why it says nothing; whether a vehicle model fits a foreign log
before it is allowed to judge; and the live (offboard) estimator re-run on an autopilot
session. Pure: arrays in, numbers and sentences out."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.logs.flightlog import Boot, Flight, FlightLog, MotorSeries, StateSeries, flights_from_events
from companion.replay.passive import (
    PassiveEstimate,
    _rotate_e3,
    _smooth,
    steady_mask,
    thrust_from_command,
)
from quadmodel.vehicle import VehicleParams, full_scale_thrust

FAULT_THRESHOLD = 0.85  # companion.estimation.fault_monitor.FaultMonitor's
# a vehicle model fits when the thrust it predicts for the recorded commands over steady
# flight carries the measured weight within these bounds (a single motor at ρ = 0.6 gives
# 0.86: the others do not push harder, the weak one does)
FIT_RATIO = (0.75, 1.2)
FIT_RESIDUAL = 0.25  # and the per-sample thrust balance's median relative residual below this


@dataclass
class MotorEstimate:
    """One flight's estimate of each motor (None where it says nothing, and why)."""

    mode: str  # "absolute" | "relative"
    flight: int
    rho: list[float] | None = None
    sd: list[float] | None = None  # σ of each ρ (the standard error of the median over windows)
    windows: int = 0  # independent windows the estimate rests on
    samples: int = 0  # samples inside them
    weakest: int | None = None  # 1-based, only where it is significantly the weakest
    rho_end: list[float] | None = None  # over the flight's last third of windows, where it differs (a change)
    sd_end: list[float] | None = None
    why_empty: str = ""
    note: str = ""

    def as_dict(self) -> dict:
        def r4(v):
            return None if v is None else [round(x, 4) for x in v]

        return {"mode": self.mode, "flight": self.flight, "rho": r4(self.rho), "sd": r4(self.sd),
                "windows": self.windows, "samples": self.samples, "weakest_motor": self.weakest,
                "why_empty": self.why_empty or None, "note": self.note, "rho_last_third": r4(self.rho_end),
                "sd_last_third": r4(self.sd_end)}  # fmt: skip


def ensure_boots(log: FlightLog) -> None:
    """A log whose reader found no clock restarts (a ULog) is one boot over its data."""
    if log.boots:
        return
    ends = [s.t[[0, -1]] for s in (log.state, log.motors) if s is not None and len(s.t)]
    if not ends:
        return
    a, b = float(min(e[0] for e in ends)), float(max(e[1] for e in ends))
    log.boots = [Boot(1, a, b, a, b, 0 if log.state is None else len(log.state))]
    log.flights = flights_from_events(log.events, log.boots, any(t in ("armed", "disarmed") for _, t in log.events))


def significant_weakest(rho: list[float], sd: list[float]) -> int | None:
    """The 1-based weakest motor, only if it is below the next weakest by more than 2σ of the
    difference (and by at least 0.02)."""
    order = np.argsort(rho)
    a, b = int(order[0]), int(order[1])
    diff = rho[b] - rho[a]
    return a + 1 if diff > max(0.02, 2.0 * math.hypot(sd[a], sd[b])) else None


def _blocks(t: np.ndarray, window_s: float, t0: float, t1: float) -> list[np.ndarray]:
    """Indices of the samples in consecutive, non-overlapping windows of [t0, t1]."""
    edges = np.arange(t0, t1 + window_s, window_s)
    idx = np.searchsorted(t, edges)
    return [np.arange(a, b) for a, b in zip(idx[:-1], idx[1:]) if b > a]


def _summarise(vals: np.ndarray) -> tuple[list[float], list[float]]:
    """Median and its standard error (1.2533 σ/√k) per column of k window values."""
    med = np.median(vals, axis=0)
    k = len(vals)
    sd = 1.2533 * np.std(vals, axis=0, ddof=1) / math.sqrt(k) if k > 1 else np.full(vals.shape[1], np.nan)
    return [float(x) for x in med], [float(x) for x in sd]


def _changed(out: MotorEstimate, vals: np.ndarray) -> None:
    """Where the flight's last third of windows differs from its whole by more than 3σ of both
    (a fault mid-flight), give that too, and judge the weakest on it."""
    k = len(vals)
    if k < 9:
        return
    end = vals[k - k // 3 :]
    r, sd = _summarise(end)
    d = np.abs(np.array(r) - np.array(out.rho))
    lim = 3.0 * np.hypot(np.nan_to_num(sd), np.nan_to_num(out.sd or [0.0] * len(r)))
    if np.any((d > lim) & (d > 0.02)):
        out.rho_end, out.sd_end = r, sd
        out.weakest = significant_weakest(r, [0.0 if math.isnan(x) else x for x in sd])


def relative_for_flight(motors: MotorSeries, state: StateSeries | None, fl: Flight, thrust_curve_k: float,
                        window_s: float = 2.0, min_command: float = 0.15) -> MotorEstimate:  # fmt: skip
    """ρ_rel over one flight: min_j f_j / f_i of the median commands over all its steady samples,
    σ from the spread of the same ratio over its 2 s windows."""
    out = MotorEstimate("relative", fl.index)
    t = motors.t
    sel = (t >= fl.t_start) & (t <= fl.t_end)
    if not sel.any():
        out.why_empty = "no motor outputs during this flight"
        return out
    n = min(4, motors.u.shape[1])
    u = motors.u[sel, :n]
    ts = t[sel]
    steady = np.all(u > min_command, axis=1) & steady_mask(state, ts)
    if steady.sum() < 6:
        out.why_empty = (f"{int(steady.sum())} samples of steady flight with every motor above {min_command:g} "
                         "(need 6)")  # fmt: skip
        return out
    f = thrust_from_command(u[steady], 1.0, thrust_curve_k)
    tt = ts[steady]
    med = np.median(f, axis=0)
    out.rho = [float(x) for x in med.min() / med]
    vals = []
    for ix in _blocks(tt, window_s, fl.t_start, fl.t_end):
        if len(ix) >= 3:
            m = np.median(f[ix], axis=0)
            if np.all(m > 0):
                vals.append(m.min() / m)
    out.samples, out.windows = int(len(tt)), len(vals)
    if len(vals) >= 2:
        out.sd = _summarise(np.array(vals))[1]
    else:
        out.sd = [math.nan] * n
    out.weakest = significant_weakest(out.rho, [0.0 if math.isnan(s) else s for s in out.sd]) if len(vals) >= 3 \
        else None  # fmt: skip
    if vals:
        _changed(out, np.array(vals))
    out.note = (f"median commands over {len(tt)} steady samples, σ from {len(vals)} windows of {window_s:g} s; "
                "1 is the strongest motor, not necessarily a healthy one")  # fmt: skip
    return out


def absolute_for_flight(est: PassiveEstimate, state: StateSeries, fl: Flight, window_s: float = 1.0,
                        min_per_window: int = 8) -> MotorEstimate:  # fmt: skip
    """The absolute (wrench-balance) estimate over one flight: its 1 s windows that do not
    overlap, their median and its σ; empty with the reason where no window was solvable."""
    out = MotorEstimate("absolute", fl.index)
    t = state.t
    sel = (t >= fl.t_start) & (t <= fl.t_end)
    if sel.sum() < 2:
        out.why_empty = f"{int(sel.sum())} state samples in this flight"
        return out
    per_win = float(np.median(np.diff(t[sel]))) if sel.sum() > 1 else 0.0
    per_win = window_s / per_win if per_win > 0 else 0.0
    vals = []
    n_samp = 0
    for ix in _blocks(t, window_s, fl.t_start, fl.t_end):
        k = ix[-1]
        if np.all(np.isfinite(est.rho[k])):
            vals.append(est.rho[k])
            n_samp += len(ix)
    if not vals:
        few = per_win < min_per_window
        out.why_empty = (f"{'too few state samples per' if few else 'no solvable'} {window_s:g} s window: about "
                         f"{per_win:.0f} state samples per window (the wrench balance needs ≥ {min_per_window} with "
                         "every motor above 10 % of hover)")  # fmt: skip
        return out
    arr = np.array(vals)
    out.rho, out.sd = _summarise(arr)
    out.windows, out.samples = len(vals), n_samp
    if len(vals) >= 3:
        out.weakest = significant_weakest(out.rho, [0.0 if math.isnan(s) else s for s in out.sd])
    _changed(out, arr)
    out.note = f"median of {len(vals)} non-overlapping {window_s:g} s windows ({n_samp} samples)"
    return out


@dataclass
class ModelFit:
    fits: bool
    note: str
    thrust_ratio: float | None = None  # measured lift / the model's thrust for the commands, steady flight
    residual: float | None = None  # median |lift − ratio·thrust| / lift over those samples
    samples: int = 0
    checks: dict = field(default_factory=dict)


def model_fit(state: StateSeries | None, motors: MotorSeries | None, P: VehicleParams,
              flights: list[Flight], min_command: float = 0.15) -> ModelFit:  # fmt: skip
    """Does this vehicle model describe this log's vehicle? Over the armed flights' steady
    samples: the lift the state says was needed (m (a + g)·R e3 + drag) against the thrust
    the model's curve gives for the recorded commands. All four motors reading weak
    together is this ratio far below 1: a model mismatch, not four faults."""
    if state is None or motors is None or len(state) < 3:
        return ModelFit(False, "no state or no motor outputs to check the vehicle model against")
    if not flights:
        return ModelFit(False, "no armed flight to check the vehicle model against")
    t = state.t
    fly = np.zeros(len(t), dtype=bool)
    for fl in flights:
        fly |= (t >= fl.t_start) & (t <= fl.t_end)
    from companion.replay.passive import _hold, measured_collective

    u = _hold(motors.t, motors.u[:, :4], t)
    fly &= np.all(u > min_command, axis=1) & steady_mask(state, t)
    if fly.sum() < 5:
        return ModelFit(False, f"{int(fly.sum())} steady armed samples with all motors running: too few to check "
                               "the vehicle model")  # fmt: skip
    ns = max(1, int(round(0.05 / max(float(np.median(np.diff(t))), 1e-6))))
    v = _smooth(state.v, ns)
    acc = np.gradient(v, t, axis=0) if len(t) > 2 else np.zeros_like(v)
    e3 = _rotate_e3(state.q)
    lift = measured_collective(P, acc, v, e3)  # the wrench balance's u (estimation/wrench_model.py)
    fs = full_scale_thrust(P)
    thrust = thrust_from_command(u, fs, P.thrust_curve_k).sum(axis=1)
    lf, th = lift[fly], thrust[fly]
    ok = np.isfinite(lf) & np.isfinite(th) & (th > 0)
    lf, th = lf[ok], th[ok]
    if len(lf) < 5:
        return ModelFit(False, "the model's thrust is not finite for these commands")
    ratio = float(np.median(lf) / np.median(th))
    resid = float(np.median(np.abs(lf - ratio * th)) / np.median(lf))
    hover_cmd = float(np.median(u[fly].mean(axis=1)))
    checks = {"thrust_ratio": round(ratio, 3), "balance_residual": round(resid, 3), "samples": int(len(lf)),
              "hover_command": round(hover_cmd, 3), "model_mass_kg": P.m, "model_full_scale_thrust_N": fs,
              "model_thrust_curve_k": P.thrust_curve_k}  # fmt: skip
    if not FIT_RATIO[0] <= ratio <= FIT_RATIO[1]:
        why = (f"the vehicle model does not fit this log: at the recorded hover command {hover_cmd:.2f} it "
               f"predicts {1 / ratio:.2f}× the thrust that holds {P.m:g} kg (over {len(lf)} steady samples; "
               f"fits within {FIT_RATIO[0]:g}–{FIT_RATIO[1]:g}); no absolute estimate or fault events from it")
        return ModelFit(False, why, ratio, resid, int(len(lf)), checks)
    if resid > FIT_RESIDUAL:
        why = (f"the vehicle model does not fit this log: the thrust balance over steady flight is off by "
               f"{100 * resid:.0f} % per sample (median; fits below {100 * FIT_RESIDUAL:.0f} %); no absolute "
               "estimate or fault events from it")  # fmt: skip
        return ModelFit(False, why, ratio, resid, int(len(lf)), checks)
    return ModelFit(True, f"the vehicle model fits: lift/thrust {ratio:.2f}, balance residual {100 * resid:.0f} % "
                          f"over {len(lf)} steady samples", ratio, resid, int(len(lf)), checks)  # fmt: skip


def all_weak_is_mismatch(estimates: list[MotorEstimate]) -> str | None:
    """Every motor below the fault threshold in a flight: the model, not four faults."""
    for e in estimates:
        if e.rho is not None and len(e.rho) == 4 and max(e.rho) < FAULT_THRESHOLD:
            return (f"flight {e.flight}: every motor reads below {FAULT_THRESHOLD:g} together "
                    f"({', '.join(f'{x:.2f}' for x in e.rho)}): a vehicle-model mismatch, not four faults")
    return None
