"""Ground-target paths: piecewise-constant velocity segments in the plane, followed
at height h_d (SPEC §7: p_target = [x_t, y_t, h_d])."""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadmodel.state import TargetState
from quadmodel.xmath import allof, either, fmin, where


@dataclass(frozen=True)
class Segment:
    until_s: float  # the segment holds for t < until_s (inf for the last)
    velocity: tuple[float, float]  # m/s


@dataclass(frozen=True)
class TargetPath:
    start: tuple[float, float] = (0.0, 0.0)
    height_m: float = 9.0  # h_d
    segments: tuple[Segment, ...] = (Segment(math.inf, (0.0, 0.0)),)

    def at(self, t: float) -> TargetState:
        x, y = self.start
        t0 = 0.0
        vx = vy = 0.0
        done = False  # t is within an earlier segment
        for seg in self.segments:
            sx, sy = seg.velocity
            t1 = fmin(seg.until_s, t)
            x, y = where(done, x, x + sx * (t1 - t0)), where(done, y, y + sy * (t1 - t0))
            vx, vy = where(done, vx, sx), where(done, vy, sy)
            t0 = t1
            done = either(done, t < seg.until_s)
            if allof(done):
                break
        return TargetState((x, y, self.height_m), (vx, vy, 0.0), (0.0, 0.0, 0.0))
