"""Every benchmark target, in one place: bench_all.py's table and bench_core.py's quick
print read them from here (issue 17: the two once stated different targets for the same
rows). ("≤", x): the median must not exceed x; ("≥", x): it must reach x."""

from __future__ import annotations

TARGETS: dict[str, tuple[str, float]] = {
    "controller_tick_us": ("≤", 25.0),  # µs median, paper gains, APF every tick
    "physics_step_us": ("≤", 20.0),  # µs, one RK4 step at 1 kHz (issue 2)
    "estimator_update_us": ("≤", 20.0),  # µs, wrench estimator (issue 7)
    "paper_in_process_rtf": ("≥", 100.0),  # × real time, in-process paper mission
    "paper_udp_lockstep_rtf": ("≥", 30.0),  # × real time, UDP lockstep paper mission
    "campaign_batch_wall_s": ("≤", 60.0),  # s, 1,000 × 40 s on 2 workers (issue 6)
    "replay_vs_pymavlink": ("≥", 0.8),  # replay pipeline / pymavlink decoding every message (issue 4)
    "replay_decode_vs_pymavlink": ("≥", 2.0),  # both decoding every message (issue 16)
    "rotorpy_ratio": (">", 1.0),  # ours / rotorpy RTF, both flights within bench_rotorpy.ERROR_BOUND_M
    "rss_mb": ("≤", 120.0),  # MB peak RSS, companion run and sim-bridge
    "udp_lockstep_vs_sih": ("≥", 1.0),  # UDP lockstep paper mission / PX4 SIH, back to back (issue 18)
    "px4_lockstep_vs_sih": ("≥", 0.5),  # PX4-in-the-loop lockstep mission / PX4 SIH, same run (issue 18)
    "px4_lockstep_mission_rtf": ("≥", 4.0),  # × real time, paper-px4 mission (PX4 + sim-bridge + companion)
}


def limit(key: str) -> float:
    return TARGETS[key][1]


def text(key: str) -> str:
    """'≤ 25' — as the tables print it."""
    op, x = TARGETS[key]
    return f"{op} {x:g}"


def met(key: str, value: float) -> bool:
    op, x = TARGETS[key]
    return value <= x if op == "≤" else value >= x if op == "≥" else value > x
