"""`companion` command line: the edge where files, terminals and exit codes live.

Exit codes: 0 passed, 1 mission failed its criteria, 2 usage or config error.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.mission.metrics import compute_metrics, evaluate
from companion.mission.runner import run_mission
from companion.modes.record import RunResult
from mavio import signals
from quadmodel.mission import VARIANTS, Mission
from quadmodel.params import RHO_SOURCES
from quadmodel.schema import ConfigError, load_mission

if TYPE_CHECKING:
    from companion.autopilot.orchestrate import AutopilotOptions

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


class _Progress:
    """One status line: simulated time, real-time factor so far (a bar on a terminal,
    a line every 10 simulated seconds otherwise)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, t: float, total: float, events: list[tuple[float, str]] = ()) -> None:
        wall = time.perf_counter() - self.t0
        rtf = t / wall if wall > 0 else 0.0
        for te, text in events:
            print(f"{chr(13) if sys.stderr.isatty() else ''}  [{te:6.2f} s] {text}{' ' * 30}", file=sys.stderr)
        if sys.stderr.isatty():
            n = int(30 * t / total)
            print(f"\r  sim {t:5.1f}/{total:.0f} s [{'#' * n}{'.' * (30 - n)}] {rtf:5.1f}× real time", end="",
                  file=sys.stderr, flush=True)  # fmt: skip
        elif int(t) % 10 == 0:
            print(f"  sim {t:5.1f}/{total:.0f} s, {rtf:.1f}× real time", file=sys.stderr, flush=True)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def metrics_rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("collided", _fmt(m["collided"])),
        ("min clearance (m, to axis)", _fmt(m["min_clearance_m"])),
        ("min surface clearance (m)", _fmt(m["min_surface_clearance_m"])),
        ("first trap detected (s)", _fmt(m["first_trap_time_s"])),
        ("peak height (m)", _fmt(m["peak_height_m"])),
        ("max height within r_p, per obstacle (m)", _fmt(m["max_height_within_rp_m"])),
        ("rejoined target (s)", _fmt(m["rejoin_time_s"])),
        ("final |z1| (m)", _fmt(m["final_tracking_error_m"])),
        ("RMS |z1| after rejoin (m)", _fmt(m["rms_tracking_error_after_rejoin_m"])),
    ]
    for w in m["fault_windows"]:
        tag = f"[{w['start_s']:g}, {w['end_s']:g}] s"
        rows.append((f"max |z3| in fault {tag} (m)", _fmt(w["max_z3_m"])))
        rows.append((f"max |z4| in fault {tag}", _fmt(w["max_z4"])))
    for c in m["rho_convergence_time_s"]:
        rows.append((f"ρ̂ converged after onset {c['onset_s']:g} s (s/motor)", _fmt(c["motors"])))
    for c in m.get("estimate_convergence", []):
        rows.append((f"estimate within 0.05 after ρ → {_fmt(c['rho'])} at {c['t_s']:g} s (s)", _fmt(c["settle_s"])))
    rows += [
        ("ρ final", _fmt(m["rho_true_final"])),
        ("ρ̂ final (the FTC's)", _fmt(m["rho_hat_final"])),
        ("estimate final ± σ", f"{_fmt(m['estimate_final'])} ± {_fmt(m['estimate_sd_final'])}"),
        ("fault events", str(len(m["fault_events"]))),
        ("saturation time (s)", _fmt(m["saturation_time_s"])),
        ("tick mean / max (µs)", f"{m['tick_mean_us']:.1f} / {m['tick_max_us']:.1f}"),
        ("ticks over their period", _fmt(m["missed_deadlines"])),
        ("sim / wall time (s)", f"{m['sim_time_s']:.1f} / {m['wall_time_s']:.2f}"),
        ("real-time factor", _fmt(m["real_time_factor"])),
    ]
    if m.get("link"):
        sim = m["link"]["simulator"]
        rows.append(("simulator mode", sim["mode"]))
        rows.append(("deadlines missed (simulator)", f"{sim['deadline_misses']} of {sim['intervals']}"))
        if sim.get("caught_up_intervals"):
            rows.append(("intervals caught up (simulator)", str(sim["caught_up_intervals"])))
        rows.append(("link rx/tx packets (companion)", f"{m['link']['companion']['rx_packets']} / "
                     f"{m['link']['companion']['tx_packets']}"))  # fmt: skip
    return rows


def _print_table(header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    print(line)
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))


def _load(path: str) -> Mission:
    return load_mission(path)


def _default_tlog(ms: Mission, variant: str) -> str:
    return str(Path("out") / "tlogs" / f"{ms.name}-{variant}-{time.strftime('%Y%m%d-%H%M%S')}.tlog")


def _run_one(ms: Mission, variant: str, quiet: bool, in_process: bool = True, tlog: str | None = None,
             speed: float | None = None, signing_key: str | None = None,
             ) -> tuple[RunResult, dict[str, Any]]:  # fmt: skip
    mode = "lockstep" if speed is None else f"real time ×{speed:g}"
    how = "in-process" if in_process else f"over MAVLink (sim-bridge {mode}, UDP loopback)"
    if not quiet:
        print(
            f"companion: flying {ms.name} ({ms.source}) with variant {variant} {how}, {ms.duration_s:g} s simulated",
            file=sys.stderr,
        )
    prog = None if quiet else _Progress()
    if in_process:
        r = run_mission(ms, variant, progress=prog)
    else:
        from companion.mission.udp_runner import run_mission_udp

        r = run_mission_udp(ms, variant, tlog_path=tlog or _default_tlog(ms, variant), progress=prog, speed=speed,
                            signing_key=signing_key)  # fmt: skip
    if not quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    m = compute_metrics(r)
    m["completed"] = r.completed
    if not in_process:
        m["tlog"] = tlog or r.tlog
    if r.interrupted:
        m["interrupted"] = True
    return r, m


