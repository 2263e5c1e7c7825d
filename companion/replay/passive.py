"""Passive motor-effectiveness estimation from recorded flight (no control authority):
what replay and offboard mode can say about ρ without flying the adaptive law.

Absolute (the vehicle model is known). The truth model's wrench balance (wrench_model.py)

    w = [u; τ] = L · diag(f) · ρ,   u = (m (a + g e3) + K v) · R e3,   τ = J ω̇ + ω × J ω

with f the applied thrusts (the commands through the thrust curve and the nominal
motor lag) and a, ω̇ differentiated from the recorded velocity and body rates, is
solved for ρ by weighted least squares over a trailing window (rows scaled to the
hover wrench, so thrust and torques count alike), then bounded to [0, 1].

Relative (any vehicle). In steady flight a symmetric quadrotor needs equal effective
thrusts ρ_i f_i, so the command of motor i scales with 1/ρ_i; ρ_rel,i = min_j f_j / f_i
over the window's median commands says how each motor compares with the strongest,
not how strong that one is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.logs.flightlog import MotorSeries, StateSeries
from quadmodel.vehicle import VehicleParams, effectiveness_matrix, full_scale_thrust


@dataclass
class PassiveEstimate:
    mode: str  # "absolute" | "relative"
    t: np.ndarray  # (K,) s
    rho: np.ndarray  # (K, n) estimate (NaN where the window held no usable samples)
    note: str  # what was done, for the user

    def weakest(self) -> int | None:
        """0-based index of the motor with the lowest median estimate over the log's last third."""
        if not len(self.t):
            return None
        tail = self.rho[len(self.rho) * 2 // 3 :]
        med = np.array([np.nanmedian(c) if np.isfinite(c).any() else np.nan for c in tail.T])
        return None if np.all(np.isnan(med)) else int(np.nanargmin(med))


def thrust_from_command(u: np.ndarray, f_full: float, k: float) -> np.ndarray:
    """f = f_full (k u² + (1−k) u), the vehicle module's thrust curve, vectorized."""
    u = np.clip(u, 0.0, 1.0)
    return f_full * (k * u * u + (1.0 - k) * u)


def _hold(t_src: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples x(t_src) at times t (the last sample at or before)."""
    idx = np.searchsorted(t_src, t, side="right") - 1
    return x[np.clip(idx, 0, len(t_src) - 1)]


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (per column), edges shortened."""
    if n <= 1:
        return x
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    k = len(x)
    lo = np.clip(np.arange(k) - n // 2, 0, k)
    hi = np.clip(np.arange(k) + n - n // 2, 0, k)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def _model():
    """wrench_model's functions over arrays (its interpreted copy: the compiled one takes floats)."""
    from quadmodel import arraymode

    return arraymode.modules().wrench_model


def _rotate_e3(q: np.ndarray) -> np.ndarray:
    """R(q) e3 for each quaternion (w, x, y, z): the body thrust axis in the world."""
    return np.stack(_model().thrust_axis((q[:, 0], q[:, 1], q[:, 2], q[:, 3])), axis=1)


def measured_collective(p: VehicleParams, acc: np.ndarray, v: np.ndarray, e3: np.ndarray) -> np.ndarray:
    """u = (m (a + g e3) + K v) · R e3 per sample (wrench_model.collective over the (N, 3) arrays)."""
    return _model().collective(p.m, p.g, p.K, tuple(acc.T), tuple(v.T), tuple(e3.T))


def applied_thrusts(motors: MotorSeries, t: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Commanded thrusts held at the state times, through the nominal first-order lag."""
    f_cmd = thrust_from_command(motors.u[:, :4], full_scale_thrust(p), p.thrust_curve_k)
    fc = _hold(motors.t, f_cmd, t)
    if p.motor_tau <= 0.0:
        return fc
    f = np.empty_like(fc)
    f[0] = fc[0]
    a = np.exp(-np.diff(t, prepend=t[0]) / p.motor_tau)
    lag = _model().motor_lag
    for k in range(1, len(t)):  # the command in force over (t_{k-1}, t_k] is fc[k-1]
        f[k] = lag(fc[k - 1], f[k - 1], a[k])
    return f


def estimate_absolute(state: StateSeries, motors: MotorSeries, p: VehicleParams, window_s: float = 1.0,
                      smooth_s: float = 0.05, min_thrust_frac: float = 0.1) -> PassiveEstimate:  # fmt: skip
    """ρ̂ from the wrench balance (module docstring); needs a few samples per window."""
    t = state.t
    if len(t) < 10:
        return PassiveEstimate("absolute", t, np.full((len(t), 4), np.nan), "too few state samples")
    dt = float(np.median(np.diff(t)))
    ns = max(1, int(round(smooth_s / dt)))
    v = _smooth(state.v, ns)
    w = _smooth(state.omega, ns)
    acc = np.gradient(v, t, axis=0)
    wdot = np.gradient(w, t, axis=0)
    u_meas = measured_collective(p, acc, v, _rotate_e3(state.q))
    y = np.column_stack([u_meas, *_model().torque(p.J, tuple(wdot.T), tuple(w.T))])  # (N, 4)
    f = applied_thrusts(motors, t, p)  # (N, 4)
    L = np.array(effectiveness_matrix(p))  # rows [u, τx, τy, τz]
    hover = p.m * p.g / 4.0
    W = np.array([1.0 / (4 * hover), 1.0 / (p.l * hover), 1.0 / (p.l * hover), 1.0 / (p.c * hover)])
    A = (W[:, None] * L)[None, :, :] * f[:, None, :]  # (N, 4, 4): W L diag(f_k)
    b = W * y
    usable = np.all(f > min_thrust_frac * hover, axis=1) & np.all(np.isfinite(b), axis=1)
    A[~usable] = 0.0
    b[~usable] = 0.0
    ata = np.einsum("kji,kjl->kil", A, A)
    atb = np.einsum("kji,kj->ki", A, b)
    cA = np.cumsum(np.concatenate([np.zeros((1, 4, 4)), ata]), axis=0)
    cb = np.cumsum(np.concatenate([np.zeros((1, 4)), atb]), axis=0)
    cn = np.cumsum(np.concatenate([[0], usable.astype(int)]))
    lo = np.searchsorted(t, t - window_s, side="left")
    hi = np.arange(1, len(t) + 1)
    N = cA[hi] - cA[lo]
    B = cb[hi] - cb[lo]
    count = cn[hi] - cn[lo]
    rho = np.full((len(t), 4), np.nan)
    ok = count >= 8
    # a weak pull towards 1 keeps a window with one poorly excited direction solvable
    reg = 1e-6 * np.trace(N, axis1=1, axis2=2)[:, None, None] * np.eye(4)
    if ok.any():
        sol = np.linalg.solve(N[ok] + reg[ok], (B[ok] + reg[ok] @ np.ones(4))[..., None])[..., 0]
        rho[ok] = np.clip(sol, 0.0, 1.0)
    note = (f"absolute: wrench balance with the vehicle model (m {p.m:g} kg, J, L, motor τ {p.motor_tau:g} s), "
            f"least squares over a trailing {window_s:g} s window of {int(round(window_s / dt))} samples")  # fmt: skip
    return PassiveEstimate("absolute", t, rho, note)


def steady_mask(state: StateSeries, t: np.ndarray, max_rate: float = 0.3, max_tilt_rad: float = 0.26,
                max_vz: float = 1.0) -> np.ndarray:  # fmt: skip
    """Samples (at times t) in steady flight: slow rotation, small tilt, no fast climb."""
    if state is None or not len(state.t):
        return np.ones(len(t), dtype=bool)
    w = _hold(state.t, state.omega, t)
    e3 = _hold(state.t, _rotate_e3(state.q), t)
    vz = _hold(state.t, state.v[:, 2], t)
    return (np.linalg.norm(w, axis=1) < max_rate) & (e3[:, 2] > np.cos(max_tilt_rad)) & (np.abs(vz) < max_vz)


def estimate_relative(motors: MotorSeries, state: StateSeries | None, window_s: float = 2.0,
                      thrust_curve_k: float = 0.5, min_command: float = 0.15) -> PassiveEstimate:  # fmt: skip
    """ρ_rel from the commands in steady flight (module docstring), per motor sample."""
    t = motors.t
    n = min(4, motors.u.shape[1])
    f = thrust_from_command(motors.u[:, :n], 1.0, thrust_curve_k)
    flying = np.all(motors.u[:, :n] > min_command, axis=1) & steady_mask(state, t)
    rho = np.full((len(t), n), np.nan)
    lo = np.searchsorted(t, t - window_s, side="left")
    idx = np.flatnonzero(flying)
    for k in range(len(t)):
        a, b = np.searchsorted(idx, lo[k]), np.searchsorted(idx, k, side="right")
        if b - a < 3:
            continue
        med = np.median(f[idx[a:b]], axis=0)
        if np.all(med > 0):
            rho[k] = med.min() / med
    note = (f"relative: median commands over {window_s:g} s of steady flight (all motors above {min_command:g}, "
            f"|ω| < 0.3 rad/s, tilt < 15°), thrust curve k = {thrust_curve_k:g}; 1 is the strongest motor, "
            "not necessarily a healthy one")  # fmt: skip
    return PassiveEstimate("relative", t, rho, note)
