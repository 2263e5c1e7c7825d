"""Executing a campaign: run specs, executors (in this process, a local process pool, a Dask
cluster) and the rows file.

An executor takes a sequence of RunSpec and yields (spec, row) as runs finish, or
(spec, error text) for a run that raised; rows come from `outcome.campaign_row` whichever
executor made them, so a batch executor that flies many runs together plugs in the same way.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import signal
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.campaign.outcome import COLUMNS, CRITERIA, LOG_COLUMNS_USED, campaign_row, format_value, parse_value
from companion.campaign.plain import from_plain, to_plain
from companion.campaign.sweep import Sweep, build_mission, draw_scenario
from companion.mission.runner import run_mission
from quadmodel.mission import Mission


@dataclass(frozen=True)
class RunSpec:
    """One run of one variant: everything a worker needs, the built base mission included as
    plain data (so remote workers need the package but not the config files)."""

    campaign: str
    run: int
    variant: str
    scenario: dict[str, Any]
    base: Any  # to_plain(base mission)

    @property
    def scenario_json(self) -> str:
        return json.dumps(self.scenario, separators=(",", ":"))

    def mission(self) -> Mission:
        key = self.scenario["base_fingerprint"]
        base = _BASES.get(key)
        if base is None:
            base = _BASES[key] = from_plain(self.base)
        return build_mission(base, self.scenario, CRITERIA)


_BASES: dict[str, Mission] = {}  # per process: base missions rebuilt, by fingerprint


Outcome = tuple[RunSpec, "dict[str, Any] | str"]
Executor = Callable[[Sequence[RunSpec]], Iterator[Outcome]]


def specs_for(sw: Sweep, runs: int | None = None, variants: Sequence[str] | None = None) -> list[RunSpec]:
    """Runs 0 … runs−1 of the sweep, each variant on the same scenario, run-major order."""
    out = []
    base = to_plain(sw.base)
    for k in range(sw.runs if runs is None else runs):
        sc = draw_scenario(sw, k)
        out.extend(RunSpec(sw.name, k, v, sc, base) for v in (variants or sw.variants))
    return out


@dataclass
class Collected:
    """What a campaign has produced so far (kept when it is interrupted)."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    errors: list[tuple[int, str, str]] = field(default_factory=list)  # (run, variant, error)
    failed: int = 0  # rows that are not a success

    @property
    def done(self) -> int:
        return len(self.rows) + len(self.errors)


def run_campaign(specs: Sequence[RunSpec], executor: Executor, got: Collected | None = None,
                 on_row: Callable[[dict[str, Any]], None] | None = None,
                 progress: Callable[[Collected], None] | None = None) -> Collected:  # fmt: skip
    """Run the specs on `executor` (pool_executor, dask_executor, or a batch executor with the
    same signature), calling on_row with each row as it arrives and progress after each run.
    The executor is closed on the way out, so an interrupt stops its pool or cancels its
    futures at once."""
    got = Collected() if got is None else got
    outcomes = executor(specs)
    try:
        for spec, res in outcomes:
            if isinstance(res, str):
                got.errors.append((spec.run, spec.variant, res))
            else:
                got.rows.append(res)
                got.failed += not res["success"]
                if on_row is not None:
                    on_row(res)
            if progress is not None:
                progress(got)
    finally:
        close = getattr(outcomes, "close", None)
        if close is not None:
            close()
    return got