def cmd_mission_autopilot(a: argparse.Namespace) -> int:
    """--autopilot px4: sim-bridge + a stock PX4 SITL + this companion in OFFBOARD, scored on the truth."""
    from companion.autopilot.ardupilot import ArduPilotNotFound
    from companion.autopilot.dispatch import fly
    from companion.autopilot.flight import FlightError
    from companion.autopilot.orchestrate import CannotFly
    from companion.autopilot.px4 import Px4NotFound

    ardu = a.autopilot.startswith("ardupilot")
    if _ardupilot_flag_misused(a, ardu):
        return EXIT_USAGE
    params = _autopilot_params(a.param)
    if params is None:
        return EXIT_USAGE
    if _autopilot_option_misused(a):
        return EXIT_USAGE
    ms = _load(a.mission)
    if a.seed is not None:
        ms = replace(ms, seed=a.seed)
    out = Path(a.out) if a.out else Path("out") / f"{ms.name}-{a.autopilot}"
    opt = _autopilot_options(a, out, params)
    try:
        m, _ = fly(a.mission, ms, opt, log=lambda s: print(s, file=sys.stderr, flush=True))
    except (Px4NotFound, ArduPilotNotFound, CannotFly) as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except FlightError as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"companion: stopped by a signal; {'ArduCopter' if ardu else 'PX4 and sim-bridge'} stopped",
              file=sys.stderr)  # fmt: skip
        return signals.exit_code()
    return _report_autopilot_run(a, ms, m, out, ardu)


def _ardupilot_flag_misused(a: argparse.Namespace, ardu: bool) -> bool:
    """An ArduPilot-only flag given for PX4 (printed as a usage error)."""
    for flag, bad in (("--setpoint", a.setpoint != "position" and not ardu), ("--param", a.param and not ardu),
                      ("--gcs", a.gcs is not None and not ardu)):  # fmt: skip
        if bad:
            print(f"companion: error: {flag} is for --autopilot ardupilot-sitl or ardupilot", file=sys.stderr)
            return True
    return False


def _autopilot_params(kvs: list[str]) -> dict[str, float] | None:
    """--param NAME=VALUE … as a dict (None, the error printed, where one is not NAME=number)."""
    params: dict[str, float] = {}
    for kv in kvs:
        name, eq, value = kv.partition("=")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            eq = ""
        if not eq or not name.strip():
            print(f"companion: error: --param {kv!r}: expected NAME=VALUE with a number", file=sys.stderr)
            return None
    return params


def _autopilot_option_misused(a: argparse.Namespace) -> bool:
    """An option autopilot runs do not take, no mission, or --speed/--instance out of range (printed)."""
    for flag, bad in (("--in-process", a.in_process), ("--from-campaign", a.from_campaign),
                      ("--signing-key", a.signing_key), ("--variant", a.variant != "improved")):  # fmt: skip
        if bad:
            print(f"companion: error: {flag} is not for --autopilot runs", file=sys.stderr)
            return True
    if not a.mission:
        print("companion: error: MISSION.toml is required", file=sys.stderr)
        return True
    if a.speed is not None and not (a.speed > 0.0 and math.isfinite(a.speed)):
        print(f"companion: error: --speed {a.speed:g}: a positive factor", file=sys.stderr)
        return True
    if not 0 <= a.instance <= 9:
        print(f"companion: error: --instance {a.instance}: 0..9", file=sys.stderr)
        return True
    return False


def _autopilot_options(a: argparse.Namespace, out: Path, params: dict[str, float]) -> AutopilotOptions:
    """The command line as the orchestration's AutopilotOptions."""
    from companion.autopilot.orchestrate import AutopilotOptions

    return AutopilotOptions(a.autopilot, a.px4, a.instance, a.speed, out, a.seed, a.quiet,
                            planner_uses_estimate=a.planner == "estimate", client=a.client,
                            estimate=a.autopilot != "ardupilot-sitl", ardupilot_dir=a.ardupilot,
                            ardupilot_params=params, gcs=a.gcs, setpoint=a.setpoint)  # fmt: skip


def _report_autopilot_run(a: argparse.Namespace, ms: Mission, m: dict[str, Any], out: Path, ardu: bool) -> int:
    """Judge an autopilot flight, print its metrics and criteria, write metrics.json; the exit code."""
    from companion.autopilot.orchestrate import evaluate_autopilot

    checks = evaluate_autopilot(m, ms)
    passed = all(ok for _, ok, _ in checks)
    m["passed"] = passed
    m["checks"] = [{"check": n, "passed": ok, "value": d} for n, ok, d in checks]
    version = m.get("px4_version") or m.get("autopilot_version")
    print(f"mission {ms.name} · autopilot {a.autopilot} ({version}) · seed {ms.seed}")
    rows = [[k, json.dumps(m.get(k))] for k in ("min_surface_clearance_m", "min_clearance_per_obstacle_m",
            "first_trap_time_s", "trap_escaped_time_s", "peak_height_m", "final_tracking_error_m",
            "estimate_final", "estimate_onsets", "estimator_fault_events",
            "mission_real_time_factor", "px4_ulog", "truth_log", "tlog") + (("dataflash_log", "scored_on",
            "position_estimate_vehicle_s", "takeoff_s") if ardu else ()) if k in m or not ardu]  # fmt: skip
    _print_table(["metric", "value"], rows)
    print()
    _print_table(["criterion", "result", "value"], [[n, "PASS" if ok else "FAIL", d] for n, ok, d in checks])
    print(f"\n{'PASSED' if passed else 'FAILED'}")
    json_path = Path(a.json) if a.json else out / "metrics.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(m, indent=2) + "\n")
    print(f"metrics written to {json_path}")
    return EXIT_OK if passed else EXIT_FAILED


