"""Delay compensation for direct mode over a slow or jittery link (pure, no I/O).

Over a real link the state the companion reads is old and the command it sends lands
later still. With the paper's inner-loop bandwidth (~200 rad/s) a few milliseconds of
that, varying from packet to packet, are enough to tip the vehicle over. The cure here
makes the delay fixed and then takes it out of the loop:

* a latency budget D: the command computed from the state at t_s is stamped for
  T = t_s + D, and the simulator plays it out at that simulated time (`sim-bridge serve
  --playout`: the newest command whose time has come is applied, never an older one
  after a newer one); the loop delay is then D, however the packets were delayed;
* a state predictor (Smith-predictor style): from the measured state at t_s the plant
  model (the vehicle's parameters, ρ̂, no disturbance) is integrated through the
  commands already scheduled for [t_s, T) to the state at T, and the controller
  computes the command for T from that prediction;
* a fixed slot grid: exactly one command per control interval, so the controller's
  clock runs with simulated time. When states are lost the next one produces every
  slot due since, from the same prediction; older (reordered) states produce none.

The ρ̂ the model uses is not the controller's: the controller's adaptive law runs on
the predicted states, so a ρ̂ taken from it would close a loop — a lower ρ̂ makes the
commands in flight fall short in the prediction, which the law reads as a weaker motor
(with 12 intervals in flight that runs away within a quarter of a second). Instead
EffectivenessEstimator fits ρ to what the measured states say the commands actually
did: between two measured states the applied thrusts are known exactly (they are the
schedule), and the change of velocity and body rate is linear in ρ. A step in ρ (a
fault's onset or end) shows as a span the estimate suddenly misses: the past is then
dropped and the estimate follows within a few spans — every interval the model runs on
the old ρ, the fault acts uncorrected for a whole budget.

Slot times are in µs of simulated time, the clock both ends share through time_usec.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

from companion.estimation.wrench_model import gyroscopic, motor_lag, translational
from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.state import VehicleState
from quadmodel.vehicle import VehicleParams, effectiveness_matrix, invert4

MAX_BUDGET_S = 0.5  # beyond this a prediction is a guess; the link-loss failsafe takes over
_OFF = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class EstimatorGains:
    tau_s: float = 0.1  # forgetting time constant (steady flight: averages noise)
    damping: float = 1e-3  # pull toward the last estimate (keeps an unexcited motor's ρ put)
    # a step (a fault's onset or end): a span the estimate misses by more than this share of
    # what it measured, and by more than jump_sigmas of the usual misfit, drops the past
    jump_frac: float = 0.05
    jump_sigmas: float = 5.0
    jump_keep: float = 0.01  # the share of the past kept across a step
    rho_min: float = 0.05
    min_height_m: float = 0.3  # ground contact is not in the model: frozen below this
    max_span_s: float = 0.05  # a longer gap between states (an outage) teaches nothing reliable


class EffectivenessEstimator:
    """Motor effectiveness ρ (4) by exponentially forgotten least squares on the wrench
    balance (companion/estimation/wrench_model.py) integrated between measured states:

        m Δv + m g e3 Δt + K ∫v dt = Σ_i ρ_i ∫ R e3 f_i dt
        J Δω + ∫ ω × J ω dt        = Σ_i ρ_i L_τ,i ∫ f_i dt

    (rows scaled by 1/m and 1/J to velocity and rate units)."""

    def __init__(self, params: VehicleParams, gains: EstimatorGains | None = None) -> None:
        self.P = params
        self.G = gains or EstimatorGains()
        self.L = effectiveness_matrix(params)
        self.rho = [1.0, 1.0, 1.0, 1.0]
        self.A = [[0.0] * 4 for _ in range(4)]
        self.b = [0.0] * 4
        self.updates = 0
        self.steps = 0  # steps detected (the past dropped)
        self._misfit = 0.0  # running mean of the squared misfit (noise, model error)

    def update(self, phi: list[list[float]], y: list[float], span_s: float) -> None:
        """One span: y (6) = phi (6 × 4) ρ."""
        G = self.G
        lam = math.exp(-span_s / G.tau_s)
        # each balance weighted alike (unscaled, the torques outweigh the lift ~500:1 and the
        # collective direction is left to the damping): rows over their summed sensitivity
        fs = sum(math.sqrt(phi[0][i] ** 2 + phi[1][i] ** 2 + phi[2][i] ** 2) for i in range(4))
        if not fs > 1e-9:  # no thrust over the span (motors off): it says nothing about ρ
            return
        ws = [fs, fs, fs] + [sum(abs(v) for v in phi[r]) for r in (3, 4, 5)]
        ws = [1.0 / w if w > 1e-12 else 0.0 for w in ws]
        phi = [[v * ws[r] for v in phi[r]] for r in range(6)]
        y = [y[r] * ws[r] for r in range(6)]
        A, b = self.A, self.b
        rho = self.rho
        e2 = sum((y[r] - sum(phi[r][i] * rho[i] for i in range(4))) ** 2 for r in range(6))
        y2 = sum(v * v for v in y)
        if self.updates and e2 > G.jump_frac**2 * y2 and e2 > G.jump_sigmas**2 * self._misfit:
            # with the thrusts known exactly, one span pins ρ down: follow a step at once
            keep = G.jump_keep
            for i in range(4):
                b[i] *= keep
                A[i] = [v * keep for v in A[i]]
            self.steps += 1
        else:
            self._misfit += 0.02 * (e2 - self._misfit)
        for i in range(4):
            b[i] = lam * b[i] + sum(phi[r][i] * y[r] for r in range(6))
            Ai = A[i]
            for j in range(4):
                Ai[j] = lam * Ai[j] + sum(phi[r][i] * phi[r][j] for r in range(6))
        # damped: (A + δ I) ρ = b + δ ρ_last, δ relative to A's scale
        scale = max(A[0][0], A[1][1], A[2][2], A[3][3])
        if not scale > 1e-9:
            return
        d = G.damping * scale
        M = tuple(tuple(A[i][j] + (d if i == j else 0.0) for j in range(4)) for i in range(4))
        rhs = [b[i] + d * self.rho[i] for i in range(4)]
        try:
            Mi = invert4(M)
        except ValueError:  # degenerate data (the damping should prevent it): keep the estimate
            return
        lo = G.rho_min
        self.rho = [min(max(sum(Mi[i][j] * rhs[j] for j in range(4)), lo), 1.0) for i in range(4)]
        self.updates += 1


@dataclass
class CompensatorStats:
    states: int = 0  # measured states used
    slots: int = 0  # commands produced (one per control interval)
    gap_slots: int = 0  # slots produced for intervals whose own state was lost
    skipped_slots: int = 0  # slots already past when their state came (after an outage)
    stale_states: int = 0  # states not newer than one already used
    rho_steps: int = 0  # steps in ρ the estimator followed at once

    def as_dict(self) -> dict:
        return {"states": self.states, "slots": self.slots, "gap_slots": self.gap_slots,
                "skipped_slots": self.skipped_slots, "stale_states": self.stale_states,
                "rho_steps": self.rho_steps}  # fmt: skip


class DelayCompensator:
    """The command schedule sent so far, and the plant model that predicts through it."""

    def __init__(self, params: VehicleParams, interval_us: int, budget_s: float, substeps: int = 1,
                 estimator: EstimatorGains | None = None) -> None:  # fmt: skip
        """interval_us: the control interval (1/ftc_rate); budget_s: the latency budget D,
        rounded up to whole intervals; substeps: integration steps per interval (the
        simulator's physics steps per interval reproduce its integration exactly)."""
        if interval_us <= 0 or substeps < 1:
            raise ValueError("interval and substeps must be positive")
        if not 0.0 <= budget_s <= MAX_BUDGET_S:
            raise ValueError(f"latency budget {budget_s:g} s: between 0 and {MAX_BUDGET_S:g} s")
        self.P = params
        self.plant = QuadrotorPlant(params)
        self.interval_us = interval_us
        self.budget_slots = math.ceil(budget_s * 1e6 / interval_us - 1e-9)
        self.budget_us = self.budget_slots * interval_us
        self.substeps = substeps
        self.dt_sub = interval_us * 1e-6 / substeps
        tau = params.motor_tau
        self._lag = math.exp(-self.dt_sub / tau) if tau > 0.0 else 0.0
        # mean over one interval of the lag's step response still to go: f̄ = c + (f0 − c)·w
        T = interval_us * 1e-6
        self._lag_mean = tau / T * (1.0 - math.exp(-T / tau)) if tau > 0.0 else 0.0
        self.estimator = EffectivenessEstimator(params, estimator)
        self.stamps: list[int] = []  # every command sent, ascending time of application
        self.commands: list[list[float]] = []  # the thrusts (N) the simulator applies for each
        self.next_slot_us: int | None = None  # the first slot not yet produced
        self.last_state_us = -1
        self._last_state: VehicleState | None = None
        self.stats = CompensatorStats()
        # the motors' actual thrust at last_state_us, advanced along the schedule (motor lag)
        self._motor: list[float] = [0.0, 0.0, 0.0, 0.0]

    @property
    def rho(self) -> list[float]:
        """The effectiveness the model runs with (EffectivenessEstimator's)."""
        return self.estimator.rho

    # --- the schedule ------------------------------------------------------------------

    def record(self, stamp_us: int, f_cmd: list[float]) -> None:
        """A command sent for simulated time stamp_us (thrusts as the simulator decodes
        them), newer than every one before: the controller's or a failsafe's."""
        if self.stamps and stamp_us <= self.stamps[-1]:
            raise ValueError(f"command stamp {stamp_us} µs not after {self.stamps[-1]} µs")
        self.stamps.append(stamp_us)
        self.commands.append(list(f_cmd))

    def applied_at(self, t_us: int) -> list[float] | None:
        """What the simulator applies from t_us on: the newest command stamped at or before
        it (its playout rule), None before the first."""
        i = bisect_right(self.stamps, t_us)
        return self.commands[i - 1] if i else None

    def _trim(self, before_us: int) -> None:
        """Forget commands that can no longer be applied (keeps the one in force)."""
        i = bisect_right(self.stamps, before_us) - 1
        if i > 64:
            del self.stamps[:i]
            del self.commands[:i]

    # --- prediction ----------------------------------------------------------------------

    def slots_for(self, t_us: int) -> list[int]:
        """The slots a state measured at t_us produces: each not yet produced up to
        t_us + D. None for a state not newer than the last one used; after an outage that
        outran the schedule, the slots already past are skipped."""
        if t_us <= self.last_state_us:
            self.stats.stale_states += 1
            return []
        I = self.interval_us
        first = t_us if self.next_slot_us is None else self.next_slot_us
        if first < t_us:  # the schedule ran out before this state: those intervals are gone
            self.stats.skipped_slots += (t_us - first + I - 1) // I
            first = t_us
        if self.stamps and first <= self.stamps[-1]:  # a failsafe command went out since: after it, on the grid
            first += ((self.stamps[-1] - first) // I + 1) * I
        return list(range(first, t_us + self.budget_us + 1, I))

    def _command(self, t_us: int) -> list[float]:
        c = self.applied_at(t_us)
        return self.plant.clip(c)[0] if c is not None else list(_OFF)  # motors off before the first

    def step(self, ps: PlantState, t_us: int) -> PlantState:
        """One control interval from t_us with the command the simulator applies then."""
        c, rho = self._command(t_us), tuple(self.estimator.rho)
        plant, dt = self.plant, self.dt_sub
        for _ in range(self.substeps):
            ps = plant.step(ps, c, dt, rho)
        return ps

    def _advance_motor(self, t_us: int) -> None:
        """The motors' thrust at t_us from the one at the last state, through the schedule
        (first-order lag, exactly as the plant integrates it)."""
        if self._lag == 0.0 or self.last_state_us < 0:
            return
        a = self._lag
        f = self._motor
        k = self.last_state_us
        while k < t_us:
            c = self._command(k)
            for _ in range(self.substeps):  # step by step, as the plant rounds it
                f = [motor_lag(c[0], f[0], a), motor_lag(c[1], f[1], a), motor_lag(c[2], f[2], a),
                     motor_lag(c[3], f[3], a)]  # fmt: skip
            k += self.interval_us
        self._motor = f

    def _learn(self, s: VehicleState, t_us: int) -> None:
        """Fit ρ to the span from the last measured state to this one: the model integrates
        the span for the attitude and rates along it, the thrusts are the schedule's."""
        prev, t0 = self._last_state, self.last_state_us
        P, G = self.P, self.estimator.G
        span = (t_us - t0) * 1e-6
        if prev is None or span > G.max_span_s or prev.p[2] < G.min_height_m or s.p[2] < G.min_height_m:
            return
        m, g, K = P.m, P.g, P.K
        J = Jx, Jy, Jz = P.J
        _, L1, L2, L3 = self.estimator.L
        phi = [[0.0] * 4 for _ in range(6)]
        iv = [0.0, 0.0, 0.0]  # ∫ v dt
        ig = [0.0, 0.0, 0.0]  # ∫ ω × J ω dt
        ps = PlantState([*prev.p, *prev.v, *prev.q, *prev.omega], list(self._motor), landed=False)
        T = self.interval_us * 1e-6
        w = self._lag_mean
        k = t0
        while k < t_us:
            c = self._command(k)
            f0 = ps.f
            fbar = [motor_lag(c[i], f0[i], w) for i in range(4)] if w else c  # the lag's interval mean
            x0 = ps.x
            ps = self.step(ps, k)
            x1 = ps.x
            # trapezoid over the interval for the attitude's thrust axis, v and ω
            ex = ((x0[7] * x0[9] + x0[6] * x0[8]) + (x1[7] * x1[9] + x1[6] * x1[8])) * T
            ey = ((x0[8] * x0[9] - x0[6] * x0[7]) + (x1[8] * x1[9] - x1[6] * x1[7])) * T
            ez = (1.0 - (x0[7] ** 2 + x0[8] ** 2) - (x1[7] ** 2 + x1[8] ** 2)) * T
            for i in range(4):
                fi = fbar[i]
                phi[0][i] += ex * fi / m
                phi[1][i] += ey * fi / m
                phi[2][i] += ez * fi / m
                phi[3][i] += L1[i] * fi * T / Jx
                phi[4][i] += L2[i] * fi * T / Jy
                phi[5][i] += L3[i] * fi * T / Jz
            for j in range(3):
                iv[j] += 0.5 * (x0[3 + j] + x1[3 + j]) * T
            for xx in (x0, x1):  # ∫ ω × J ω dt by the trapezoid
                g0, g1, g2 = gyroscopic(J, (xx[10], xx[11], xx[12]), 0.5 * T)
                ig[0] += g0
                ig[1] += g1
                ig[2] += g2
            k += self.interval_us
        v0, v1, w0, w1 = prev.v, s.v, prev.omega, s.omega
        # the translational balance (wrench_model.translational) integrated over the span, per unit mass
        dv = (v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2])
        y = [
            *translational(1.0, g * span, (K[0] / m, K[1] / m, K[2] / m), dv, (iv[0], iv[1], iv[2])),
            w1[0] - w0[0] + ig[0] / Jx,
            w1[1] - w0[1] + ig[1] / Jy,
            w1[2] - w0[2] + ig[2] / Jz,
        ]
        self.estimator.update(phi, y, span)

    def predict(self, s: VehicleState, t_us: int, until_us: int) -> PlantState:
        """The plant state at until_us: the measured state at t_us integrated through the
        commands scheduled for [t_us, until_us). Learns ρ from the span since the last
        measured state first."""
        steps = self.estimator.steps
        self._learn(s, t_us)
        self.stats.rho_steps += self.estimator.steps - steps
        self._advance_motor(t_us)
        self.last_state_us, self._last_state = t_us, s
        ps = PlantState([*s.p, *s.v, *s.q, *s.omega], list(self._motor), landed=s.p[2] <= 0.0)
        k = t_us
        while k < until_us:
            ps = self.step(ps, k)
            k += self.interval_us
        return ps

    def compensate(self, s: VehicleState, t_us: int, control: Callable[[VehicleState, int], list[float]]) -> list[int]:
        """A measured state at t_us → the commands for every slot it produces: for each slot
        T in order, control(predicted state at T, T) returns the thrusts to send for T (as
        the simulator will apply them); they join the schedule the next prediction runs
        through. Returns the slots produced (none for a stale state)."""
        slots = self.slots_for(t_us)
        if not slots:
            return slots
        st = self.stats
        st.states += 1
        ps = self.predict(s, t_us, slots[0])
        own = t_us + self.budget_us  # the slot this state is meant for
        for T in slots:
            self.record(T, control(_vehicle_state(ps, T), T))
            st.slots += 1
            if T < own:
                st.gap_slots += 1
            if T != slots[-1]:
                ps = self.step(ps, T)
        self.next_slot_us = slots[-1] + self.interval_us
        self._trim(t_us)
        return slots


def _vehicle_state(ps: PlantState, t_us: int) -> VehicleState:
    x = ps.x
    return VehicleState(t_us * 1e-6, (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]),
                        (x[10], x[11], x[12]))  # fmt: skip
