"""Where a UDP lockstep interval's time goes, on both processes, measured: the paper
mission flown over loopback MAVLink (sim-bridge + companion, as `companion mission run`)
with mavio.loopprof on (APF_LOOP_PROFILE), each process timing its own parts.

Parts (µs per control interval, exclusive): wait (poll and the spin before it: the
other process's turn, the loopback and the wake-up), socket (recvfrom, sendto), decode
(datagram framing/CRC/unpack, state adapter or command checks), encode (state or command
values → frames), tlog, control (target + controller tick), physics (the engine's
steps), state (truth and measured state), truth (the truth log), book (the companion's
log row, fault monitor, 10 Hz estimate), loop (the loop's own Python: the rest).

With --clock cpu each part is the process's CPU time, which a shared machine inflates
less (time spent preempted is left out); wall (default) is what the interval costs.

    python bench/bench_loop.py [--repeats N] [--clock wall|cpu] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.mission.udp_runner import run_mission_udp  # noqa: E402
from mavio import loopprof  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"
PROCESSES = ("companion", "sim-bridge")


def measure(ms, repeats: int = 1, clock: str = "wall") -> dict:
    """Fly ms over UDP lockstep `repeats` times, profiled: per process, the median µs per
    interval of each part, the interval, and the wrappers' own cost."""
    runs: dict[str, list[dict]] = {p: [] for p in PROCESSES}
    saved = {k: os.environ.get(k) for k in (loopprof.ENV, loopprof.CLOCK_ENV)}
    try:
        with tempfile.TemporaryDirectory(prefix="apf-loopprof-") as tmp:
            for i in range(repeats):
                folder = Path(tmp) / str(i)
                os.environ[loopprof.ENV] = str(folder)
                os.environ[loopprof.CLOCK_ENV] = clock
                if clock == "cpu":  # the companion's clock is chosen when loopprof is imported
                    loopprof._ns = loopprof.time.thread_time_ns
                else:
                    loopprof._ns = loopprof.time.perf_counter_ns
                run_mission_udp(ms, tlog_path=str(Path(tmp) / f"{i}.tlog"))
                for p in PROCESSES:
                    runs[p].append(json.loads((folder / f"{p}.json").read_text()))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        loopprof._ns = loopprof.time.perf_counter_ns
    out: dict = {"clock": clock, "repeats": repeats}
    for p, rs in runs.items():
        parts = sorted({k for r in rs for k in r["per_interval_us"]})
        calls = sum(statistics.median(r["calls_per_interval"].get(k, 0.0) for r in rs) for k in parts)
        ovh = statistics.median(r["overhead_ns_per_call"] for r in rs)
        out[p] = {"interval_us": statistics.median(r["interval_us"] for r in rs),
                  "per_interval_us": {k: statistics.median(r["per_interval_us"].get(k, 0.0) for r in rs)
                                      for k in parts},
                  "timed_calls_per_interval": calls, "overhead_ns_per_call": ovh,
                  "overhead_us_per_interval": calls * ovh / 1e3}  # fmt: skip
    return out


def format_table(res: dict) -> str:
    a, b = (res[p] for p in PROCESSES)
    parts = sorted(set(a["per_interval_us"]) | set(b["per_interval_us"]),
                   key=lambda k: -(a["per_interval_us"].get(k, 0.0) + b["per_interval_us"].get(k, 0.0)))  # fmt: skip
    lines = [f"µs per control interval ({res['clock']} clock, median of {res['repeats']})",
             f"  {'part':14s} {'companion':>10s} {'sim-bridge':>10s}"]  # fmt: skip
    for k in parts:
        lines.append(f"  {k:14s} {a['per_interval_us'].get(k, 0.0):10.1f} {b['per_interval_us'].get(k, 0.0):10.1f}")
    lines.append(f"  {'interval':14s} {a['interval_us']:10.1f} {b['interval_us']:10.1f}")
    lines.append(f"  {'(profiling)':14s} {a['overhead_us_per_interval']:10.1f} {b['overhead_us_per_interval']:10.1f}"
                 "   the wrappers' own cost, inside the parts")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_loop.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        print("bench_loop.py: error: --repeats must be at least 1", file=sys.stderr)
        return 2
    res = measure(load_mission(PAPER), a.repeats, a.clock)
    print(format_table(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
