"""Every benchmark in one table (`make bench`): each figure a median over repeats, each
comparison a ratio measured in the same run, written as JSON too (default out/bench.json)
with the machine it ran on, so changes can be compared over time.

Row groups, in order (`--only NAME...` picks some):
  tick       controller tick, µs median and p99 (target {controller_tick_us} µs)          bench_core
  step       physics step (RK4), µs (target {physics_step_us} µs, issue 2)              bench_core
  estimator  wrench estimator update, µs (target {estimator_update_us} µs, issue 7)        bench_core
  mission    in-process paper mission, real-time factor (target {paper_in_process_rtf}×)  bench_core
  fastpath   the same and the controller tick, interpreted (APF_PURE=1) beside compiled
  batch      the batch simulator against the same scenarios one by one (one process)
  campaign   1,000 × 40 s campaign on 2 workers, batch (target {campaign_batch_wall_s} s) and one by one
  udp        UDP lockstep paper mission, real-time factor (target {paper_udp_lockstep_rtf}×) bench_link
  sih        PX4 SIH and the UDP lockstep paper mission, back to back in pairs: the
             ratio ours / SIH (target {udp_lockstep_vs_sih}; PX4's build from ../shared/sitl/px4) bench_px4
  px4        PX4 SIH at its fastest and the paper-px4 lockstep mission (PX4 + sim-bridge +
             companion, target {px4_lockstep_mission_rtf}×, and / SIH {px4_lockstep_vs_sih}), back to back,
             with CPU per process                                          bench_px4
  ardupilot  the paper-ardupilot lockstep mission (ArduCopter JSON + sim-bridge +
             companion): real-time factor and CPU per process              bench_ardupilot
  replay     replay msg/s against pymavlink decoding every message (target {replay_vs_pymavlink};
             the reader alone {replay_decode_vs_pymavlink})                                    bench_replay
  rotorpy    hover-and-circle at 100 Hz and 1 kHz, ours and rotorpy's RTF (ours / rotorpy
             {rotorpy_ratio}, each within its error bound)                       bench_rotorpy
  rss        peak RSS of `companion run` (direct) and `sim-bridge`, MB    bench_rss
             (target {rss_mb} MB each), paper mission and (not --quick) 10 minutes

A later row is one function registered with @group("name"): it takes the Context and
returns Rows. Ratio ≥ 1 meets the target (for a comparison it is ours / theirs). Exit
code 0 when every group ran (whether or not it met its target), 1 when one failed to run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path

# the sibling bench modules, and the checkout itself (the tree being measured, with whatever it has built)
sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parent.parent)]

import bench_ardupilot  # noqa: E402
import bench_campaign  # noqa: E402
import bench_core  # noqa: E402
import bench_link  # noqa: E402
import bench_px4  # noqa: E402
import bench_replay  # noqa: E402
import bench_rotorpy  # noqa: E402  (rotorpy itself is imported only by its row)
import bench_rss  # noqa: E402
from targets import TARGETS, limit  # noqa: E402  (every target's one source)
from targets import text as target_text  # noqa: E402

from quadmodel.schema import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Row:
    """One line of the table."""

    key: str  # stable JSON name, e.g. "controller_tick_us"
    figure: str  # what a reader sees
    unit: str  # "µs", "×", "msg/s", "MB"
    median: float | None  # None: not measured (see note)
    p99: float | None = None
    target: str = ""  # e.g. "≤ 25"
    ratio: float | None = None  # ≥ 1 meets the target; for comparisons ours / theirs
    passed: bool | None = None  # None: no target
    runs: list[float] = field(default_factory=list)  # the value of each repeat
    note: str = ""
    extra: dict = field(default_factory=dict)


def at_most(key: str, figure: str, unit: str, runs: list[float], limit: float | None, **kw) -> Row:
    med = statistics.median(runs)
    ratio = None if limit is None else limit / med
    return Row(key, figure, unit, med, target="" if limit is None else f"≤ {limit:g}", ratio=ratio,
               passed=None if ratio is None else ratio >= 1.0, runs=runs, **kw)  # fmt: skip


def at_least(key: str, figure: str, unit: str, runs: list[float], limit: float, **kw) -> Row:
    med = statistics.median(runs)
    return Row(key, figure, unit, med, target=f"≥ {limit:g}", ratio=med / limit, passed=med >= limit, runs=runs,
               **kw)  # fmt: skip


@dataclass
class Context:
    quick: bool
    progress: Callable[[str], None]

    def reps(self, full: int, quick: int = 1) -> int:
        return quick if self.quick else full

    @cached_property
    def paper(self):
        return load_mission(bench_core.PAPER)


GROUPS: list[tuple[str, Callable[[Context], list[Row]]]] = []


def group(name: str):
    """Register a row-producing function under NAME (table order = registration order)."""

    def deco(fn: Callable[[Context], list[Row]]):
        GROUPS.append((name, fn))
        return fn

    return deco


@group("tick")
def _tick(ctx: Context) -> list[Row]:
    ctx.progress("controller tick")
    meds, p99s = bench_core.bench_tick(ctx.paper, n=1000 if ctx.quick else 5000, repeats=ctx.reps(7))
    r = at_most("controller_tick_us", "controller tick", "µs", meds, limit("controller_tick_us"),
                note="paper gains, APF every tick")  # fmt: skip
    r.p99 = statistics.median(p99s)
    r.extra["p99_runs"] = p99s
    return [r]


@group("step")
def _step(ctx: Context) -> list[Row]:
    ctx.progress("physics step")
    runs = bench_core.bench_step(ctx.paper, n=2000 if ctx.quick else 20000, repeats=ctx.reps(7))
    return [at_most("physics_step_us", "physics step (RK4, 1 kHz)", "µs", runs, limit("physics_step_us"))]


@group("estimator")
def _estimator(ctx: Context) -> list[Row]:
    ctx.progress("wrench estimator (flies the paper mission once for its states)")
    runs = bench_core.bench_estimator(ctx.paper, n=2000 if ctx.quick else 20000, repeats=ctx.reps(7))
    return [at_most("estimator_update_us", "wrench estimator update", "µs", runs, limit("estimator_update_us"))]


@group("mission")
def _mission(ctx: Context) -> list[Row]:
    n = ctx.reps(5)
    ctx.progress(f"in-process paper mission ×{n}")
    runs = bench_core.bench_mission(ctx.paper, repeats=n)
    return [at_least("paper_in_process_rtf", "paper mission, in-process", "×", runs, limit("paper_in_process_rtf"),
                     note=f"{min(runs):.0f}–{max(runs):.0f}× over runs")]  # fmt: skip


_PURE_MISSION = """
import json, sys
sys.path.insert(0, sys.argv[1])
import bench_core
from quadmodel import fastpath
from quadmodel.schema import load_mission
ms = load_mission(bench_core.PAPER)
tick = bench_core.bench_tick(ms, n=int(sys.argv[3]), repeats=int(sys.argv[2]))[0]
print(json.dumps({"mode": fastpath.activate(), "rtf": bench_core.bench_mission(ms, repeats=int(sys.argv[2])),
                  "tick_us": tick}))
