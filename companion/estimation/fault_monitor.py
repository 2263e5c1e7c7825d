"""Motor fault events from the effectiveness estimate (issue #7), pure: a motor is
reported when ρ̂_i stays below `threshold` for `hold_s` with its confidence band clear of
1 (ρ̂_i + 2σ_i < 1), and reported recovered when it stays above `threshold + margin` for
`hold_s`. Both runners, the batch runner, direct mode and replay use this one rule (the
condition is `motor_condition`, branch-free so that the batch runner evaluates it over
arrays of scenarios). Texts are ASCII ("0.52 +/- 0.03"): STATUSTEXT is a char[50] that
ground stations read as ASCII.

`trap_event` is the trap flag's event text, the other per-tick event every flight logs; EventBook
books both into a flight's event list."""

from __future__ import annotations

from dataclasses import dataclass, field

from quadmodel.xmath import both, either, negate


def motor_condition(faulty: bool, rho: float, sd: float, threshold: float, margin: float) -> bool:
    """Whether a motor meets its rule's condition this tick: a reported motor above
    threshold + margin (recovering), a healthy one below threshold with ρ̂ + 2σ < 1 (failing).
    Over arrays (quadmodel/arraymode.py) each entry is a motor of a scenario."""
    recovering = rho > threshold + margin
    failing = both(rho < threshold, rho + 2.0 * sd < 1.0)
    return either(both(faulty, recovering), both(negate(faulty), failing))


def trap_event(trapped: bool, trapped_prev: bool) -> str | None:
    """The event text when the reference's trap flag changed since the last tick, else None."""
    if trapped == trapped_prev:
        return None
    return "trap detected" if trapped else "trap left"


@dataclass
class FaultMonitor:
    threshold: float = 0.85
    margin: float = 0.05  # recovery above threshold + margin (hysteresis)
    hold_s: float = 0.2
    faulty: set[int] = field(default_factory=set)
    _since: dict[int, float] = field(default_factory=dict)

    def pending(self, i: int) -> bool:
        """Whether motor i's hold time is running (its condition held at the last update)."""
        return i in self._since

    def update(self, t: float, rho: list[float], sd: list[float]) -> list[tuple[str, int, str]]:
        """→ [(kind "fault"|"recovered", motor index, text)] for this tick."""
        if not self.faulty and not self._since and min(rho) >= self.threshold:
            return []  # the common case, cheaply
        out = []
        for i, (r, s) in enumerate(zip(rho, sd)):
            if not motor_condition(i in self.faulty, r, s, self.threshold, self.margin):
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


@dataclass
class EventBook:
    """One flight's event list from its ticks: trap flag changes and the fault monitor's
    reports, booked the same way by the runners, the batch runner, direct mode and replay."""

    events: list[tuple[float, str]] = field(default_factory=list)
    monitor: FaultMonitor = field(default_factory=FaultMonitor)
    trapped: bool = False

    def trap(self, t: float, trapped: bool) -> str | None:
        """Book a change of the trap flag; → its text, None when unchanged."""
        text = trap_event(trapped, self.trapped)
        self.trapped = trapped
        if text is not None:
            self.events.append((t, text))
        return text

    def faults(self, t: float, rho: list[float], sd: list[float]) -> list[tuple[str, int, str]]:
        """Book the fault monitor's reports for this tick; → them (kind, motor, text)."""
        reports = self.monitor.update(t, rho, sd)
        for _, _, text in reports:
            self.events.append((t, text))
        return reports
