"""Core speed benchmark: controller tick, physics step, wrench estimator, in-process paper mission.

Prints medians over repeats (the machines are noisy) and the ratio to each
target; `--json PATH` writes the figures for comparison over time.
Targets: bench/targets.py, the one source bench_all.py's table reads too.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from targets import limit, text

from companion.control.controller import Controller
from companion.mission.runner import run_mission
from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.schema import load_mission
from quadmodel.state import VehicleState

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "missions" / "paper.toml"


def bench_step(ms, n: int = 20000, repeats: int = 7) -> list[float]:
    plant = QuadrotorPlant(ms.vehicle)
    f = [1.3489] * 4
    rho = (0.7, 0.5, 0.8, 0.5)
    dist = ms.disturbances.at(6.0)
    out = []
    for _ in range(repeats):
        s = PlantState.at_rest((0.0, 0.0, 5.0))
        t0 = time.perf_counter()
        for _ in range(n):
            s = plant.step(s, f, 1e-3, rho, dist)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out


def bench_tick(ms, n: int = 5000, repeats: int = 7) -> tuple[list[float], list[float]]:
    """Per-tick µs of Controller.update along a hover with a moving target (APF ticks included)."""
    meds, p99s = [], []
    for _ in range(repeats):
        c = Controller(ms.vehicle, ms.controller, ms.obstacles)
        dt = 1.0 / ms.controller.ftc_rate_hz
        ticks = []
        for k in range(n):
            t = k * dt
            s = VehicleState(t, (0.01 * k * dt, 0.3, 5.0), (0.01, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            tgt = ms.target.at(t)
            t0 = time.perf_counter()
            c.update(s, tgt)
            ticks.append(time.perf_counter() - t0)
        ticks.sort()
        meds.append(ticks[len(ticks) // 2] * 1e6)
        p99s.append(ticks[int(0.99 * len(ticks))] * 1e6)
    return meds, p99s


def bench_estimator(ms, n: int = 20000, repeats: int = 7) -> list[float]:
    """Per-update µs of the wrench estimator on the recorded states of a paper run (issue #7: ≤ 20 µs)."""
    from companion.estimation.wrench import WrenchEstimator
    from quadmodel.frames import euler_to_quat

    L = run_mission(ms).log
    v, height, f_act, eul = L["v"], L["p"][:, 2], L["f_act"], L["euler"]
    states = [(tuple(v[k]), euler_to_quat(*eul[k]), (0.01, -0.02, 0.005), float(height[k]), list(f_act[k]))
              for k in range(min(n, len(v)))]  # fmt: skip
    meds = []
    for _ in range(repeats):
        est = WrenchEstimator(ms.vehicle, 1.0 / ms.controller.ftc_rate_hz)
        times = []
        for s in states:
            t0 = time.perf_counter()
            est.update(*s)
            times.append(time.perf_counter() - t0)
        times.sort()
        meds.append(times[len(times) // 2] * 1e6)
    return meds


def bench_mission(ms, repeats: int = 3) -> list[float]:
    rtf = []
    for _ in range(repeats):
        r = run_mission(ms)
        rtf.append(ms.duration_s / r.wall_time_s)
    return rtf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    a = ap.parse_args()
    ms = load_mission(PAPER)
    rep = 3 if a.quick else 7
    step = statistics.median(bench_step(ms, repeats=rep))
    meds, p99s = bench_tick(ms, repeats=rep)
    tick, tick99 = statistics.median(meds), statistics.median(p99s)
    est = statistics.median(bench_estimator(ms, repeats=rep))
    rtfs = bench_mission(ms, repeats=1 if a.quick else 5)
    rtf = statistics.median(rtfs)
    rows = [
        ("controller tick median", f"{tick:.1f} µs", text("controller_tick_us") + " µs",
         limit("controller_tick_us") / tick),
        ("controller tick p99", f"{tick99:.1f} µs", "", None),
        ("physics step (RK4) median", f"{step:.1f} µs", text("physics_step_us") + " µs",
         limit("physics_step_us") / step),
        ("wrench estimator update", f"{est:.1f} µs", text("estimator_update_us") + " µs",
         limit("estimator_update_us") / est),
        ("paper mission in-process", f"{rtf:.1f}× real time", text("paper_in_process_rtf") + "×",
         rtf / limit("paper_in_process_rtf")),
        ("  (range over runs)", f"{min(rtfs):.1f}–{max(rtfs):.1f}×", "", None),
    ]
    print(f"{'figure':28s} {'value':18s} {'target':8s} ratio (≥ 1 meets)")
    for name, val, tgt, ratio in rows:
        print(f"{name:28s} {val:18s} {tgt:8s} {'' if ratio is None else f'{ratio:.2f}'}")
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                {
                    "tick_median_us": tick,
                    "tick_p99_us": tick99,
                    "step_median_us": step,
                    "estimator_update_median_us": est,
                    "mission_real_time_factor": rtf,
                },
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