def cmd_mission_run(a: argparse.Namespace) -> int:
    """`companion mission run`: fly one mission (in-process or over MAVLink), judge it, write what was asked."""
    if a.autopilot is not None:
        return cmd_mission_autopilot(a)
    got = _mission_to_run(a)
    if isinstance(got, int):
        return got
    ms, row, scenario = got
    if a.seed is not None:
        ms = replace(ms, seed=a.seed)
    bad = _run_option_error(a)
    if bad is not None:
        return bad
    r, m = _run_one(ms, a.variant, a.quiet, a.in_process, a.tlog, a.speed, a.signing_key)
    if r.interrupted:
        print(f"companion: stopped by a signal at t = {r.log['t'][-1] if len(r.log.data) else 0.0:.2f} s; "
              f"the session so far is in {r.tlog}", file=sys.stderr)  # fmt: skip
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(m, indent=2) + "\n")
            print(f"metrics (partial) written to {a.json}")
        return signals.exit_code()
    passed = _judge_and_print_run(a, ms, r, m, row, scenario)
    _write_run_outputs(a, r, m)
    return EXIT_OK if passed else EXIT_FAILED


def _mission_to_run(a: argparse.Namespace) -> tuple[Mission, dict[str, Any] | None, dict[str, Any] | None] | int:
    """The mission file's, or a campaign row's (with the row and its scenario); an exit code on a usage error."""
    row = scenario = None
    if a.from_campaign:
        from companion.campaign.cli import campaign_mission

        if a.mission:
            print("companion: error: give MISSION.toml or --from-campaign ROWS:RUN, not both", file=sys.stderr)
            return EXIT_USAGE
        if a.out:
            print("companion: error: --out's report replays against a mission file; with --from-campaign use "
                  "--json, --plots or --tlog", file=sys.stderr)  # fmt: skip
            return EXIT_USAGE
        sim_file_dir = None if a.in_process else Path("out") / "campaigns" / "missions"  # what sim-bridge reads
        ms, row, scenario = campaign_mission(a.from_campaign, a.variant, sim_file_dir)
    elif not a.mission:
        print("companion: error: MISSION.toml (or --from-campaign ROWS:RUN) is required", file=sys.stderr)
        return EXIT_USAGE
    else:
        ms = _load(a.mission)
    return ms, row, scenario


def _run_option_error(a: argparse.Namespace) -> int | None:
    """Options the in-process run does not take, or a signing key that does not load: EXIT_USAGE (printed).
    --out fills in the default --tlog and --json under it."""
    if a.speed is not None and a.in_process:
        print("companion: error: --speed runs the simulator in real time over MAVLink; drop --in-process",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    if a.out:
        if a.in_process:
            print("companion: error: --out records a MAVLink session; drop --in-process", file=sys.stderr)
            return EXIT_USAGE
        a.tlog = a.tlog or str(Path(a.out) / "session.tlog")
        a.json = a.json or str(Path(a.out) / "metrics.json")
    if a.signing_key and a.in_process:
        print("companion: error: --signing-key signs the MAVLink link; drop --in-process", file=sys.stderr)
        return EXIT_USAGE
    if a.signing_key:
        from mavio.link import SigningError, load_signing_key

        try:
            load_signing_key(a.signing_key)
        except SigningError as e:
            print(f"companion: error: {e}", file=sys.stderr)
            return EXIT_USAGE
    return None


def _judge_and_print_run(a: argparse.Namespace, ms: Mission, r: RunResult, m: dict[str, Any],
                         row: dict[str, Any] | None, scenario: dict[str, Any] | None) -> bool:  # fmt: skip
    """The mission's criteria into the metrics, the tables (and the campaign row's comparison) printed; passed?"""
    checks = evaluate(m, r)
    passed = all(ok for _, ok, _ in checks)
    m["passed"] = passed
    m["checks"] = [{"check": n, "passed": ok, "value": d} for n, ok, d in checks]
    m["seed"] = ms.seed
    print(f"mission {ms.name} · variant {a.variant} · seed {ms.seed}")
    _print_table(["metric", "value"], [list(x) for x in metrics_rows(m)])
    print()
    _print_table(["criterion", "result", "value"], [[n, "PASS" if ok else "FAIL", d] for n, ok, d in checks])
    if a.from_campaign:
        from companion.campaign.cli import compare_with_row, print_comparison

        m["campaign_row"] = compare_with_row(r, m, row, scenario, ms.seed)
        print_comparison(m["campaign_row"])
    print(f"\n{'PASSED' if passed else 'FAILED'}")
    return passed


def _write_run_outputs(a: argparse.Namespace, r: RunResult, m: dict[str, Any]) -> None:
    """What the command line asked for: metrics JSON, plots, the HTML report of the recorded session."""
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(m, indent=2) + "\n")
        print(f"metrics written to {a.json}")
    if a.plots:
        from companion.mission.plots import write_plots

        paths = write_plots(r, a.plots)
        print(f"plots written: {', '.join(str(p) for p in paths)}")
    if a.out:
        from companion.replay.report import write_report
        from companion.replay.session import replay, report_data

        rr = replay(a.tlog, a.mission)
        print(f"report written to {write_report(report_data(rr, m), Path(a.out) / 'report.html')}")


