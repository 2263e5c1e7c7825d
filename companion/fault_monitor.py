"""Motor fault events from the effectiveness estimate (issue #7), pure: a motor is
reported when ρ̂_i stays below `threshold` for `hold_s` with its confidence band clear of
1 (ρ̂_i + 2σ_i < 1), and reported recovered when it stays above `threshold + margin` for
`hold_s`. Both runners and direct mode use this one rule. Texts are ASCII ("0.52 +/- 0.03"):
STATUSTEXT is a char[50] that ground stations read as ASCII."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FaultMonitor:
    threshold: float = 0.85
    margin: float = 0.05  # recovery above threshold + margin (hysteresis)
    hold_s: float = 0.2
    faulty: set[int] = field(default_factory=set)
    _since: dict[int, float] = field(default_factory=dict)

    def update(self, t: float, rho: list[float], sd: list[float]) -> list[tuple[str, int, str]]:
        """→ [(kind "fault"|"recovered", motor index, text)] for this tick."""
        if not self.faulty and not self._since and min(rho) >= self.threshold:
            return []  # the common case, cheaply
        out = []
        for i, (r, s) in enumerate(zip(rho, sd)):
            if i in self.faulty:
                cond = r > self.threshold + self.margin
            else:
                cond = r < self.threshold and r + 2.0 * s < 1.0
            if not cond:
                self._since.pop(i, None)
                continue
            t0 = self._since.setdefault(i, t)
            if t - t0 + 1e-9 >= self.hold_s:
                self._since.pop(i, None)
                if i in self.faulty:
                    self.faulty.discard(i)
                    out.append(("recovered", i, f"motor {i + 1} recovered: effectiveness {r:.2f} +/- {s:.2f}"))
                else:
                    self.faulty.add(i)
                    out.append(("fault", i, f"motor {i + 1} effectiveness {r:.2f} +/- {s:.2f}"))
        return out