"""


@group("fastpath")
def _fastpath(ctx: Context) -> list[Row]:
    """What the compiled core bought: the same in-process mission with the interpreted
    sources (APF_PURE=1, a child process) beside the compiled one, in the same run."""
    from quadmodel import fastpath

    n = ctx.reps(3)
    ctx.progress(f"in-process paper mission, interpreted (APF_PURE=1) and compiled ×{n}")
    env = dict(os.environ, APF_PURE="1")
    ticks = 1000 if ctx.quick else 5000
    out = subprocess.run([sys.executable, "-c", _PURE_MISSION, str(Path(__file__).resolve().parent), str(n),
                          str(ticks)], env=env, capture_output=True, text=True, timeout=900, check=True)  # fmt: skip
    pure = json.loads(out.stdout.strip().splitlines()[-1])
    comp = bench_core.bench_mission(ctx.paper, repeats=n)
    comp_tick = bench_core.bench_tick(ctx.paper, n=ticks, repeats=n)[0]
    mode = fastpath.activate()
    ratio = statistics.median(comp) / statistics.median(pure["rtf"])
    tick_ratio = statistics.median(pure["tick_us"]) / statistics.median(comp_tick)
    return [
        Row("controller_tick_interpreted_us", "controller tick, interpreted sources", "µs",
            statistics.median(pure["tick_us"]), runs=pure["tick_us"], note="APF_PURE=1"),
        Row("controller_tick_compiled_us", f"  {mode} (this process)", "µs", statistics.median(comp_tick),
            runs=comp_tick),
        Row("tick_fastpath_speedup", "  interpreted / compiled", "", tick_ratio, note="same run"),
        Row("paper_in_process_interpreted_rtf", "paper mission, interpreted sources", "×",
            statistics.median(pure["rtf"]), runs=pure["rtf"], note="APF_PURE=1"),
        Row("paper_in_process_compiled_rtf", f"  {mode} (this process)", "×", statistics.median(comp), runs=comp),
        Row("fastpath_speedup", "  compiled / interpreted", "", ratio, note="mypyc, same source, same bits"),
    ]  # fmt: skip


@group("batch")
def _batch(ctx: Context) -> list[Row]:
    """The batch simulator against the same scenarios flown one by one (one process):
    acceptance-sweep scenarios, improved variant."""
    from dataclasses import replace

    from companion.campaign.runner import specs_for
    from companion.campaign.sweep import load_sweep
    from companion.mission.batch_runner import run_batch
    from companion.mission.runner import run_mission

    n, dur = (16, 2.0) if ctx.quick else (500, 8.0)
    specs = specs_for(load_sweep(bench_campaign.SWEEP), n, ("improved",))
    mss = [replace(s.mission(), duration_s=dur) for s in specs]
    ctx.progress(f"batch simulator: {n} sweep scenarios × {dur:g} s as one array, then one by one")
    t0 = time.perf_counter()
    run_batch(mss)
    tb = time.perf_counter() - t0
    t0 = time.perf_counter()
    for m in mss:
        run_mission(m)
    to = time.perf_counter() - t0
    sim = n * dur
    return [
        Row("batch_rtf", f"batch of {n} scenarios (one process)", "×", sim / tb,
            note=f"{tb:.1f} s wall for {sim:.0f} sim-s"),
        Row("one_by_one_rtf", "  the same one by one", "×", sim / to, note=f"{to:.1f} s wall"),
        Row("batch_vs_one_by_one", "  batch / one by one", "", to / tb),
    ]  # fmt: skip


@group("campaign")
def _campaign(ctx: Context) -> list[Row]:
    """Issue 6's acceptance campaign: 1,000 × 40 s (improved) on 2 workers with the batch
    simulator (target ≤ 60 s), and one by one for the ratio; the rows must be the same."""
    from companion.campaign.runner import batch_executor, pool_executor, specs_for
    from companion.campaign.sweep import load_sweep

    runs = 40 if ctx.quick else 1000
    specs = specs_for(load_sweep(bench_campaign.SWEEP), runs, ("improved",))
    ctx.progress(f"campaign: {runs} runs × 40 s, batch simulator (2 arrays of {runs // 2}), then one by one")
    wb, rows_b = bench_campaign.fly(specs, batch_executor((runs + 1) // 2, 2), "batch")
    wo, rows_o = bench_campaign.fly(specs, pool_executor(2), "one by one")
    same = bench_campaign.row_key(rows_b) == bench_campaign.row_key(rows_o)
    ok = sum(r["success"] for r in rows_b)
    note = f"2 workers; {ok}/{runs} succeed; same rows as one by one: {same}"
    return [
        at_most("campaign_batch_wall_s", f"{runs} × 40 s campaign, batch simulator", "s", [wb],
                limit("campaign_batch_wall_s") if runs == 1000 else None, note=note),  # for 1,000 runs
        Row("campaign_one_by_one_wall_s", "  the same one by one", "s", wo, note="2 workers"),
        Row("campaign_one_by_one_vs_batch", "  one by one / batch", "", wo / wb),
    ]  # fmt: skip


@group("udp")
def _udp(ctx: Context) -> list[Row]:
    rtfs, e2e, splits = bench_link.measure(ctx.paper, ctx.reps(3), progress=ctx.progress)
    med_e2e = statistics.median(e2e)
    r = at_least("paper_udp_lockstep_rtf", "paper mission, UDP lockstep", "×", rtfs, limit("paper_udp_lockstep_rtf"),
                 note=f"end to end with sim-bridge start-up {med_e2e:.0f}×")  # fmt: skip
    r.extra = {"end_to_end_rtf": med_e2e, "end_to_end_runs": e2e,
               "split_us": {k: statistics.median(s[k] for s in splits) for k in splits[0]}}  # fmt: skip
    return [r]


@group("sih")
def _sih(ctx: Context) -> list[Row]:
    """A ratio that travels: PX4's own C++ simulator (SIH, PX4_SIM_SPEED_FACTOR=40, its
    time_boot_ms over wall time) and our UDP lockstep paper mission (sim-bridge + companion,
    as `companion mission run`), measured in pairs back to back on this machine; the ratio
    of each pair, and its median, is what compares across machines."""
    n = ctx.reps(3)
    sih_s = 5.0 if ctx.quick else 15.0
    sihs, udps, ratios = [], [], []
    for i in range(n):
        ctx.progress(f"sih: pair {i + 1}/{n}: PX4 SIH for {sih_s:g} s, then the UDP lockstep paper mission")
        sih = bench_px4.sih_speed(40.0, sih_s)
        rtfs, _, _ = bench_link.measure(ctx.paper, 1)
        sihs.append(sih["rtf"])
        udps.append(rtfs[0])
        ratios.append(rtfs[0] / sih["rtf"])
    ratio = statistics.median(ratios)
    load = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return [
        Row("px4_sih_rtf_paired", "PX4 SIH (sihsim_quadx, speed factor 40)", "×", statistics.median(sihs),
            runs=sihs, note=f"instance {bench_px4.INSTANCE}, {sih_s:g} s wall each"),
        Row("paper_udp_lockstep_rtf_paired", "  paper mission, UDP lockstep, same pairs", "×",
            statistics.median(udps), runs=udps),
        Row("udp_lockstep_vs_sih", "  UDP lockstep / PX4 SIH", "", ratio, target=target_text("udp_lockstep_vs_sih"),
            ratio=ratio / limit("udp_lockstep_vs_sih"), passed=ratio >= limit("udp_lockstep_vs_sih"),
            runs=ratios, note=f"median of {n} pairs, each back to back",
            extra={"load_average_after": load}),
    ]  # fmt: skip


@group("px4")
def _px4(ctx: Context) -> list[Row]:
    """PX4 SIH at its fastest and the PX4-in-the-loop lockstep mission, back to back."""
    sih = bench_px4.sih_speed(40.0, 5.0 if ctx.quick else 15.0)
    ctx.progress(f"px4: SIH {sih['rtf']:.1f}× real time")
    ls = bench_px4.lockstep_mission()
    share = ", ".join(f"{k} {v:.2f}" for k, v in ls["cpu_per_wall"].items())
    ratio = ls["rtf"] / sih["rtf"]
    rows = [Row("px4_sih_rtf", "PX4 SIH (sihsim_quadx, speed factor 40)", "×", sih["rtf"], extra=sih),
            at_least("px4_lockstep_mission_rtf", "paper-px4 mission, PX4 + sim-bridge + companion", "×",
                     [ls["rtf"]], limit("px4_lockstep_mission_rtf"), note=f"CPU per wall s: {share}", extra=ls),
            Row("px4_lockstep_vs_sih", "  PX4 lockstep mission / PX4 SIH", "", ratio,
                target=target_text("px4_lockstep_vs_sih"), ratio=ratio / limit("px4_lockstep_vs_sih"),
                passed=ratio >= limit("px4_lockstep_vs_sih"), note="same run, back to back")]  # fmt: skip
    return rows


@group("ardupilot")
def _ardupilot(ctx: Context) -> list[Row]:
    """The paper-ardupilot mission on sim-bridge's JSON physics; CPU per process over the run
    (ArduCopter is the shared -O0 build)."""
    ctx.progress("ardupilot: the paper-ardupilot lockstep mission")
    r = bench_ardupilot.lockstep_mission()
    share = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_share_of_run"].items())
    return [Row("ardupilot_lockstep_mission_rtf", "paper-ardupilot mission, ArduCopter + sim-bridge + companion",
                "×", r["rtf"] or 0.0, note=f"CPU per wall s over the run: {share}", extra=r)]  # fmt: skip


@group("replay")
def _replay(ctx: Context) -> list[Row]:
    """Two comparisons on the same tlog, measured in the same run: replay's whole pipeline
    (framing, CRC, vehicle detection, state path, estimator) against pymavlink decoding
    every message; and the like-for-like one, both decoding every message
    (bench_replay_decode.py: TlogFile frames, checks and decodes every record)."""
    import bench_replay_decode

    n = ctx.reps(5)
    ctx.progress(f"replay against pymavlink decoding every message ×{n}")
    raw, rep, n_raw, n_rep = bench_replay.measure(bench_replay.LOG, n)
    ratios = [b / a for a, b in zip(raw, rep)]
    mr, mp = statistics.median(raw), statistics.median(rep)
    ratio = statistics.median(ratios)
    ctx.progress(f"decode every message: companion TlogFile and pymavlink ×{n}")
    ref, mine, n_ref, n_mine = [], [], 0, 0
    for _ in range(n):
        t0 = time.perf_counter()
        n_ref = bench_replay_decode.pymavlink_all(bench_replay.LOG)
        ref.append(n_ref / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        n_mine = bench_replay_decode.companion_all(bench_replay.LOG)
        mine.append(n_mine / (time.perf_counter() - t0))
    dec = [b / a for a, b in zip(ref, mine)]
    dratio = statistics.median(dec)
    lim, dlim = limit("replay_vs_pymavlink"), limit("replay_decode_vs_pymavlink")
    return [
        Row("replay_msgs_per_s", "replay pipeline (real ArduCopter tlog)", "msg/s", mp, runs=rep,
            note=f"{n_rep} valid messages"),
        Row("pymavlink_raw_msgs_per_s", "  pymavlink decoding every message, same log", "msg/s", mr, runs=raw,
            note=f"{n_raw} valid messages"),
        Row("replay_vs_pymavlink", "  replay pipeline / pymavlink", "", ratio,
            target=target_text("replay_vs_pymavlink"), ratio=ratio / lim, passed=ratio >= lim, runs=ratios),
        Row("tlog_decode_all_msgs_per_s", "companion decoding every message (TlogFile)", "msg/s",
            statistics.median(mine), runs=mine, note=f"{n_mine} decoded"),
        Row("pymavlink_decode_all_msgs_per_s", "  pymavlink decoding every message", "msg/s", statistics.median(ref),
            runs=ref, note=f"{n_ref} decoded"),
        Row("replay_decode_vs_pymavlink", "  companion / pymavlink, both decoding all", "", dratio,
            target=target_text("replay_decode_vs_pymavlink"), ratio=dratio / dlim, passed=dratio >= dlim, runs=dec),
    ]  # fmt: skip


@group("rotorpy")
def _rotorpy(ctx: Context) -> list[Row]:
    """rotorpy twice: as shipped (its adaptive RK45 per step, what a user runs) and its own
    dynamics stepped by the fixed RK4 ours uses, at the same rate (the like-for-like row).
    A ratio passes only when ours is faster and both flights fly the task
    (bench_rotorpy.ERROR_BOUND_M on the tracking error)."""
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        return [Row("rotorpy", "rotorpy comparison", "×", None, passed=False,
                    note="not run: rotorpy is not installed (pip install -e '.[bench]'; make bench does)")]  # fmt: skip
    duration = 4.0 if ctx.quick else bench_rotorpy.DURATION_S
    base = ("ours", "rotorpy", "rotorpy-rk4")
    sims = base if ctx.quick else base + ("rotorpy-simulate",)
    res = bench_rotorpy.measure(duration_s=duration, repeats=ctx.reps(3), sims=sims, progress=ctx.progress)
    bound = bench_rotorpy.ERROR_BOUND_M
    rows = []
    for rate, r in res.items():
        tag = "1 kHz" if rate == "1000" else f"{rate} Hz"
        key = f"circle_{rate}hz"

        def err(d: dict) -> str:
            ok = "" if bench_rotorpy.flies_the_task(d) else " OVER the bound"
            return f"RMS err {d['rms_err_m'] * 100:.1f} cm, max {d['max_err_m'] * 100:.1f} cm{ok}"

        rows.append(Row(f"{key}_rotorpy_rtf", f"hover+circle {tag}: rotorpy as shipped", "×", r["rotorpy"]["rtf"],
                        runs=r["rotorpy"]["rtfs"], note=err(r["rotorpy"]) + " (solve_ivp RK45 per step)"))
        rows.append(Row(f"{key}_rotorpy_rk4_rtf", "  rotorpy's dynamics, fixed RK4 (like for like)", "×",
                        r["rotorpy-rk4"]["rtf"], runs=r["rotorpy-rk4"]["rtfs"], note=err(r["rotorpy-rk4"])))
        if "rotorpy-simulate" in r:
            s = r["rotorpy-simulate"]
            rows.append(Row(f"{key}_rotorpy_simulate_rtf", "  rotorpy via simulate()", "×", s["rtf"], runs=s["rtfs"],
                            note="with its IMU, mocap, estimator"))
        o = r["ours"]
        rows.append(Row(f"{key}_ours_rtf", "  ours (plant RK4 + Controller)", "×", o["rtf"], runs=o["rtfs"],
                        note=err(o), extra={"duration_s": duration, "error_bound_m": bound}))
        rows.append(Row(f"{key}_ours_vs_rotorpy", "  ours / rotorpy as shipped", "", r["ratio"],
                        target=target_text("rotorpy_ratio") + ", errors in bound", ratio=r["ratio"],
                        passed=r["passes"]))
        rows.append(Row(f"{key}_ours_vs_rotorpy_rk4", "  ours / rotorpy RK4", "", r["ratio_rk4"],
                        target=target_text("rotorpy_ratio") + ", errors in bound", ratio=r["ratio_rk4"],
                        passed=r["passes_rk4"]))
    return rows  # fmt: skip


@group("rss")
def _rss(ctx: Context) -> list[Row]:
    n = ctx.reps(3)
    ctx.progress(f"peak RSS of companion run and sim-bridge, paper mission ×{n} (in a small process)")
    runs = bench_rss.measure_isolated(bench_rss.PAPER, n)
    floor = max(runs["floor_mb"])
    rows = [
        at_most("rss_companion_run_mb", "peak RSS, companion run (direct)", "MB", runs["companion_mb"],
                limit("rss_mb"), note=f"max {max(runs['companion_mb']):.1f} MB; paper mission, lockstep"),
        at_most("rss_sim_bridge_mb", "peak RSS, sim-bridge serve", "MB", runs["sim_bridge_mb"],
                limit("rss_mb"),
                note=f"max {max(runs['sim_bridge_mb']):.1f} MB; floor {floor:.0f} MB (the measuring process)",
                extra={"floor_mb": floor}),
    ]  # fmt: skip
    if not ctx.quick:  # the same over a 10-minute flight: the in-memory logs grow with its length
        ctx.progress("peak RSS over the 10-minute mission (fault-free-10min.toml) ×1")
        long = bench_rss.measure_isolated(bench_rss.LONG, 1, timeout_s=900.0)
        rows += [
            at_most("rss_companion_run_10min_mb", "  companion run, 10-min mission", "MB", long["companion_mb"],
                    limit("rss_mb"),
                    note="fault-free-10min.toml, one run"),
            at_most("rss_sim_bridge_10min_mb", "  sim-bridge serve, 10-min mission", "MB", long["sim_bridge_mb"],
                    limit("rss_mb"), note="fault-free-10min.toml, one run"),
        ]  # fmt: skip
    return rows


# --- output --------------------------------------------------------------------------


def _num(v: float | None) -> str:
    if v is None:
        return "—"
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    return f"{v:,.0f}" if a >= 1000 else f"{v:.1f}" if a >= 10 else f"{v:.2f}"


def format_table(rows: list[Row]) -> str:
    head = ["figure", "median", "p99", "target", "ratio", "pass", "notes"]
    body = []
    for r in rows:
        unit = f" {r.unit}" if r.unit and r.unit != "×" else r.unit
        med = "—" if r.median is None else _num(r.median) + unit
        p99 = "" if r.p99 is None else _num(r.p99) + unit
        ok = "" if r.passed is None else "PASS" if r.passed else "FAIL"
        body.append([r.figure, med, p99, r.target, "" if r.ratio is None else f"{r.ratio:.2f}", ok, r.note])
    w = [max(len(x[i]) for x in [head] + body) for i in range(len(head))]
    right = {1, 2, 4}
    lines = ["  ".join(c.rjust(w[i]) if i in right else c.ljust(w[i]) for i, c in enumerate(head)).rstrip()]
    lines.append("  ".join("-" * n for n in w))
    for x in body:
        lines.append("  ".join(c.rjust(w[i]) if i in right else c.ljust(w[i]) for i, c in enumerate(x)).rstrip())
    return "\n".join(lines)


def machine_info() -> dict:
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    return {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "git_commit": git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": _cpu_model(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python_loop_s": python_loop_s(),
    }


def python_loop_s(n: int = 3_000_000) -> float:
    """This machine's pure-Python speed, to put an absolute figure in context: seconds for
    a loop of n float additions (best of 3; 0.56 s on the 2-core machine of issue 18)."""
    # at module level, as `python -c` runs it (names in a dict: ~4× a function's local loop)
    code = compile("t = perf()\nx = 0.0\nfor i in range(n):\n    x += 1.0\nt = perf() - t\n", "<loop>", "exec")
    best = math.inf
    for _ in range(3):
        env = {"perf": time.perf_counter, "n": n}
        exec(code, env)
        best = min(best, env["t"])
    return best


def compiled_modules() -> list[str]:
    """The project's modules this process loaded as compiled extensions (a fast path), if any."""
    out = []
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None) or ""
        if name.split(".")[0] in ("quadmodel", "mavio", "companion", "sim_bridge") and not f.endswith(".py"):
            out.append(name)
    return sorted(out)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def run(names: list[str], quick: bool, progress: Callable[[str], None]) -> list[Row]:
    """The chosen groups in table order; a group that fails becomes one FAIL row saying why,
    so a long run keeps what the others measured."""
    ctx = Context(quick, progress)
    rows: list[Row] = []
    for name, fn in GROUPS:
        if name not in names:
            continue
        try:
            rows += fn(ctx)
        except Exception as e:  # reported in the table and in the exit code
            why = (str(e).strip().splitlines() or [type(e).__name__])[-1][:160]
            progress(f"{name}: failed: {why}")
            rows.append(Row(f"{name}_error", f"{name}: not measured", "", None, passed=False,
                            note=f"error: {why}"))  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    names = [n for n, _ in GROUPS]
    doc = (__doc__ or "").format(**{k: target_text(k) for k in TARGETS})  # the targets from targets.py
    ap = argparse.ArgumentParser(prog="bench_all.py", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--json", metavar="PATH", default=str(ROOT / "out" / "bench.json"),
                    help="where to write the table as JSON (default out/bench.json)")  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="fewer repeats and shorter runs (a smoke test)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"only these row groups: {', '.join(names)}")
    a = ap.parse_args(argv)
    unknown = [n for n in a.only or [] if n not in names]
    if unknown:
        print(f"bench_all.py: error: --only {' '.join(unknown)}: unknown (choose from {', '.join(names)})",
              file=sys.stderr)  # fmt: skip
        return 2
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"[bench {time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    info = machine_info()
    rows = run(a.only or names, a.quick, progress)
    info["compiled_modules"] = compiled_modules()
    # beside the figures, as late as they are: the load and the loop time at the end too
    info["load_average_after"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    info["python_loop_s_after"] = python_loop_s()
    progress("done")
    commit = (info["git_commit"] or "?")[:10] + (" (dirty)" if info["git_dirty"] else "")
    load = info["load_average"]
    print(f"benchmarks{' (--quick)' if a.quick else ''} · {info['date']} · commit {commit} · {info['cpu_count']} CPUs"
          f" · Python {info['python']} · pure-Python loop (3 M float additions) {info['python_loop_s']:.2f} s"
          f" · load {'?' if load is None else f'{load[0]:.1f}'}")  # fmt: skip
    print(format_table(rows))
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"machine": info, "quick": a.quick, "wall_s": time.perf_counter() - t0, "rows": [asdict(r) for r in rows]}
    out.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    print(f"written to {out}")
    return 1 if any(r.key.endswith("_error") for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