def cmd_mission_compare(a: argparse.Namespace) -> int:
    ms = _load(a.mission)
    if a.seed is not None:
        ms = replace(ms, seed=a.seed)
    results = {}
    if a.rho_sources:
        # the improved variant with each source of the FTC's ρ̂, side by side
        variants = [f"ρ̂ {src}" for src in a.rho_sources]
        for src, label in zip(a.rho_sources, variants):
            msv = replace(ms, controller=replace(ms.controller, rho_source=src))
            r, m = _run_one(msv, "improved", a.quiet, a.in_process)
            _judge(m, r)
            results[label] = m
    else:
        variants = a.variants or list(VARIANTS)
        for v in variants:
            r, m = _run_one(ms, v, a.quiet, a.in_process)
            _judge(m, r)
            results[v] = m
    if a.summary:
        print(f"mission {ms.name} · seed {ms.seed} · the mission's criteria per variant")
        print_verdicts(results)
        return _write_compare_json(a, results)
    labels = [k for k, _ in metrics_rows(results[variants[0]])] + ["passes mission criteria"]
    cols = {v: [x for _, x in metrics_rows(results[v])] + [_fmt(results[v]["passed"])] for v in variants}
    print(f"mission {ms.name} · seed {ms.seed}")
    _print_table(["metric"] + variants, [[lab] + [cols[v][i] for v in variants] for i, lab in enumerate(labels)])
    if "improved" in results and "no-ftc" in results:
        print("\nno-FTC / improved, per fault window (> 1: no-FTC is worse):")
        for wi, wn in zip(results["improved"]["fault_windows"], results["no-ftc"]["fault_windows"]):
            parts = []
            for key in ("max_z3_m", "max_z4", "rms_z3_m", "rms_z4"):
                ratio = wn[key] / wi[key] if wi[key] else float("inf")
                parts.append(f"{key.removesuffix('_m')} ×{ratio:.3g}")
            print(f"  [{wi['start_s']:g}, {wi['end_s']:g}] s: " + ", ".join(parts))
    print("\nthe mission's criteria per variant:")
    print_verdicts(results)
    return _write_compare_json(a, results)


def _judge(m: dict[str, Any], r: RunResult) -> None:
    checks = evaluate(m, r)
    m["passed"] = all(ok for _, ok, _ in checks)
    m["checks"] = [{"check": n, "passed": ok, "value": d} for n, ok, d in checks]


def print_verdicts(results: dict[str, dict[str, Any]], shown: int = 3) -> None:
    """One line per variant: PASS, or FAIL with the first `shown` criteria it failed (in the
    mission's order: safety, trap, tracking, estimate, fault windows) and their values; the
    JSON (--json) has every check."""
    width = max(len(v) for v in results)
    for v, m in results.items():
        failed = [c for c in m["checks"] if not c["passed"]]
        n = len(m["checks"])
        if not failed:
            print(f"  {v.ljust(width)}  PASS  all {n} criteria")
        else:
            what = "; ".join(f"{c['check']} ({c['value']})" for c in failed[:shown])
            more = f"; +{len(failed) - shown} more" if len(failed) > shown else ""
            print(f"  {v.ljust(width)}  FAIL  {len(failed)} of {n}: {what}{more}")
    print_what_each_buys(results)


# the variant that lacks a part of the design → that part, for "what each part buys"
_PARTS = (("no-ftc", "the fault-tolerant controller"), ("traditional", "the height factor (over Khatib's field)"),
          ("literal-height", "the clearance-height form (over the paper's literal height)"))  # fmt: skip


def print_what_each_buys(results: dict[str, dict[str, Any]], shown: int = 3) -> None:
    """Where improved passes a criterion that a variant without one part fails, that part
    buys it: one line per part, naming the first `shown` such criteria."""
    if "improved" not in results:
        return
    ok = {c["check"] for c in results["improved"]["checks"] if c["passed"]}
    lines = []
    for variant, part in _PARTS:
        if variant not in results:
            continue
        bought = [c["check"] for c in results[variant]["checks"] if not c["passed"] and c["check"] in ok]
        if bought:
            more = f" and {len(bought) - shown} more" if len(bought) > shown else ""
            lines.append(f"  {part}: {'; '.join(bought[:shown])}{more}")
        else:
            lines.append(f"  {part}: nothing on this mission ({variant} meets every criterion improved meets)")
    if lines:
        print("what each part buys (criteria improved meets and the variant without the part fails):")
        print("\n".join(lines))


def _write_compare_json(a: argparse.Namespace, results: dict[str, dict[str, Any]]) -> int:
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(results, indent=2) + "\n")
        print(f"metrics written to {a.json}")
    return EXIT_OK


