"""What `companion replay` prints: per log in the file, its boots and armed flights, each
flight's estimate with σ and sample count (or why there is none), the model check, and
the re-runs. Warnings go to stderr, the rest to stdout."""

from __future__ import annotations

import math
import sys

from companion.replay.session import ReplayResult, summary


def _num(x: float | None, sd: float | None = None) -> str:
    """A value to the precision its σ allows (2 decimals at least, 3 where σ < 0.005)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if sd is None or math.isnan(sd):
        return f"{x:.2f}"
    digits = 3 if sd < 0.005 else 2
    return f"{x:.{digits}f} ± {sd:.{digits}f}"


def print_replay(r: ReplayResult) -> None:
    """Every log of the file, in order."""
    for k, part in enumerate([r, *r.others]):
        if k:
            print()
        _print_one(part)


def _print_one(r: ReplayResult) -> None:
    s = summary(r) if not r.others else {**summary(r), "other_logs": []}
    L = r.log
    for w in L.warnings:
        print(f"companion: warning: {w}", file=sys.stderr)
    v = s["vehicle"]
    head = f"log {L.log_index} of {L.logs_in_file} in " if L.logs_in_file > 1 else ""
    print(f"{head}{L.path}: {L.format}, {L.valid_messages} valid messages of {len(L.counts)} types, "
          f"{L.duration_s:.1f} s of state")  # fmt: skip
    print(f"vehicle: system {v['system']} component {v['component']}, {v['type']}, autopilot {v['autopilot']}")
    span = sum(b.t_end - b.t_start for b in L.boots)
    print(f"boots: {len(L.boots)} ({span:.1f} s of vehicle clock in all)"
          + "".join(f"; boot {b.index} {b.t_start:.1f}–{b.t_end:.1f} s (its clock {b.clock_start_s:.1f}–"
                    f"{b.clock_end_s:.1f} s)" for b in L.boots[:6]))  # fmt: skip
    if L.flights:
        print(f"armed flights: {len(L.flights)}"
              + "".join(f"; flight {f.index} (boot {f.boot}) {f.t_start:.1f}–{f.t_end:.1f} s"
                        + ("" if f.armed_recorded else " (no arming in the log: the whole boot)")
                        for f in L.flights[:8]))  # fmt: skip
    else:
        print("armed flights: none (the vehicle never armed in this log)")
    print(f"{r.mission_note}")
    if r.fit is not None:
        print(f"vehicle model check: {r.fit.note}")
    print(f"estimator: {r.estimator_note}")
    for e in r.per_flight:
        if e.rho is None:
            print(f"  flight {e.flight} {e.mode}: no estimate ({e.why_empty})")
            continue
        vals = ", ".join(_num(x, sd) for x, sd in zip(e.rho, e.sd or [None] * len(e.rho)))
        weak = (f"motor {e.weakest} is the weakest" if e.weakest else "no motor significantly weaker than another")
        end = ""
        if e.rho_end is not None:
            end = "; over its last third [" + ", ".join(_num(x, sd) for x, sd in zip(e.rho_end, e.sd_end)) + "]"
        print(f"  flight {e.flight} {e.mode}: ρ [{vals}] from {e.windows} windows, {e.samples} samples{end}; {weak}")
    if "wrench" in s:
        wr = s["wrench"]
        fin = ", ".join(_num(x, sd) for x, sd in zip(wr["final"], wr["sd_final"]))
        print(f"  wrench estimate (online) final [{fin}]; {len(wr['fault_events'])} fault event(s)")
        for te, text in wr["fault_events"][:10]:
            print(f"    [{te:7.2f} s] {text}")
    if "live_rerun" in s:
        lv = s["live_rerun"]
        print(f"live estimator re-run: {lv['compared']} published ρ̂ compared, max |Δ| {lv['max_abs_diff']:.2g} "
              f"(99 % within {lv['p99_abs_diff']:.2g}); final re-run {lv['final_rerun']}, published "
              f"{lv['final_published']}; fault events re-run {[t for _, t in lv['fault_events']]}, published "
              f"{[t for _, t in lv['published_fault_events']]}")  # fmt: skip
    if "planner" in s:
        pl = s["planner"]
        mins = ", ".join("—" if m is None else f"{m:.2f}" for m in pl["min_surface_clearance_m"])
        print(f"planner (goal: {pl['goal']}): min surface clearance [{mins}] m, "
              f"{len(pl['collisions'])} collision(s) of the recorded path, trapped {pl['trapped_s']:g} s")  # fmt: skip
        for c in pl["collisions"][:10]:
            print(f"  inside obstacle {c['obstacle']} from {c['t_start_s']:.2f} to {c['t_end_s']:.2f} s "
                  f"(deepest {c['min_clearance_m']:.2f} m)")  # fmt: skip
    if "rerun" in s:
        rr = s["rerun"]
        print(f"re-run: {rr['actuator_compared']} actuator messages, {rr['actuator_mismatches']} differ "
              f"(max |Δ| {rr['actuator_max_abs_diff']:g}); {rr['rho_compared']} ρ̂ values, {rr['rho_mismatches']} "
              f"differ (max |Δ| {rr['rho_max_abs_diff']:g}) → "
              f"{'identical' if rr['identical'] else 'DIFFERENT'}")  # fmt: skip
