"""Per-variant statistics of a campaign's rows. Pure: rows in, a JSON-able dict out.

Percentiles are nearest-rank (the value at rank ⌈p·n⌉ of the sorted sample), which stays
defined when a sample holds inf (an estimate that never settled): such a percentile is
reported as null with the count of never-settled runs beside it.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (good near 0 and 1, unlike the
    normal approximation); (0, 1) when n = 0."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def percentile(xs: Sequence[float], q: float) -> float | None:
    """Nearest-rank q-th percentile (0 < q ≤ 100); None for an empty sample."""
    if not xs:
        return None
    s = sorted(xs)
    return s[max(0, math.ceil(q / 100.0 * len(s)) - 1)]


def _finite(x: float | None) -> float | None:
    return None if x is None or math.isinf(x) else round(x, 6)


def _dist(xs: list[float], qs: tuple[tuple[str, float], ...]) -> dict[str, Any]:
    out: dict[str, Any] = {"n": len(xs)}
    for name, q in qs:
        out[name] = _finite(percentile(xs, q))
    return out


def summarize(rows: Sequence[dict[str, Any]], variants: Sequence[str] | None = None) -> dict[str, Any]:
    """{variant: statistics} in the given variant order (default: as first seen)."""
    order = list(variants) if variants else list(dict.fromkeys(r["variant"] for r in rows))
    out: dict[str, Any] = {}
    by_run = {v: {r["run"]: r for r in rows if r["variant"] == v} for v in order}
    for v in order:
        rs = sorted(by_run[v].values(), key=lambda r: r["run"])
        n = len(rs)
        ok = sum(r["success"] for r in rs)
        lo, hi = wilson(ok, n)
        clear = [r["min_surface_clearance_m"] for r in rs if r["min_surface_clearance_m"] is not None]
        fault_rows = [r for r in rs if r["rho_err"] is not None]
        conv = [r["rho_conv_s"] for r in fault_rows if r["rho_conv_s"] is not None]
        est = [r["est_conv_s"] for r in fault_rows if r["est_conv_s"] is not None]
        failed = [{"run": r["run"], "class": r["failure"]} for r in rs if not r["success"]]
        s: dict[str, Any] = {
            "runs": n,
            "successes": ok,
            "success_rate": round(ok / n, 6) if n else None,
            "success_ci95": [round(lo, 6), round(hi, 6)],
            "runs_with_collision": sum(1 for r in rs if r["collisions"]),
            "collisions": sum(r["collisions"] for r in rs),
            "surface_clearance_m": _dist(clear, (("min", 0.0), ("p5", 5.0), ("median", 50.0))),
            "runs_trapped": sum(1 for r in rs if r["traps"]),
            "traps": sum(r["traps"] for r in rs),
            "trap_escapes": sum(r["trap_escapes"] for r in rs),
            "fault_runs": len(fault_rows),
            "rho_err": _dist([r["rho_err"] for r in fault_rows], (("median", 50.0), ("p90", 90.0))),
            "rho_conv_s": {**_dist(conv, (("median", 50.0), ("p90", 90.0))),
                           "never": sum(1 for x in conv if math.isinf(x))},
            "est_conv_s": {**_dist(est, (("median", 50.0), ("p90", 90.0))),
                           "never": sum(1 for x in est if math.isinf(x))},
            "wall_s_per_run": _dist([r["wall_s"] for r in rs], (("median", 50.0), ("p90", 90.0))),
            "failure_classes": dict(Counter(f["class"] for f in failed).most_common()),
            "failed": failed,
        }  # fmt: skip
        out[v] = s
    if len(order) > 1:
        first = order[0]
        for v in order[1:]:
            common = sorted(set(by_run[first]) & set(by_run[v]))
            a = [by_run[first][k]["success"] for k in common]
            b = [by_run[v][k]["success"] for k in common]
            out[v]["paired_with_" + first] = {
                "runs": len(common),
                "both": sum(x and y for x, y in zip(a, b)),
                f"only_{first}": sum(x and not y for x, y in zip(a, b)),
                f"only_{v}": sum(y and not x for x, y in zip(a, b)),
                "neither": sum(not x and not y for x, y in zip(a, b)),
            }
    return out


def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "—"
    return f"{x:.{nd}g}" if isinstance(x, float) else str(x)


def format_summary(s: dict[str, Any], max_ids: int = 20) -> list[str]:
    """The summary as text lines: one table, then the failed runs per variant."""
    head = ["variant", "runs", "success (95 % CI)", "collided", "clearance min/p5/median (m)", "traps/escaped",
            "ρ̂ err median/p90", "ρ̂ settle median/p90 (s)", "wall/run (s)"]  # fmt: skip
    rows = []
    for v, x in s.items():
        c, e, cv = x["surface_clearance_m"], x["rho_err"], x["rho_conv_s"]
        lo, hi = x["success_ci95"]
        settle = f"{_f(cv['median'])}/{_f(cv['p90'])}" + (f" ({cv['never']} never)" if cv["never"] else "")
        rows.append([
            v, str(x["runs"]),
            f"{100 * (x['success_rate'] or 0):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]",
            str(x["runs_with_collision"]),
            f"{_f(c['min'])}/{_f(c['p5'])}/{_f(c['median'])}",
            f"{x['traps']}/{x['trap_escapes']}",
            f"{_f(e['median'])}/{_f(e['p90'])}" if x["fault_runs"] else "—",
            settle if x["fault_runs"] else "—",
            _f(x["wall_s_per_run"]["median"]),
        ])  # fmt: skip
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    for v, x in s.items():
        for key, p in x.items():
            if key.startswith("paired_with_"):
                lines.append(f"{v} vs {key.removeprefix('paired_with_')} on the same runs: " +
                             ", ".join(f"{k} {n}" for k, n in p.items() if k != "runs"))  # fmt: skip
    for v, x in s.items():
        if not x["failed"]:
            continue
        classes = ", ".join(f"{k} {n}" for k, n in x["failure_classes"].items())
        ids = ", ".join(f"{f['run']} ({f['class']})" for f in x["failed"][:max_ids])
        more = f" … and {len(x['failed']) - max_ids} more" if len(x["failed"]) > max_ids else ""
        lines.append(f"{v}: {len(x['failed'])} failed — {classes}: runs {ids}{more}")
    return lines