class _Bar:
    """A percentage bar on a terminal (stderr); silent when stderr is not a terminal."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.shown = -1

    def __call__(self, fraction: float) -> None:
        if not self.tty:
            return
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        if pct != self.shown:
            self.shown = pct
            n = pct * 30 // 100
            print(f"\r  {self.label} [{'#' * n}{'.' * (30 - n)}] {pct:3d} %", end="", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.tty and self.shown >= 0:
            print(file=sys.stderr)


def _replay(a: argparse.Namespace, estimator: str):
    from companion.logs.tlog_reader import LogError
    from companion.replay.session import replay

    bar = _Bar(f"reading {Path(a.log).name}") if not a.quiet else None
    try:
        return replay(a.log, a.mission, estimator, bar)
    except (LogError, ConfigError) as e:
        if bar:
            bar.done()
        print(f"companion: error: {e}", file=sys.stderr)
        return None
    finally:
        if bar:
            bar.done()


def cmd_replay(a: argparse.Namespace) -> int:
    from companion.replay.session import report_data, summary, write_csv

    r = _replay(a, a.estimator)
    if r is None:
        return EXIT_USAGE
    if a.flight is not None and not 1 <= a.flight <= len(r.log.flights):
        print(f"companion: error: --flight {a.flight}: the log has {len(r.log.flights)} armed flight(s)",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    from companion.replay.text import print_replay

    s = summary(r)
    print_replay(r)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(s, indent=2, default=float) + "\n")
        print(f"summary written to {a.json}")
    if a.csv:
        print(f"samples written to {write_csv(r, a.csv)}")
    if a.plots or a.report:
        from companion.replay.report import render_figures, write_report

        d = report_data(r, flight=a.flight)
        if a.plots:
            out = Path(a.plots)
            out.mkdir(parents=True, exist_ok=True)
            for stem, _, png in render_figures(d):
                (out / f"{stem}.png").write_bytes(png)
            print(f"figures written to {out}")
        if a.report:
            print(f"report written to {write_report(d, a.report)}")
    return EXIT_OK


def cmd_report(a: argparse.Namespace) -> int:
    """A run directory (from `mission run --out`) or a log → one HTML page."""
    from companion.replay.report import write_report
    from companion.replay.session import report_data

    src = Path(a.source)
    metrics = None
    if src.is_dir():
        logs = sorted(src.glob("*.tlog")) + sorted(src.glob("*.ulg"))
        if not logs:
            print(f"companion: error: {src}: no .tlog or .ulg in this directory", file=sys.stderr)
            return EXIT_USAGE
        a.log = str(logs[0])
        mfile = src / "metrics.json"
        if mfile.is_file():
            try:
                metrics = json.loads(mfile.read_text())
            except ValueError:
                print(f"companion: warning: {mfile}: not valid JSON, left out", file=sys.stderr)
        out = Path(a.out) if a.out else src / "report.html"
    else:
        a.log = str(src)
        out = Path(a.out) if a.out else src.with_suffix(".html")
    r = _replay(a, "auto")
    if r is None:
        return EXIT_USAGE
    for w in r.log.warnings:
        print(f"companion: warning: {w}", file=sys.stderr)
    path = write_report(report_data(r, metrics), out)
    print(f"report written to {path} (open it in a browser)")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The `companion` command line: one helper per subcommand, in the order `--help` lists them."""
    from companion.campaign.cli import add_parser as add_campaign_parser

    p = _Parser(
        prog="companion",
        description="Fault-tolerant obstacle-avoidance companion: improved APF + adaptive backstepping FTC "
        "(Zhao, Hao, Wu 2023). Exit codes: 0 passed, 1 mission failed, 2 usage/config error.",
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND", parser_class=_Parser)
    _add_mission_parser(sub)
    _add_run_parser(sub)
    _add_replay_parser(sub)
    _add_report_parser(sub)
    add_campaign_parser(sub)
    return p


def _add_mission_parser(sub: Any) -> None:
    """`companion mission` and its actions run, compare and validate."""
    mp = sub.add_parser("mission", help="run scripted missions", description="Run scripted missions in-process.")
    msub = mp.add_subparsers(dest="mcmd", required=True, metavar="ACTION", parser_class=_Parser)
    run = _add_mission_run_parser(msub)
    _add_mission_run_autopilot_options(run)
    run.set_defaults(func=cmd_mission_run)
    _add_mission_compare_parser(msub)
    _add_mission_validate_parser(msub)


def _add_mission_run_parser(msub: Any) -> argparse.ArgumentParser:
    """`mission run`: the in-process and MAVLink options (the autopilot ones follow)."""
    from companion.campaign.cli import ROWSPEC_HELP

    run = msub.add_parser(
        "run",
        help="fly one mission and check its pass criteria",
        description="Fly MISSION.toml with the truth model in-process, print the SPEC §9 metrics "
        "and the mission's own criteria. Exit 0 when every criterion passes, 1 otherwise.",
    )
    run.add_argument("mission", metavar="MISSION.toml", nargs="?", help="mission file (see configs/missions/)")
    run.add_argument(
        "--variant",
        choices=VARIANTS,
        default="improved",
        help="controller variant: improved APF + FTC (default), traditional APF, no FTC (ρ̂ frozen "
        "at 1), or the paper-literal height factor",
    )
    run.add_argument("--json", metavar="PATH", help="write the metrics as JSON")
    run.add_argument("--plots", metavar="DIR", help="write PNG figures (errors, 3D path, ρ̂, thrusts)")
    run.add_argument("--seed", type=int, help="override the mission's noise seed")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument(
        "--in-process",
        action="store_true",
        help="fly the truth model in this process instead of over MAVLink (same trajectory, faster)",
    )
    run.add_argument("--tlog", metavar="PATH", help="where to record the MAVLink session (default out/tlogs/…)")
    run.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing on the sim link (a 0600 key file)")
    run.add_argument("--out", metavar="DIR", help="a run directory: session.tlog, metrics.json and report.html "
                     "(open it in a browser; `companion report DIR` remakes it)")  # fmt: skip
    run.add_argument("--speed", type=float, metavar="FACTOR",
                     help="real-time mode: the simulator runs at FACTOR × wall clock instead of lockstep and "
                     "counts missed control deadlines")  # fmt: skip
    run.add_argument("--from-campaign", metavar="ROWS:RUN", help=ROWSPEC_HELP)
    return run


def _add_mission_run_autopilot_options(run: argparse.ArgumentParser) -> None:
    """`mission run --autopilot …`: the options of flights with a real autopilot."""
    run.add_argument("--autopilot", choices=("px4", "px4-sih", "ardupilot-sitl", "ardupilot"),
                     help="fly the mission with a real autopilot: px4 starts sim-bridge and PX4 SITL (none_iris), "
                     "takes off, flies the APF reference in OFFBOARD on the vehicle's clock, lands, and scores "
                     "the flight on sim-bridge's truth (metrics.json in --out, default out/NAME-px4); px4-sih "
                     "flies PX4's own physics (SIH) given the mission's vehicle: obstacles virtual, no faults, "
                     "scored on PX4's estimate; ardupilot-sitl flies a stock ArduCopter on its own physics "
                     "(run-arducopter +) in GUIDED: obstacles virtual, no faults, scored on its estimate; ardupilot "
                     "starts sim-bridge's JSON physics and ArduCopter (run-arducopter JSON) on it, flies GUIDED, "
                     "scores on the truth")  # fmt: skip
    run.add_argument("--ardupilot", metavar="DIR", help="ArduCopter SITL build (run-arducopter, arducopter); default "
                     "$ARDUPILOT_SITL_DIR, else ../shared/sitl/ardupilot")  # fmt: skip
    run.add_argument("--setpoint", choices=("position", "attitude"), default="position",
                     help="--autopilot ardupilot-sitl: SET_POSITION_TARGET_LOCAL_NED (p_d, v_d) or SET_ATTITUDE_TARGET "
                     "(attitude, and thrust as thrust: GUID_OPTIONS bit 3, scaled by MOT_THST_HOVER)")  # fmt: skip
    run.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="--autopilot ardupilot-sitl: an ArduCopter parameter from boot (repeatable), e.g. "
                     "SIM_ENGINE_FAIL=4 SIM_ENGINE_MUL=0.6")  # fmt: skip
    run.add_argument("--gcs", type=_udp_url, metavar="udp:HOST:PORT",
                     help="--autopilot ardupilot-sitl: ArduCopter's second MAVLink port (SERIAL1) sends there, for "
                     "a ground station beside the companion")  # fmt: skip
    run.add_argument("--px4", metavar="DIR", help="PX4 SITL build (bin/px4, etc/); default $PX4_SITL_DIR, else "
                     "../shared/sitl/px4")  # fmt: skip
    run.add_argument("--planner", choices=("estimate", "nominal"), default="estimate",
                     help="--autopilot: bound the planner's force by the lift the live ρ̂ says is left (estimate, "
                     "default) or by the nominal motors (nominal)")  # fmt: skip
    run.add_argument("--client", choices=("pymavlink", "mavsdk"), default="pymavlink",
                     help="--autopilot px4: the OFFBOARD client (pymavlink, default: less CPU and latency; mavsdk: "
                     "MAVSDK's Action/Offboard/Telemetry, raw telemetry through MavlinkDirect)")  # fmt: skip
    run.add_argument("--instance", type=int, default=0,
                     help="PX4 instance 0..9 (simulator TCP 4560+N, offboard UDP 14540+N); ArduCopter instance "
                     "0..9 (MAVLink UDP 14550+10N, JSON 9002+10N)")  # fmt: skip


