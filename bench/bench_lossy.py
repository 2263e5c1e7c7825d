"""Lossy-link benchmark (issue #5, line 3): the paper mission in real-time mode through a
loopback proxy with 10 % loss and 0–20 ms jitter (seeded), repeated. Prints, per run,
whether it completed, collisions, final |z1| (target < 0.5 m) and peak height, then a
summary.

By default the companion flies with delay compensation (`--latency-budget`, see
companion/estimation/predictor.py) and sim-bridge plays the commands out at their stamped time
(`--playout`). `--plain` flies without either, as before: the paper's gains do not
survive the raw link (the vehicle comes down or collides).

`--in-process SEEDS` flies the same loop deterministically in one process, without
sockets or a wall clock: the simulator's engine, sim-bridge's playout buffer and the
companion's compensator and controller, with seeded loss and jitter in whole control
intervals (0–5 of 4 ms), one run per seed. It separates what the method does from what
a loaded machine does to a real-time run (host stalls show as intervals without their
own command).

A run that stops because the companion saw no usable state for its state timeout is a
stall. Causes found: the simulator's last batch lost on the way (nothing answers it, so
nothing noticed; sim-bridge now repeats it in real time), and a vehicle tumbling faster
than 100 rad/s, whose states the companion rejects as out of range (a crash, not a link
fault).
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from collections import namedtuple
from pathlib import Path

from companion.mission.metrics import compute_metrics
from companion.mission.udp_runner import LinkRunError, run_mission_udp
from quadmodel.schema import load_mission

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"


def _bursts(times: list[float], interval: float = 0.004) -> str:
    """Intervals that went without their own command, as runs: 'n at t' (the first 100)."""
    runs: list[list[float]] = []
    for t in times:
        if runs and t - runs[-1][-1] < 1.5 * interval:
            runs[-1].append(t)
        else:
            runs.append([t])
    runs.sort(key=len, reverse=True)
    return "longest runs without a command: " + ", ".join(f"{len(r)} at {r[0]:.2f} s" for r in runs[:4])


_Cmd = namedtuple("_Cmd", "time_usec f")


def fly_in_process(mission: Path, budget_s: float, loss: float, max_delay: int, seed: int) -> tuple:
    """The compensated loop in one process: states and command datagrams each lost with
    probability `loss` and delayed 0..max_delay intervals (seeded); every datagram carries
    the commands not yet due, as direct mode sends them. Returns (final |z1|, collisions,
    intervals without their own command)."""
    from companion.control.controller import Controller
    from companion.estimation.predictor import DelayCompensator
    from mavio.wire import decode_commands, decode_state, encode_commands, encode_state
    from sim_bridge.engine import SimEngine
    from sim_bridge.server import PlayoutBuffer

    rng = random.Random(seed)
    ms = load_mission(mission).variant("improved")
    P = ms.vehicle
    eng = SimEngine.for_rate(ms, ms.controller.ftc_rate_hz)
    ctrl = Controller(P, ms.controller, ms.obstacles)
    comp = DelayCompensator(P, eng.interval_us, budget_s, eng.interval_steps)
    buf = PlayoutBuffer()
    states: dict[int, list] = {}
    datagrams: dict[int, list] = {}
    pending: dict[int, _Cmd] = {}
    last_seen = -1
    n = int(round(ms.duration_s * 1e6 / eng.interval_us))
    for k in range(n + 1):
        fields = encode_state(eng.measured(), eng.time_usec)
        if rng.random() >= loss:
            states.setdefault(k + rng.randint(0, max_delay), []).append(fields)
        for f in states.pop(k, []):
            if f.time_usec <= last_seen:  # reordered: the adapter drops it
                continue
            last_seen = f.time_usec

            def control(s, slot):
                u = encode_commands(ctrl.update(s, ms.target.at(s.t)).f, P)
                pending[slot] = _Cmd(slot, decode_commands(u, P))
                return pending[slot].f

            comp.compensate(decode_state(f), f.time_usec, control)
            for slot in [t for t in pending if t < f.time_usec]:
                del pending[slot]
            if rng.random() >= loss:
                datagrams.setdefault(k + rng.randint(0, max_delay), []).extend(pending.values())
        for c in datagrams.pop(k, []):
            buf.offer(c, eng.time_usec)
        cmd = buf.due(eng.time_usec)
        if k == n:
            break
        eng.step(cmd.f if cmd is not None else [0.0] * 4)
    tr, tgt = eng.truth(), ms.target.at(eng.t)
    z1 = sum((a - b) ** 2 for a, b in zip(tr.p, tgt.p)) ** 0.5
    return z1, len(eng.world.collisions), buf.stats.held


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--mission", type=Path, default=PAPER)
    ap.add_argument("--latency-budget", type=float, default=0.048, metavar="S",
                    help="the companion's latency budget (s, default 0.048: 20 ms each way and margin)")  # fmt: skip
    ap.add_argument("--plain", action="store_true", help="no delay compensation and no playout (the old path)")
    ap.add_argument("--loss", type=float, default=0.10)
    ap.add_argument("--jitter", type=float, default=0.020, metavar="S", help="maximum added delay (s)")
    ap.add_argument("--seed", type=int, default=3, help="the proxy's seed")
    ap.add_argument("--in-process", metavar="SEEDS", type=lambda t: [int(x) for x in t.split(",")],
                    help="fly the loop in one process instead, once per seed (e.g. 1,2,3)")  # fmt: skip
    a = ap.parse_args()
    if a.in_process:
        if a.plain:
            ap.error("--in-process flies the compensated loop; drop --plain")
        ok = 0
        print(f"{a.mission.name} in process, {a.loss:.0%} loss, 0–5 intervals of delay each way, "
              f"latency budget {a.latency_budget:g} s", flush=True)  # fmt: skip
        for seed in a.in_process:
            t0 = time.perf_counter()
            z1, collisions, held = fly_in_process(a.mission, a.latency_budget, a.loss, 5, seed)
            good = collisions == 0 and z1 < 0.5
            ok += good
            print(f"seed {seed}: collisions {collisions}, final |z1| {z1:.4f} m, {held} intervals without "
                  f"their own command [{time.perf_counter() - t0:.0f} s]", flush=True)  # fmt: skip
        print(f"{ok} of {len(a.in_process)} seeds met the line")
        return 0 if ok == len(a.in_process) else 1
    budget = None if a.plain else a.latency_budget
    how = "plain" if a.plain else f"latency budget {budget:g} s, playout"
    print(f"{a.mission.name}, real time, {a.loss:.0%} loss, 0–{a.jitter * 1e3:g} ms jitter, {how}", flush=True)
    ok = stalls = 0
    finals, peaks = [], []
    for i in range(a.runs):
        t0 = time.perf_counter()
        print(f"run {i + 1}/{a.runs} … ", end="", flush=True)
        try:
            r = run_mission_udp(load_mission(a.mission), speed=1.0, latency_budget_s=budget,
                                proxy={"loss": a.loss, "jitter_s": (0.0, a.jitter), "seed": a.seed})  # fmt: skip
        except (TimeoutError, LinkRunError) as e:
            stalls += 1
            print(f"stalled ({e}) after {time.perf_counter() - t0:.0f} s", flush=True)
            continue
        m = compute_metrics(r)
        z1, peak = m["final_tracking_error_m"], m["peak_height_m"]
        finals.append(z1)
        peaks.append(peak)
        good = r.completed and not r.collisions and z1 < 0.5
        ok += good
        sim = r.link["simulator"]
        extra = f", playout {sim['playout']}" if "playout" in sim else ""
        if not good:
            extra += f"; {_bursts(sim['deadline_miss_times_s'])}; events " + "; ".join(
                f"{t:.2f} s {text}" for t, text in r.events if "failsafe" in text or "collision" in text)
        print(f"completed {r.completed}, collisions {len(r.collisions)}, final |z1| {z1:.3f} m (target < 0.5), "
              f"peak {peak:.2f} m, failsafes {sum(text.startswith('failsafe:') for _, text in r.events)}, "
              f"{sim['deadline_misses']} of {sim['intervals']} intervals without their own command{extra} "
              f"[{time.perf_counter() - t0:.0f} s]", flush=True)  # fmt: skip
    med = f", median final |z1| {statistics.median(finals):.3f} m, median peak {statistics.median(peaks):.2f} m"
    print(f"{ok} of {a.runs} runs met the line (no collision, final |z1| < 0.5 m); {stalls} stalled"
          f"{med if finals else ''}")  # fmt: skip
    return 0 if ok == a.runs else 1


if __name__ == "__main__":
    sys.exit(main())
