"""Campaign benchmark (issue #6): N randomized 40 s scenarios of the acceptance sweep
(configs/campaigns/random-faults-1000.toml), improved variant, flown
  1. with the batch simulator (`--batch`, plants stepped as arrays over scenarios), and
  2. one by one,
each over a local pool of `--workers` processes. Prints both walls (target: 1,000 runs in
≤ 60 s on 2 cores with the batch simulator), their ratio, and checks the two gave the same
rows. `--json PATH` writes the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from targets import text  # noqa: E402  (every target's one source)

from companion.campaign.outcome import COLUMNS  # noqa: E402
from companion.campaign.runner import batch_executor, pool_executor, run_campaign, specs_for  # noqa: E402
from companion.campaign.sweep import load_sweep  # noqa: E402

SWEEP = Path(__file__).resolve().parent.parent / "configs" / "campaigns" / "random-faults-1000.toml"


def fly(specs, executor, label: str) -> tuple[float, list[dict]]:
    t0 = time.perf_counter()
    last = [t0]

    def progress(g) -> None:
        now = time.perf_counter()
        if now - last[0] > 10.0 or g.done == len(specs):
            last[0] = now
            print(f"  {label}: {g.done}/{len(specs)} runs, {now - t0:.0f} s", file=sys.stderr)

    got = run_campaign(specs, executor, progress=progress)
    if got.errors:
        raise SystemExit(f"{label}: {len(got.errors)} runs raised, e.g. {got.errors[0]}")
    return time.perf_counter() - t0, got.rows


def row_key(rows: list[dict]) -> list[tuple]:
    """The rows without their wall times, in run order: equal for equal campaigns."""
    return sorted(tuple(r[c] for c in COLUMNS if c != "wall_s") for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--batch", type=int, default=500, help="scenarios per batch (default 500: the 1,000 runs as one "
                    "array per core)")
    ap.add_argument("--batch-only", action="store_true", help="skip the one-by-one pass (no ratio)")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    specs = specs_for(load_sweep(SWEEP), a.runs, ("improved",))
    wb, rows_b = fly(specs, batch_executor(a.batch, a.workers), f"batch of {a.batch}")
    if a.batch_only:
        print(f"{a.runs} runs × 40 s (improved), {a.workers} workers, batches of {a.batch}: {wb:.1f} s wall "
              f"({a.runs * 40.0 / wb:.0f}× real time; target {text('campaign_batch_wall_s')} s for 1,000); successes: "
              f"{sum(r['success'] for r in rows_b)}/{a.runs}")  # fmt: skip
        return
    wo, rows_o = fly(specs, pool_executor(a.workers), "one by one")

    same = row_key(rows_b) == row_key(rows_o)
    ok = sum(r["success"] for r in rows_o)
    print(f"{a.runs} runs × 40 s (improved), {a.workers} workers:")
    print(f"  batch simulator   {wb:7.1f} s wall  ({a.runs * 40.0 / wb:6.0f}× real time; "
          f"target {text('campaign_batch_wall_s')} s for 1,000)")
    print(f"  one by one        {wo:7.1f} s wall  ({a.runs * 40.0 / wo:6.0f}× real time)")
    print(f"  one-by-one / batch wall: {wo / wb:.2f}   same rows: {same}   successes: {ok}/{a.runs}")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": a.runs, "workers": a.workers, "batch": a.batch, "batch_wall_s": wb,
                                            "one_by_one_wall_s": wo, "ratio": wo / wb, "same_rows": same,
                                            "successes": ok}, indent=1) + "\n")  # fmt: skip


if __name__ == "__main__":
    main()