def _add_mission_compare_parser(msub: Any) -> None:
    """`mission compare`: the variants (or ρ̂ sources) side by side."""
    cmp_ = msub.add_parser(
        "compare",
        help="fly the four variants and print them side by side",
        description="Fly MISSION.toml with each variant and print the metrics side by side, "
        "with the no-FTC/improved error ratios per fault window.",
    )
    cmp_.add_argument("mission", metavar="MISSION.toml")
    cmp_.add_argument("--variants", nargs="+", choices=VARIANTS, help="subset of variants (default: all four)")
    cmp_.add_argument("--rho-sources", nargs="+", choices=RHO_SOURCES, metavar="SOURCE",
                      help="instead of variants: the improved variant with each source of the FTC's ρ̂ "
                      "(adaptive, wrench, fused)")  # fmt: skip
    cmp_.add_argument("--json", metavar="PATH", help="write every variant's metrics as JSON")
    cmp_.add_argument("--seed", type=int, help="override the mission's noise seed")
    cmp_.add_argument("--quiet", action="store_true", help="no progress output")
    cmp_.add_argument("--in-process", action="store_true", help="fly in this process instead of over MAVLink")
    cmp_.add_argument("--summary", action="store_true",
                      help="only the verdicts: a line per variant, the criteria it failed and their values")
    cmp_.set_defaults(func=cmd_mission_compare)



def _add_mission_validate_parser(msub: Any) -> None:
    """`mission validate`: load and check a mission file only."""
    val = msub.add_parser(
        "validate",
        help="check a mission file and exit",
        description="Load and validate MISSION.toml; print a one-line summary.",
    )
    val.add_argument("mission", metavar="MISSION.toml")
    val.set_defaults(func=cmd_mission_validate)



def _add_run_parser(sub: Any) -> None:
    """`companion run`: a live simulator or vehicle over MAVLink."""
    rn = sub.add_parser(
        "run",
        help="fly against a live simulator or vehicle over MAVLink",
        description="Run the companion against a MAVLink endpoint. Direct mode flies a simulator speaking the "
        "PX4 simulator API (e.g. `sim-bridge serve`) with the adaptive FTC sending HIL_ACTUATOR_CONTROLS; "
        "ρ̂ and D̄̂ go to --gcs as NAMED_VALUE_FLOAT RHO1..4/DBAR1..4 and DEBUG_FLOAT_ARRAY RHO_HAT.",
    )
    rn.add_argument("mission", metavar="MISSION.toml", help="mission (target, obstacles, gains)")
    rn.add_argument("--mode", choices=("direct", "offboard"), default="direct",
                    help="direct: fly a simulator with motor commands; offboard: position setpoints to a stock "
                    "PX4/ArduPilot (listen with --connect udpin:HOST:PORT)")  # fmt: skip
    rn.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4", help="offboard mode's autopilot")
    rn.add_argument("--setpoint", choices=("position", "attitude"), default="position",
                    help="offboard: SET_POSITION_TARGET_LOCAL_NED (p_d, v_d) or SET_ATTITUDE_TARGET "
                    "(attitude and thrust from the position loop)")  # fmt: skip
    rn.add_argument("--duration", type=float, help="override the mission's duration (s)")
    rn.add_argument("--connect", type=_udp_url, default=("127.0.0.1", 14560), metavar="udp:HOST:PORT",
                    help="the simulator's UDP port (default udp:127.0.0.1:14560)")  # fmt: skip
    rn.add_argument("--gcs", type=_udp_url, metavar="udp:HOST:PORT", help="where to publish heartbeat, ρ̂, events")
    rn.add_argument("--variant", choices=VARIANTS, default="improved")
    rn.add_argument("--tlog", metavar="PATH", help="session recording (default out/tlogs/…)")
    rn.add_argument("--state-timeout", type=float, default=5.0, help="give up after this long without state (s)")
    rn.add_argument("--link-timeout", type=float, default=0.5,
                    help="direct mode: failsafe after this long without state (s, default 0.5): level hold at "
                    "hover lift for 2 s, then descent; left as soon as state returns")  # fmt: skip
    rn.add_argument("--latency-budget", type=float, metavar="S",
                    help="direct mode over a slow or jittery link, against `sim-bridge serve --speed F --playout`: "
                    "stamp each command for the simulated time S after its state (≥ the worst delay there and "
                    "back, e.g. 0.048) and compute it from the state predicted for then (see "
                    "companion/estimation/predictor.py); default: answer each state at once")  # fmt: skip
    rn.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing on the vehicle link (a 0600 key file)")
    rn.add_argument("--quiet", action="store_true")
    rn.set_defaults(func=cmd_run)



