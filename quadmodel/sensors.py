"""Sensor noise (SPEC §4 realistic config): seeded noise on the state the controller sees.

Each channel is a first-order Gauss–Markov process of standard deviation σ and
correlation time τ (τ = 0: white). Rate gyros are white; position, velocity and
attitude come to a companion from the autopilot's estimator, whose errors are
correlated over tenths of a second, so the realistic config gives them a τ.
Noise is drawn in blocks from one numpy Generator: a seed reproduces a run bit-for-bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadmodel.frames import euler_to_quat, quat_mul
from quadmodel.state import VehicleState


@dataclass(frozen=True)
class NoiseModel:
    pos_m: float = 0.0  # σ position
    vel_mps: float = 0.0  # σ velocity
    att_rad: float = 0.0  # σ attitude (small-angle, per axis)
    gyro_radps: float = 0.0  # σ body rates
    pos_tau_s: float = 0.0  # correlation times (0: white)
    vel_tau_s: float = 0.0
    att_tau_s: float = 0.0
    gyro_tau_s: float = 0.0

    @property
    def enabled(self) -> bool:
        return any(v > 0.0 for v in (self.pos_m, self.vel_mps, self.att_rad, self.gyro_radps))


class NoisySensor:
    def __init__(self, model: NoiseModel, seed: int, dt: float, block: int = 4096) -> None:
        self.model = model
        self.rng = np.random.default_rng(seed)
        self.block = block
        self._buf: list[list[float]] = []
        self._i = 0
        sig = [model.pos_m] * 3 + [model.vel_mps] * 3 + [model.att_rad] * 3 + [model.gyro_radps] * 3
        taus = [model.pos_tau_s] * 3 + [model.vel_tau_s] * 3 + [model.att_tau_s] * 3 + [model.gyro_tau_s] * 3
        self._a = [math.exp(-dt / t) if t > 0.0 else 0.0 for t in taus]
        self._b = [s * math.sqrt(1.0 - a * a) for s, a in zip(sig, self._a)]
        self._state = [0.0] * 12
        self._first = True

    def _white(self) -> list[float]:
        """The next 12 standard normal draws (the batch simulator gives each scenario's own)."""
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((self.block, 12)).tolist()
            self._i = 0
        w = self._buf[self._i]
        self._i += 1
        return w

    def _next(self) -> list[float]:
        w = self._white()
        st = self._state
        if self._first:  # start in the stationary distribution
            sig = [b / math.sqrt(1.0 - a * a) for a, b in zip(self._a, self._b)]
            self._state = [s * wi for s, wi in zip(sig, w)]
            self._first = False
            return self._state
        self._state = [a * x + b * wi for a, x, b, wi in zip(self._a, st, self._b, w)]
        return self._state

    def measure(self, s: VehicleState) -> VehicleState:
        if not self.model.enabled:
            return s
        n = self._next()
        dq = euler_to_quat(n[6], n[7], n[8])
        q = quat_mul(s.q, dq)
        nq = math.sqrt(sum(c * c for c in q))
        return VehicleState(
            s.t,
            (s.p[0] + n[0], s.p[1] + n[1], s.p[2] + n[2]),
            (s.v[0] + n[3], s.v[1] + n[4], s.v[2] + n[5]),
            (q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq),
            (s.omega[0] + n[9], s.omega[1] + n[10], s.omega[2] + n[11]),
        )
