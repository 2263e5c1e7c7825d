"""`companion campaign` and `mission run --from-campaign`: the edge where sweep files,
rows files, terminals and exit codes meet the campaign package."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.campaign.outcome import COLUMNS, CRITERIA, SUCCESS_FINAL_Z1_M, campaign_row
from companion.campaign.runner import (
    Collected,
    DaskError,
    RowWriter,
    RunSpec,
    batch_executor,
    dask_executor,
    pool_executor,
    read_rows,
    run_campaign,
    specs_for,
)
from companion.campaign.summary import format_summary, summarize
from companion.campaign.sweep import (
    SCENARIO_VERSION,
    build_mission,
    fingerprint,
    load_sweep,
    resolve_base,
    scenario_toml,
)
from companion.modes.record import RunResult
from quadmodel.mission import VARIANTS, Mission
from quadmodel.schema import ConfigError, load_mission

ROWSPEC_HELP = (
    "re-fly one run of a campaign from its rows file alone: ROWS:RUN, e.g. out/campaigns/demo.csv:17 "
    "(RUN is the row's run id; --variant picks the variant, every variant of a run shares its scenario). "
    "The base mission is read from the path the row records (relative to the directory the campaign ran "
    "in, or the rows file's); the re-flown metrics are compared with the row"
)


class _Bar:
    """Runs done, failures, time per run and the time left, on one terminal line (stderr);
    silent when stderr is not a terminal."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total = total
        self.tty = sys.stderr.isatty() and not quiet
        self.t0 = time.perf_counter()

    def __call__(self, done: int, failed: int, errors: int) -> None:
        if not self.tty:
            return
        wall = time.perf_counter() - self.t0
        n = 30 * done // max(self.total, 1)
        left = wall / done * (self.total - done) if done else 0.0
        err = f", {errors} errors" if errors else ""
        print(f"\r  runs {done}/{self.total} [{'#' * n}{'.' * (30 - n)}] {failed} failed{err}, "
              f"{wall / max(done, 1):.2f} s/run, {int(left) // 60}:{int(left) % 60:02d} left ",
              end="", file=sys.stderr, flush=True)  # fmt: skip

    def done(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def add_parser(sub: Any) -> None:
    """The `campaign` subcommand, on the CLI's subparsers (which make one-line-error parsers)."""
    cp = sub.add_parser(
        "campaign",
        help="a Monte Carlo campaign: seeded random scenarios, one row per run, a summary per variant",
        description="Fly the runs a sweep file describes (random obstacle fields, target paths, fault schedules, "
        "disturbances; each variant on the same scenarios), write one row per run as it finishes (CSV, or "
        "Parquet for a .parquet path with pyarrow installed) and print a summary per variant: success rate "
        f"(no collision and final |z1| < {SUCCESS_FINAL_Z1_M:g} m) with a 95 % Wilson interval, clearance, "
        "collisions, trap escapes, ρ̂ error and convergence time, and the failed runs. Re-fly any row with "
        "`companion mission run --from-campaign ROWS:RUN`. Exit 0 when every run produced a row, 1 when some "
        "raised, 2 for a bad sweep file or option.",
    )
    cp.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (see configs/campaigns/)")
    cp.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: os.cpu_count(); "
                    "1 flies in this process)")  # fmt: skip
    cp.add_argument("--dask", metavar="ADDRESS", help="submit the runs to the Dask distributed scheduler at "
                    "ADDRESS (e.g. tcp://10.0.0.5:8786) instead; its workers need this package installed")  # fmt: skip
    cp.add_argument("--dask-retries", type=int, default=2, metavar="N",
                    help="retries of a run that raised on a Dask worker (default 2); runs of a lost worker are "
                    "rescheduled by the scheduler")  # fmt: skip
    cp.add_argument("--dask-timeout", type=float, default=300.0, metavar="S",
                    help="give up when no run has finished for S seconds (default 300), or when the scheduler "
                    "does not answer within S (at most 30) seconds")  # fmt: skip
    cp.add_argument("--batch", type=int, metavar="N", help="fly N runs of a variant together with the batch "
                    "simulator (plants stepped as arrays over scenarios) in each local worker; the same rows as "
                    "one by one")  # fmt: skip
    cp.add_argument("--runs", type=int, metavar="N", help="fly only runs 0 … N−1 (the same scenarios the full "
                    "campaign gives them)")  # fmt: skip
    cp.add_argument("--variants", nargs="+", choices=VARIANTS, metavar="VARIANT",
                    help=f"override the sweep's variants ({', '.join(VARIANTS)})")  # fmt: skip
    cp.add_argument("-o", "--out", metavar="ROWS", help="rows file, .csv or .parquet (default "
                    "out/campaigns/NAME.csv); the summary goes beside it as NAME.summary.json")  # fmt: skip
    cp.add_argument("--quiet", action="store_true", help="no progress bar")
    cp.set_defaults(func=cmd_campaign)