def _add_replay_parser(sub: Any) -> None:
    """`companion replay`: a recorded log through the estimator and planner."""
    rp = sub.add_parser(
        "replay",
        help="replay a MAVLink log (.tlog) or PX4 ULog (.ulg) through the estimator and planner",
        description="Read a telemetry log (PX4 or ArduPilot, MAVLink 1/2, damaged parts reported and skipped), "
        "pick the vehicle by its heartbeat, and run the passive motor-effectiveness estimator (absolute with a "
        "vehicle model from --mission, relative otherwise), the APF planner along the recorded path against "
        "--mission's obstacles, and, on this companion's own sessions, a deterministic re-run of the controller. "
        "Exit 0 (with warnings for damaged logs), 2 when the file holds no valid data or the mission is invalid.",
    )
    rp.add_argument("log", metavar="LOG", help="a .tlog (MAVProxy/QGC/this companion), an ArduPilot DataFlash "
                    ".bin or a PX4 .ulg")  # fmt: skip
    rp.add_argument("--mission", metavar="FILE", help="vehicle model, obstacles and target (default: the one the "
                    "session's .json record names, if any)")  # fmt: skip
    rp.add_argument("--estimator", choices=("auto", "adaptive", "passive", "relative"), default="auto",
                    help="auto: the adaptive re-run where possible, plus the passive one; passive: the wrench "
                    "balance (absolute, needs a vehicle model) or relative; relative: commands only")  # fmt: skip
    rp.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    rp.add_argument("--csv", metavar="PATH", help="write per-sample state, estimate and planner columns")
    rp.add_argument("--plots", metavar="DIR", help="write the figures as PNGs")
    rp.add_argument("--report", metavar="HTML", help="write the HTML report too")
    rp.add_argument("--flight", type=int, metavar="N", help="figures and report of armed flight N only "
                    "(default: all of the log)")  # fmt: skip
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.set_defaults(func=cmd_replay)



def _add_report_parser(sub: Any) -> None:
    """`companion report`: one HTML page for a run directory or a log."""
    rep = sub.add_parser(
        "report",
        help="one self-contained HTML page for a run directory or a log",
        description="Make an HTML page (figures embedded) from a run directory written by `mission run --out DIR` "
        "or from a .tlog/.ulg: trajectory and obstacles, tracking errors, ρ̂ against the true ρ where known, "
        "motor commands, events timeline, link statistics.",
    )
    rep.add_argument("source", metavar="RUN_DIR_OR_LOG")
    rep.add_argument("--mission", metavar="FILE", help="mission to use (default: the session's record)")
    rep.add_argument("-o", "--out", metavar="HTML", help="output page (default: DIR/report.html or LOG.html)")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.set_defaults(func=cmd_report)


def _udp_url(text: str) -> tuple[str, int]:
    """'udp:HOST:PORT' (or 'udpout:HOST:PORT', pymavlink style) → (host, port)."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in ("udp", "udpout", "udpin") or not parts[2].isdigit():
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT, got {text!r}")
    return parts[1], int(parts[2])


def _offboard_by_hand(a: argparse.Namespace, ms: Mission, fly, summary) -> int:
    """A by-hand autopilot flight (fly(ms, tlog, log) → metrics), scored on the autopilot's
    estimate: the criteria table, then summary(metrics, passed, tlog) in one line. Exit 0
    only when flown and every criterion it can judge passed."""
    from companion.autopilot.flight import FlightError
    from companion.autopilot.orchestrate import evaluate_autopilot

    if a.duration is not None:
        ms = replace(ms, duration_s=a.duration)
    tlog = a.tlog or _default_tlog(ms, f"offboard-{a.autopilot}")
    try:
        m = fly(ms, tlog, lambda s: print(s, file=sys.stderr, flush=True))
    except OSError as e:
        print(f"companion: error: udp {a.connect[0]}:{a.connect[1]}: {e.strerror}", file=sys.stderr)
        return EXIT_USAGE
    except FlightError as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"companion: stopped by a signal; recorded {tlog}", file=sys.stderr)
        return signals.exit_code()
    checks = evaluate_autopilot(m, ms)
    passed = all(ok for _, ok, _ in checks)
    _print_table(["criterion", "result", "value"], [[n, "PASS" if ok else "FAIL", d] for n, ok, d in checks])
    print(summary(m, "PASSED" if passed else "FAILED", tlog))
    return EXIT_OK if passed else EXIT_FAILED


def cmd_offboard_ardupilot(a: argparse.Namespace, ms: Mission) -> int:
    """ArduCopter in GUIDED (companion.autopilot.guided): estimate, GUIDED, arm, take-off, the
    mission, land."""
    from companion.autopilot.ardupilot_mission import fly_by_hand

    if a.signing_key:
        print("companion: error: --signing-key is not for --autopilot ardupilot", file=sys.stderr)
        return EXIT_USAGE

    def fly(ms: Mission, tlog: str, log) -> dict:
        return fly_by_hand(ms, a.connect, a.setpoint, tlog, heartbeat_timeout_s=a.state_timeout, log=log)[0]

    def summary(m: dict, verdict: str, tlog: str) -> str:
        return (f"companion: offboard (ardupilot, GUIDED, {a.setpoint} setpoints) {verdict}: final |z1| "
                f"{m['final_tracking_error_m']} m (estimate), position estimate at "
                f"{m.get('position_estimate_vehicle_s')} s, take-off {m.get('takeoff_s')} s of vehicle time; "
                f"recorded {tlog}")  # fmt: skip

    return _offboard_by_hand(a, ms, fly, summary)


def cmd_offboard_px4(a: argparse.Namespace, ms: Mission, key: bytes | None) -> int:
    """PX4 in OFFBOARD on the vehicle's clock (companion.autopilot.px4_by_hand)."""
    from companion.autopilot.px4_by_hand import fly_px4_by_hand

    def fly(ms: Mission, tlog: str, log) -> dict:
        return fly_px4_by_hand(ms, a.connect, tlog, log=log, signing_key=key,
                               heartbeat_timeout_s=a.state_timeout)[0]  # fmt: skip

    def summary(m: dict, verdict: str, tlog: str) -> str:
        return (f"companion: offboard (px4, OFFBOARD, position setpoints) {verdict}: final |z1| "
                f"{m['final_tracking_error_m']} m (estimate), ρ̂ {m['estimate_final']}, fault reports "
                f"{[e['motor'] for e in m['estimator_fault_events']] or 'none'}; recorded {tlog}")  # fmt: skip

    return _offboard_by_hand(a, ms, fly, summary)