def execute(spec: RunSpec) -> dict[str, Any]:
    """Fly one run in this process and return its row (what every worker calls)."""
    r = run_mission(spec.mission(), spec.variant)
    return campaign_row(r, campaign=spec.campaign, run=spec.run, seed=spec.scenario["seed"],
                        scenario=spec.scenario_json)  # fmt: skip


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def serial_executor(specs: Sequence[RunSpec]) -> Iterator[Outcome]:
    for s in specs:
        try:
            yield s, execute(s)
        except Exception as e:  # a run's bug must not lose the other rows
            yield s, _error_text(e)


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; the parent stops the pool, workers finish quietly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _in_pool(n: int, jobs: Sequence[Any], fn: Callable[[Any], Any]) -> Iterator[tuple[Any, Any]]:
    """fn over jobs in a pool of n spawned processes: (job, result, or the exception it
    raised) as each finishes; the pool stops when the caller stops reading."""
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(n, len(jobs)) or 1, mp_context=ctx, initializer=_worker_init)
    try:
        todo = {pool.submit(fn, j): j for j in jobs}
        while todo:
            done, _ = wait(todo, return_when=FIRST_COMPLETED)
            for f in done:
                j = todo.pop(f)
                e = f.exception()
                yield j, (e if e is not None else f.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def pool_executor(workers: int | None = None) -> Executor:
    """A local process pool (spawned interpreters, like Dask's) over `workers` cores
    (default os.cpu_count()); 1 runs in this process."""
    n = workers or os.cpu_count() or 1

    def run(specs: Sequence[RunSpec]) -> Iterator[Outcome]:
        if n == 1:
            yield from serial_executor(specs)
            return
        for s, res in _in_pool(n, specs, execute):
            yield s, (_error_text(res) if isinstance(res, BaseException) else res)

    return run


def execute_batch(specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """Fly specs of one variant together with the batch simulator (companion/mission/
    batch_runner.py) and return their rows, in order."""
    from companion.mission.batch_runner import run_batch

    results = run_batch([s.mission() for s in specs], specs[0].variant, columns=LOG_COLUMNS_USED)
    return [campaign_row(r, campaign=s.campaign, run=s.run, seed=s.scenario["seed"], scenario=s.scenario_json)
            for s, r in zip(specs, results)]  # fmt: skip


def batch_chunks(specs: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """Specs cut into batches of at most `size` that can fly together: one variant and one
    batch key (vehicle, physics and control rates) each."""
    from companion.mission.batch_runner import batch_key

    groups: dict[tuple, list[RunSpec]] = {}
    for s in specs:
        groups.setdefault((s.variant, batch_key(s.mission())), []).append(s)
    return [g[i : i + size] for g in groups.values() for i in range(0, len(g), size)]


def batch_executor(size: int, workers: int | None = None) -> Executor:
    """Batches of `size` runs flown together, over a local pool of `workers` processes
    (1: this process). A batch that raises reports the error for each of its runs."""
    n = workers or os.cpu_count() or 1

    def run(specs: Sequence[RunSpec]) -> Iterator[Outcome]:
        chunks = batch_chunks(specs, size)
        if n == 1:
            for c in chunks:
                try:
                    yield from zip(c, execute_batch(c))
                except Exception as e:
                    yield from ((s, _error_text(e)) for s in c)
            return
        for c, res in _in_pool(n, chunks, execute_batch):
            if isinstance(res, BaseException):
                yield from ((s, _error_text(res)) for s in c)
            else:
                yield from zip(c, res)

    return run


class DaskError(Exception):
    """A Dask scheduler that cannot be reached or used, phrased as one line."""


def _probe() -> str:
    import companion

    return companion.__version__


def dask_executor(address: Any, retries: int = 2, connect_timeout_s: float = 30.0,
                  stall_timeout_s: float = 300.0) -> Executor:  # fmt: skip
    """Submit each run to the Dask scheduler at `address` (or through a distributed.Client,
    which is left open); rows stream back as they finish
    (as_completed). A task that raises is retried `retries` times; a task whose worker dies
    is rescheduled elsewhere by the scheduler (up to its distributed.scheduler.allowed-failures,
    3 by default). Workers must have this package installed. DaskError when no run finishes
    for between one and two stall_timeout_s (a cluster that lost all its workers)."""

    def run(specs: Sequence[RunSpec]) -> Iterator[Outcome]:
        try:
            from distributed import Client, as_completed
        except ImportError:
            need = "pip install 'apf-ftc-companion[campaign]'"
            raise DaskError(f"--dask needs the 'distributed' package: {need}") from None
        own = not isinstance(address, Client)
        try:
            client = Client(address, timeout=connect_timeout_s) if own else address
        except (OSError, TimeoutError, ValueError) as e:
            raise DaskError(f"dask scheduler {address}: cannot connect ({e})") from None
        try:
            try:
                version = client.submit(_probe, pure=False).result(timeout=connect_timeout_s)
            except TimeoutError:
                raise DaskError(f"dask scheduler {address}: no worker ran a probe task within "
                                f"{connect_timeout_s:g} s (are workers attached?)") from None  # fmt: skip
            except Exception as e:
                raise DaskError(f"dask workers at {address} cannot import the companion package ({e}); "
                                "install it on every worker") from None  # fmt: skip
            import companion

            if version != companion.__version__:
                raise DaskError(f"dask workers run companion {version}, this is {companion.__version__}")
            token = uuid.uuid4().hex[:8]
            futs = {}
            for s in specs:
                f = client.submit(execute, s, retries=retries, pure=False, key=f"campaign-{token}-{s.run}-{s.variant}")
                futs[f.key] = (f, s)
            remaining = {k for k in futs}
            try:
                while remaining:
                    progressed = False
                    try:  # as_completed's timeout counts from its start: renewed while runs finish
                        for f in as_completed([futs[k][0] for k in remaining], timeout=stall_timeout_s):
                            s = futs[f.key][1]
                            remaining.discard(f.key)
                            progressed = True
                            if f.status == "finished":
                                yield s, f.result()
                            else:
                                yield s, _error_text(f.exception()) if f.status == "error" else f"run {f.status}"
                            f.release()
                    except TimeoutError:
                        if not progressed:
                            raise DaskError(f"dask scheduler {address}: no run finished in {stall_timeout_s:g} s "
                                            f"({len(remaining)} left); are its workers alive?") from None  # fmt: skip
            finally:
                client.cancel([f for f, _ in futs.values()])
        finally:
            if own:
                client.close()

    return run


# --- the rows file ---------------------------------------------------------------


class RowWriter:
    """Rows to CSV as they come (flushed each row), or to Parquet (row groups of 64) when the
    path ends in .parquet and pyarrow is importable."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.parquet = self.path.suffix == ".parquet"
        self.pending: list[dict[str, Any]] = []
        if self.parquet:
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError:
                raise ValueError(f"{self.path}: writing Parquet needs pyarrow (pip install pyarrow), "
                                 "or write .csv") from None  # fmt: skip
            from companion.campaign.outcome import TYPES

            kinds = {str: pa.string(), int: pa.int64(), float: pa.float64(), bool: pa.bool_()}
            self.schema = pa.schema([(c, kinds[TYPES[c]]) for c in COLUMNS])
            self.pa = pa
            self.writer = pq.ParquetWriter(str(self.path), self.schema)
        else:
            self.fh = open(self.path, "w", newline="")
            self.csv = csv.writer(self.fh)
            self.csv.writerow(COLUMNS)
            self.fh.flush()

    def write(self, row: dict[str, Any]) -> None:
        if self.parquet:
            self.pending.append(row)
            if len(self.pending) >= 64:
                self._flush()
        else:
            self.csv.writerow([format_value(row[c]) for c in COLUMNS])
            self.fh.flush()

    def _flush(self) -> None:
        if self.pending:
            self.writer.write_table(self.pa.Table.from_pylist(self.pending, schema=self.schema))
            self.pending = []

    def close(self) -> None:
        if self.parquet:
            self._flush()
            self.writer.close()
        else:
            self.fh.close()

    def __enter__(self) -> RowWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a campaign's CSV or Parquet file, typed; ValueError when it is not one."""
    p = Path(path)
    if p.suffix == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise ValueError(f"{p}: reading Parquet needs pyarrow (pip install pyarrow)") from None
        rows = pq.read_table(str(p)).to_pylist()
        if rows and set(COLUMNS) - rows[0].keys():
            raise ValueError(f"{p}: not a campaign rows file (missing {sorted(set(COLUMNS) - rows[0].keys())})")
        return rows
    with open(p, newline="") as fh:
        rd = csv.DictReader(fh)
        missing = set(COLUMNS) - set(rd.fieldnames or ())
        if missing:
            raise ValueError(f"{p}: not a campaign rows file (missing columns {', '.join(sorted(missing))})")
        out = []
        for i, raw in enumerate(rd, start=2):
            try:
                out.append({c: parse_value(c, raw[c]) for c in COLUMNS})
            except (ValueError, TypeError) as e:
                raise ValueError(f"{p}: line {i}: {e}") from None
        return out