def _usage(msg: str) -> int:
    print(f"companion: error: {msg}", file=sys.stderr)
    return 2


def cmd_campaign(a: argparse.Namespace) -> int:
    """`companion campaign SWEEP`: fly the sweep's runs × variants, write the rows and the summary."""
    sw = load_sweep(a.sweep)
    bad = _bad_campaign_option(a)
    if bad is not None:
        return _usage(bad)
    variants = tuple(dict.fromkeys(a.variants)) if a.variants else sw.variants
    runs = min(a.runs, sw.runs) if a.runs else sw.runs
    out = Path(a.out) if a.out else Path("out") / "campaigns" / f"{sw.name}.csv"
    if out.suffix not in (".csv", ".parquet"):
        return _usage(f"--out {out}: the rows file must end in .csv or .parquet")
    summary_path = out.with_name(out.stem + ".summary.json")
    specs = specs_for(sw, runs, variants)
    executor, where = _campaign_executor(a)
    if not a.quiet:
        print(f"companion: campaign {sw.name} ({sw.source}): {runs} runs × {len(variants)} variants "
              f"({', '.join(variants)}) on {sw.base_ref}, seed {sw.seed}, on {where}", file=sys.stderr)  # fmt: skip
    try:
        writer = RowWriter(out)
    except ValueError as e:
        return _usage(str(e))
    try:
        got, interrupted, wall = _fly_campaign(specs, executor, writer, out, a.quiet)
    except DaskError as e:
        return _usage(str(e))
    rows, errors = got.rows, got.errors
    s = summarize(rows, variants)
    doc = {
        "campaign": sw.name,
        "sweep": sw.source,
        "base": sw.base_ref,
        "seed": sw.seed,
        "runs": runs,
        "variants": list(variants),
        "executor": where,
        "rows": str(out),
        "wall_s": round(wall, 3),
        "success_definition": f"no collision and final |z1| < {SUCCESS_FINAL_Z1_M:g} m",
        "interrupted": interrupted,
        "errors": [{"run": k, "variant": v, "error": e} for k, v, e in errors],
        "variants_summary": s,
    }
    summary_path.write_text(json.dumps(doc, indent=2) + "\n")
    return _print_campaign_outcome(sw.name, got, len(specs), s, wall, where, out, summary_path, interrupted)


def _bad_campaign_option(a: argparse.Namespace) -> str | None:
    """The first option out of range or not combinable (a usage error, exit 2), None when all are fine."""
    if a.workers is not None and a.workers < 1:
        return f"--workers must be at least 1, got {a.workers}"
    if a.workers is not None and a.dask:
        return "--workers sizes the local pool; with --dask the scheduler's workers run the campaign"
    if a.batch is not None and a.batch < 1:
        return f"--batch must be at least 1, got {a.batch}"
    if a.batch is not None and a.dask:
        return "--batch runs in the local pool; it does not combine with --dask"
    if a.runs is not None and a.runs < 1:
        return f"--runs must be at least 1, got {a.runs}"
    if not a.dask_timeout > 0:
        return f"--dask-timeout must be positive, got {a.dask_timeout:g}"
    if a.dask_retries < 0:
        return f"--dask-retries must be ≥ 0, got {a.dask_retries}"
    return None


def _campaign_executor(a: argparse.Namespace) -> tuple[Any, str]:
    """Where the runs go (a Dask scheduler, a local pool, batches in it) and how the output names it."""
    if a.dask:
        executor = dask_executor(a.dask, retries=a.dask_retries, connect_timeout_s=min(30.0, a.dask_timeout),
                                 stall_timeout_s=a.dask_timeout)  # fmt: skip
        where = f"Dask scheduler {a.dask}"
    else:
        import os

        n = a.workers or os.cpu_count() or 1
        executor, where = pool_executor(n), ("this process" if n == 1 else f"a local pool of {n} processes")
        if a.batch:
            executor, where = batch_executor(a.batch, n), f"{where}, batches of {a.batch}"
    return executor, where


def _fly_campaign(specs: list[RunSpec], executor: Any, writer: RowWriter, out: Path,
                  quiet: bool) -> tuple[Collected, bool, float]:  # fmt: skip
    """Run the specs into the rows file with the progress bar: (collected, interrupted, wall s); a
    DaskError is raised on, after removing a rows file nothing was written to."""
    bar = _Bar(len(specs), quiet)
    got = Collected()
    interrupted = False
    t0 = time.perf_counter()
    try:
        with writer:
            run_campaign(specs, executor, got, writer.write, lambda g: bar(g.done, g.failed, len(g.errors)))
    except DaskError:
        bar.done()
        if not got.rows:
            out.unlink(missing_ok=True)  # nothing ran: leave no empty rows file behind
        raise
    except KeyboardInterrupt:
        interrupted = True
    bar.done()
    return got, interrupted, time.perf_counter() - t0