def cmd_offboard(a: argparse.Namespace, ms: Mission, key: bytes | None) -> int:
    if a.autopilot == "ardupilot":
        return cmd_offboard_ardupilot(a, ms)
    if a.setpoint == "position":
        return cmd_offboard_px4(a, ms, key)
    # PX4 with attitude setpoints: the older wall-clock client (companion.modes.offboard)
    from companion.modes.offboard import Offboard, OffboardRefused

    tlog = a.tlog or _default_tlog(ms, f"offboard-{a.autopilot}")
    try:
        ob = Offboard(ms, a.autopilot, a.connect, tlog_path=tlog, log=lambda s: print(s, file=sys.stderr),
                      setpoint=a.setpoint, link_timeout_s=a.link_timeout, signing_key=key)  # fmt: skip
    except OSError as e:
        print(f"companion: error: udp {a.connect[0]}:{a.connect[1]}: {e.strerror}", file=sys.stderr)
        return EXIT_USAGE
    try:
        res = ob.run(a.duration if a.duration is not None else ms.duration_s, vehicle_timeout_s=a.state_timeout)
    except OffboardRefused as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(f"companion: offboard ({a.autopilot}) done: {res.setpoints} setpoints, mode switch at "
          f"{res.mode_switch_t:.2f} s; link {res.link}")  # fmt: skip
    return EXIT_OK


def cmd_run(a: argparse.Namespace) -> int:
    from companion.modes.direct import run_direct
    from companion.modes.failsafe import FailsafeConfig
    from mavio.link import SigningError, load_signing_key

    ms = _load(a.mission)
    key = None
    if a.signing_key:
        try:
            key = load_signing_key(a.signing_key)
        except SigningError as e:
            print(f"companion: error: {e}", file=sys.stderr)
            return EXIT_USAGE
    if not 0.0 < a.link_timeout < a.state_timeout:
        print(f"companion: error: --link-timeout {a.link_timeout:g} s must be positive and below --state-timeout "
              f"{a.state_timeout:g} s", file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    if a.latency_budget is not None and a.mode == "offboard":
        print("companion: error: --latency-budget is for direct mode (an autopilot closes its own loops)",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    if a.latency_budget is not None and not 0.0 <= a.latency_budget < min(0.5, a.link_timeout):
        print(f"companion: error: --latency-budget {a.latency_budget:g} s must be at least 0 and below 0.5 s and "
              f"--link-timeout {a.link_timeout:g} s", file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    if a.mode == "offboard":
        return cmd_offboard(a, ms, key)
    if a.duration is not None:
        ms = replace(ms, duration_s=a.duration)
    tlog = a.tlog or _default_tlog(ms, a.variant)
    print(f"companion: direct mode against {a.connect[0]}:{a.connect[1]}, recording {tlog}", file=sys.stderr)
    try:
        res = run_direct(ms, a.variant, a.connect, tlog, gcs=a.gcs, state_timeout_s=a.state_timeout,
                         progress=None if a.quiet else _Progress(), failsafe=FailsafeConfig(a.link_timeout),
                         signing_key=key, latency_budget_s=a.latency_budget, keep_rows=False)  # fmt: skip
    except TimeoutError as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if not a.quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    how = "completed" if res.completed else "stopped by a signal" if res.interrupted else "stopped"
    print(f"companion: {how} after {res.ticks} ticks in {res.wall_time_s:.2f} s, {res.failsafes} failsafe(s); "
          f"link {res.link}")  # fmt: skip
    return signals.exit_code() if res.interrupted else EXIT_OK


def cmd_mission_validate(a: argparse.Namespace) -> int:
    ms = _load(a.mission)
    print(
        f"{ms.source}: ok — {ms.name}, {ms.duration_s:g} s, {len(ms.obstacles)} obstacles, "
        f"{len(ms.faults.windows)} fault windows, f_max {ms.vehicle.f_max:g} N, motor τ {ms.vehicle.motor_tau:g} s"
    )
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signals.install()
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return signals.exit_code()
    except TimeoutError as e:  # a peer that never answers (an OSError, so before it)
        print(f"companion: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"companion: error: {where}{e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:  # the MAVLink runner's own failures, phrased for a user
        from companion.mission.udp_runner import LinkRunError

        if isinstance(e, LinkRunError):
            print(f"companion: error: {e}", file=sys.stderr)
            return EXIT_USAGE
        raise


if __name__ == "__main__":
    sys.exit(main())
