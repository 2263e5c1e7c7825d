"""Lossy-link benchmark (issue #5, line 3): the paper mission in real-time mode through a
loopback proxy with 10 % loss and 0–20 ms jitter (seeded), repeated. Prints, per run,
whether it completed, collisions, final |z1| (target < 0.5 m) and peak height.

Known (see the issue note): the paper's ideal gains do not survive this link, and some
runs stall (the companion sees no state for its state timeout).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.mission.metrics import compute_metrics
from companion.mission.schema import load_mission
from companion.mission.udp_runner import run_mission_udp

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--mission", type=Path, default=PAPER)
    a = ap.parse_args()
    for i in range(a.runs):
        try:
            r = run_mission_udp(load_mission(a.mission), speed=1.0,
                                proxy={"loss": 0.10, "jitter_s": (0.0, 0.020), "seed": 3})  # fmt: skip
        except TimeoutError as e:
            print(f"run {i + 1}: stalled ({e})")
            continue
        m = compute_metrics(r)
        print(f"run {i + 1}: completed {r.completed}, collisions {len(r.collisions)}, final |z1| "
              f"{m['final_tracking_error_m']:.2f} m (target < 0.5), peak {m['peak_height_m']:.2f} m")  # fmt: skip


if __name__ == "__main__":
    main()