def _print_campaign_outcome(name: str, got: Collected, n_specs: int, s: dict[str, Any], wall: float, where: str,
                            out: Path, summary_path: Path, interrupted: bool) -> int:  # fmt: skip
    """The closing lines (counts, the summary, the first errors, where the files went) and the exit code."""
    rows, errors = got.rows, got.errors
    state = "stopped by a signal after" if interrupted else "done:"
    print(f"campaign {name} · {state} {len(rows)} of {n_specs} runs in {wall:.1f} s on {where}")
    for line in format_summary(s):
        print(line)
    for k, v, e in errors[:10]:
        print(f"error: run {k} ({v}): {e}")
    print(f"rows written to {out}; summary to {summary_path}")
    if interrupted:
        from mavio import signals

        return signals.exit_code()
    return 1 if errors else 0


# --- mission run --from-campaign ------------------------------------------------------


def parse_rowspec(text: str) -> tuple[Path, int]:
    """'ROWS:RUN' → (rows path, run id); ConfigError for anything else."""
    path, sep, run = text.rpartition(":")
    if not sep or not path or not run.strip().isdigit():
        raise ConfigError(f"--from-campaign {text}: expected ROWS:RUN (a rows file and a run id, e.g. runs.csv:17)")
    return Path(path), int(run)


def campaign_mission(text: str, variant: str, write_dir: Path | None = None,
                     ) -> tuple[Mission, dict[str, Any] | None, dict[str, Any]]:  # fmt: skip
    """The mission a campaign row describes, the row for `variant` (None if that variant was
    not flown) and the scenario. ConfigError (one line) when the row cannot be had. With
    write_dir, the scenario is also written there as a mission file that includes the base
    (what `sim-bridge serve` reads when the run is flown over MAVLink), and is the source."""
    rows_path, run = parse_rowspec(text)
    if not rows_path.is_file():
        raise ConfigError(f"{rows_path}: file not found")
    try:
        rows = read_rows(rows_path)
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError(str(e)) from None
    of_run = [r for r in rows if r["run"] == run]
    if not of_run:
        ids = sorted({r["run"] for r in rows})
        have = f"runs {ids[0]}–{ids[-1]}" if ids else "no rows"
        raise ConfigError(f"{rows_path}: no run {run} ({have})")
    row = next((r for r in of_run if r["variant"] == variant), None)
    try:
        sc = json.loads(of_run[0]["scenario"])
    except ValueError:
        raise ConfigError(f"{rows_path}: run {run}: scenario: not valid JSON") from None
    if not isinstance(sc, dict) or sc.get("v") != SCENARIO_VERSION:
        raise ConfigError(f"{rows_path}: run {run}: scenario: not a version-{SCENARIO_VERSION} campaign scenario")
    base_path = resolve_base(sc["base"], rows_path.parent)
    if not base_path.is_file():
        raise ConfigError(f"{rows_path}: run {run}: base mission {sc['base']}: file not found (run from the "
                          "directory the campaign ran in)")  # fmt: skip
    base = load_mission(base_path)
    if fingerprint(base) != sc["base_fingerprint"]:
        print(f"companion: warning: {base_path} has changed since the campaign ran; the re-flight may differ "
              "from the row", file=sys.stderr)  # fmt: skip
    ms = build_mission(base, sc, CRITERIA)
    source = f"{rows_path}:{run}"
    if write_dir is not None:
        path = Path(write_dir) / f"{ms.name}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(scenario_toml(sc, base_path))
        source = str(path)
    return replace(ms, source=source), row, sc


def compare_with_row(r: RunResult, m: dict[str, Any], row: dict[str, Any] | None, sc: dict[str, Any],
                     seed: int) -> dict[str, Any]:  # fmt: skip
    """The re-flown run's row beside the stored one: every column but wall time."""
    again = campaign_row(r, campaign=sc["campaign"], run=sc["run"], seed=seed,
                         scenario=row["scenario"] if row else "", m=m)  # fmt: skip
    if row is None:
        return {"run": sc["run"], "variant": r.variant, "row": None, "matches": None}
    diff = {}
    for c in COLUMNS:
        if c in ("wall_s", "scenario"):
            continue
        x, y = row[c], again[c]
        same = x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        if not same:
            diff[c] = {"row": x, "re-flown": y}
    return {"run": sc["run"], "variant": r.variant, "matches": not diff, "differences": diff}


def print_comparison(cmp: dict[str, Any]) -> None:
    if cmp["matches"] is None:
        print(f"\ncampaign run {cmp['run']}: no row for variant {cmp['variant']} (flown on the run's scenario)")
    elif cmp["matches"]:
        print(f"\ncampaign run {cmp['run']} ({cmp['variant']}): the re-flown metrics equal the row's")
    else:
        print(f"\ncampaign run {cmp['run']} ({cmp['variant']}): the re-flown metrics DIFFER from the row's:")
        for c, d in cmp["differences"].items():
            print(f"  {c}: row {d['row']} → re-flown {d['re-flown']}")
