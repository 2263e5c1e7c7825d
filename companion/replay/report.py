"""`companion report`: one self-contained HTML page (PNG figures embedded) that a person
opens in a browser — trajectory and obstacles, tracking errors, ρ̂ against the true ρ,
motor commands, an events timeline and link statistics.

ReportData is what the page is drawn from; replay and run directories both fill it.
"""

from __future__ import annotations

import base64
import html
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Obstacle:
    x: float  # m, ENU
    y: float
    radius: float  # r_c, m
    height: float  # top, m


@dataclass
class ReportData:
    title: str
    source: str  # what the page was made from (a path)
    t: np.ndarray  # (N,) s
    p: np.ndarray  # (N, 3) ENU position, m
    obstacles: list[Obstacle] = field(default_factory=list)
    p_target: np.ndarray | None = None  # (N, 3) where the vehicle was asked to go (the target path)
    p_ref: np.ndarray | None = None  # (N, 3) the APF reference p_d
    z1: np.ndarray | None = None  # (N,) |p − target|, m
    z3: np.ndarray | None = None  # (N,) |p − p_d|, m
    z4: np.ndarray | None = None  # (N,) |z4| of the attitude system
    rho_t: np.ndarray | None = None  # (K,) s
    rho_hat: np.ndarray | None = None  # (K, n) estimate
    rho_label: str = "ρ̂"  # e.g. "ρ̂ (adaptive law)", "ρ̂ (passive, absolute)", "relative effectiveness"
    rho_true: np.ndarray | None = None  # (K, n) the true ρ on rho_t where known (simulation)
    motor_t: np.ndarray | None = None  # (M,) s
    motor_u: np.ndarray | None = None  # (M, n) normalized commands 0..1
    motor_label: str = "motor command (0..1)"
    events: list[tuple[float, str]] = field(default_factory=list)  # (t s, text)
    fault_windows: list[tuple[float, float]] = field(default_factory=list)  # (start s, end s)
    link: dict = field(default_factory=dict)  # statistics, shown as tables (nested dicts allowed)
    metrics: dict = field(default_factory=dict)  # headline figures, shown as a table
    warnings: list[str] = field(default_factory=list)  # shown at the top (damaged log regions, …)
    shows: str = ""  # what span of the log the figures show (e.g. "flight 2 of 3, boot 1, 10.0–95.2 s")


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------

_DPI = 100
_WIDTH_IN = 9.0
_MAX_EVENT_LABELS = 25
_MAX_EVENT_ROWS = 500
_FIGURE_STEMS = {"trajectory", "tracking_errors", "rho", "motor_commands", "events"}  # what write_report may own
_EVENT_COLOURS = {  # kind → colour; order is the classification order
    "fault": "tab:red",
    "trap": "tab:orange",
    "failsafe": "tab:purple",
    "mode/arm": "tab:blue",
    "other": "tab:gray",
}


def _present(a: np.ndarray | None) -> bool:
    """A series counts as data only when it exists and is non-empty."""
    return a is not None and np.size(a) > 0


def _pair(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Trim a time base and its series to a common length, so a short log still plots instead of raising."""
    t = np.asarray(t, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    n = min(len(t), len(y))
    return _gapped(t[:n], y[:n])


def _gapped(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A NaN row inside every telemetry gap (longer than 1 s and 10 typical steps), so a line
    is not drawn straight across time that has no data (a 15 s silence is no ramp)."""
    if len(t) < 3:
        return t, y
    dt = np.diff(t)
    step = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    gaps = np.flatnonzero(dt > max(1.0, 10.0 * step))
    if not gaps.size:
        return t, y
    t2 = np.insert(t, gaps + 1, t[gaps] + 0.5 * dt[gaps])
    y2 = np.insert(y, gaps + 1, np.nan, axis=0)
    return t2, y2


def _mpl_label(s: str) -> str:
    """matplotlib places a combining circumflex badly; draw ρ̂ with mathtext instead (when the text has no '$')."""
    if "$" in s:
        return s
    return s.replace("ρ̂", r"$\hat{\rho}$")


def _png(fig) -> bytes:
    """Render a figure to PNG bytes in memory and free it (pyplot keeps every open figure alive)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return buf.getvalue()


def _shade(ax, windows: list[tuple[float, float]], label: bool = True) -> None:
    """Fault windows in light red, so effects can be read against their cause."""
    for i, (a, b) in enumerate(windows):
        ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0, label="fault window" if label and i == 0 else None)


def event_kind(text: str) -> str:
    """Classify an event by its text, for its colour on the timeline."""
    s = text.lower()
    if "fault" in s:
        return "fault"
    if "trap" in s:
        return "trap"
    if "failsafe" in s:
        return "failsafe"
    if s in ("armed", "disarmed", "arm accepted") or s.startswith("mode "):  # not "PreArm: …"/"Arm: …" checks
        return "mode/arm"
    return "other"


def _fig_trajectory(d: ReportData) -> tuple[str, str, bytes] | None:
    import matplotlib.pyplot as plt

    p = np.asarray(d.p, dtype=float).reshape(-1, 3)
    if not np.isfinite(p).any():
        return None
    fig = plt.figure(figsize=(_WIDTH_IN, 6))
    ax = fig.add_subplot(projection="3d")
    pts = [p]
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=1.6, label="vehicle p")
    for arr, colour, lab in ((d.p_target, "tab:green", "target"), (d.p_ref, "tab:orange", "APF reference p_d")):
        if _present(arr):
            q = np.asarray(arr, dtype=float).reshape(-1, 3)
            ax.plot(q[:, 0], q[:, 1], q[:, 2], "--", color=colour, lw=1.1, label=lab)
            pts.append(q)
    fin = p[np.isfinite(p).all(axis=1)]
    if len(fin):
        ax.scatter(*fin[0], color="tab:green", marker="o", s=30, label="start")
        ax.scatter(*fin[-1], color="tab:red", marker="X", s=40, label="end")
    th = np.linspace(0.0, 2.0 * np.pi, 40)
    T, Z = np.meshgrid(th, np.array([0.0, 1.0]))
    for k, ob in enumerate(d.obstacles):
        h = max(float(ob.height), 0.0)
        xs, ys = ob.x + ob.radius * np.cos(T), ob.y + ob.radius * np.sin(T)
        ax.plot_surface(xs, ys, Z * h, color="tab:gray", alpha=0.3, linewidth=0)
        ax.plot(
            ob.x + ob.radius * np.cos(th), ob.y + ob.radius * np.sin(th), np.full_like(th, h), color="dimgray", lw=0.8
        )
        ax.plot([], [], color="tab:gray", alpha=0.5, lw=6, label="obstacles" if k == 0 else None)
        pts.append(np.array([[ob.x - ob.radius, ob.y - ob.radius, 0.0], [ob.x + ob.radius, ob.y + ob.radius, h]]))
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = hi - lo
    big = max(float(span.max()), 1.0)
    span = np.maximum(span, 0.2 * big)  # equal-ish: true scale, but never flatter than 1:5
    mid = (lo + hi) / 2.0
    ax.set_xlim(mid[0] - span[0] / 2 * 1.05, mid[0] + span[0] / 2 * 1.05)
    ax.set_ylim(mid[1] - span[1] / 2 * 1.05, mid[1] + span[1] / 2 * 1.05)
    ax.set_zlim(min(0.0, mid[2] - span[2] / 2 * 1.05), mid[2] + span[2] / 2 * 1.05)
    ax.set_box_aspect(tuple(float(s) for s in span))
    from matplotlib.ticker import MaxNLocator

    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))  # a short axis would otherwise crowd its tick labels
    ax.set_xlabel("x east (m)", labelpad=8)
    ax.set_ylabel("y north (m)", labelpad=8)
    ax.set_zlabel("z up (m)", labelpad=6)
    ax.set_title("Trajectory (ENU)")
    ax.legend(loc="upper left", fontsize=8)
    caption = f"3D trajectory (ENU) with {len(d.obstacles)} obstacle(s) as cylinders"
    return "trajectory", caption, _png(fig)


def _fig_errors(d: ReportData) -> tuple[str, str, bytes] | None:
    import matplotlib.pyplot as plt

    series = [
        (name, arr, ylab)
        for name, arr, ylab in (
            ("z1", d.z1, "z1 = |p − target| (m)"),
            ("z3", d.z3, "z3 = |p − p_d| (m)"),
            ("z4", d.z4, "|z4|"),
        )
        if _present(arr)
    ]
    if not series or not _present(d.t):
        return None
    fig, axes = plt.subplots(len(series), 1, figsize=(_WIDTH_IN, 2.4 * len(series) + 0.6), sharex=True, squeeze=False)
    for k, (ax, (name, arr, ylab)) in enumerate(zip(axes[:, 0], series)):
        t, y = _pair(d.t, arr)
        for j in range(y.shape[1]):
            ax.plot(t, y[:, j], lw=1.1, label=name if y.shape[1] == 1 else f"{name}[{j}]")
        _shade(ax, d.fault_windows, label=k == 0)
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
        if y.shape[1] > 1 or (k == 0 and d.fault_windows):  # a lone series is named by its y label already
            ax.legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title("Tracking errors")
    axes[-1, 0].set_xlabel("t (s)")
    names = ", ".join(s[0] for s in series)
    return "tracking_errors", f"Tracking errors over time ({names}); fault windows shaded", _png(fig)


def _fig_rho(d: ReportData) -> tuple[str, str, bytes] | None:
    import matplotlib.pyplot as plt

    if not (_present(d.rho_t) and _present(d.rho_hat)):
        return None
    t, rh = _pair(d.rho_t, d.rho_hat)
    tr, rt = _pair(d.rho_t, d.rho_true) if _present(d.rho_true) else (None, None)
    fig, ax = plt.subplots(figsize=(_WIDTH_IN, 4))
    for i in range(rh.shape[1]):
        colour = f"C{i % 10}"
        ax.plot(t, rh[:, i], color=colour, lw=1.4, label=f"motor {i + 1}")
        if rt is not None and i < rt.shape[1]:
            ax.plot(tr, rt[:, i], "--", color=colour, lw=1.0, alpha=0.9)
    if rt is not None:
        ax.plot([], [], "--", color="black", lw=1.0, label="true ρ (dashed)")
    _shade(ax, d.fault_windows)
    vals = rh[np.isfinite(rh)]
    lo = min(0.0, float(vals.min()) - 0.02) if vals.size else 0.0
    hi = max(1.05, float(vals.max()) + 0.02) if vals.size else 1.05
    ax.set_ylim(lo, hi)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(_mpl_label(d.rho_label))
    ax.set_title(_mpl_label(f"{d.rho_label} per motor"))
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)  # outside: never hides a curve
    cap = f"{d.rho_label} per motor" + (" with the true ρ dashed" if rt is not None else "")
    return "rho", cap, _png(fig)


def _fig_motors(d: ReportData) -> tuple[str, str, bytes] | None:
    import matplotlib.pyplot as plt

    if not (_present(d.motor_t) and _present(d.motor_u)):
        return None
    t, u = _pair(d.motor_t, d.motor_u)
    fig, ax = plt.subplots(figsize=(_WIDTH_IN, 3.6))
    for i in range(u.shape[1]):
        ax.plot(t, u[:, i], color=f"C{i % 10}", lw=1.0, label=f"motor {i + 1}")
    _shade(ax, d.fault_windows)
    ax.set_xlabel("t (s)")
    short, _, source = d.motor_label.partition(" from ")
    ax.set_ylabel(short)  # the source goes in the title: a long label would spill outside the axes
    ax.set_title("Motor commands" + (f"\n{source}" if source else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return "motor_commands", f"Motor commands over time ({d.motor_label})", _png(fig)


def _pick_labels(times: np.ndarray, kinds: list[str], limit: int) -> list[int]:
    """Which events get a text label, in placement priority: faults, failsafes and traps first (they matter most
    when labels compete for room), then the rest spread evenly over the run."""
    order = [int(i) for i in np.argsort(times, kind="stable")]
    first = ("fault", "failsafe", "trap", "mode/arm")  # arming and mode changes before pre-arm chatter
    important = [i for i in order if kinds[i] in first]
    rest = [i for i in order if kinds[i] not in first]
    if len(important) >= limit:
        return [important[int(k)] for k in np.unique(np.linspace(0, len(important) - 1, limit).round())]
    room = limit - len(important)
    if len(rest) > room:
        rest = [rest[int(k)] for k in np.unique(np.linspace(0, len(rest) - 1, room).round())]
    return important + rest


def _fig_events(d: ReportData) -> tuple[str, str, bytes] | None:
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    if not d.events:
        return None
    times = np.array([float(e[0]) for e in d.events])
    texts = [str(e[1]) for e in d.events]
    kinds = [event_kind(s) for s in texts]
    finite = times[np.isfinite(times)]
    t0, t1 = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if _present(d.t):
        tt = np.asarray(d.t, dtype=float)
        tt = tt[np.isfinite(tt)]
        if tt.size:
            t0, t1 = min(t0, float(tt.min())), max(t1, float(tt.max()))
    span = max(t1 - t0, 1e-6)
    levels = 6
    fig, ax = plt.subplots(figsize=(_WIDTH_IN, 3.4))
    _shade(ax, d.fault_windows)
    ax.axhline(0.0, color="black", lw=0.8)
    many = len(times) > 60
    for kind, colour in reversed(_EVENT_COLOURS.items()):  # faults drawn last, on top
        sel = np.array([k == kind for k in kinds])
        if sel.any():
            ax.scatter(
                times[sel],
                np.zeros(int(sel.sum())),
                color=colour,
                marker="|" if many else "o",
                s=60 if many else 28,
                linewidths=0.8 if many else None,
                zorder=3,
                alpha=0.8,
            )
    # Greedy placement: a label takes the lowest level where it overlaps no other label, else it is left off.
    axes_w_in = _WIDTH_IN * 0.85
    char_w = 0.075 * span / axes_w_in  # ≈ 7 pt text, in data units per character
    placed: list[list[tuple[float, float]]] = [[] for _ in range(levels)]
    n_labelled = 0
    for i in _pick_labels(times, kinds, _MAX_EVENT_LABELS):
        if not np.isfinite(times[i]):
            continue
        text = texts[i] if len(texts[i]) <= 28 else texts[i][:27] + "…"
        w = (len(text) + 1) * char_w
        x = float(times[i])
        right = x > t0 + 0.7 * span
        a, b = (x - w, x) if right else (x, x + w)
        lvl = next((k for k in range(levels) if all(b < c or a > e for c, e in placed[k])), None)
        if lvl is None:
            continue
        placed[lvl].append((a - char_w, b + char_w))
        y = lvl + 1.0
        colour = _EVENT_COLOURS[kinds[i]]
        ax.plot([x, x], [0.0, y], color=colour, lw=0.6, alpha=0.6)
        ax.text(x, y, text, fontsize=7, ha="right" if right else "left", va="center", color=colour, clip_on=False)
        n_labelled += 1
    ax.set_xlim(t0 - 0.02 * span, t1 + 0.02 * span)
    ax.set_ylim(-0.8, levels + 0.8)
    ax.set_yticks([])
    for side in ("left", "right", "top"):
        ax.spines[side].set_visible(False)
    ax.set_xlabel("t (s)")
    ax.set_title(f"Events ({len(times)})")
    handles = [
        Line2D([], [], color=c, marker="o", ls="", label=k) for k, c in _EVENT_COLOURS.items() if k in set(kinds)
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, ncol=len(handles))
    cap = f"Events timeline: {len(times)} event(s)"
    if n_labelled < len(times):
        cap += f", {n_labelled} labelled (the rest as markers only; all are listed in the table)"
    return "events", cap, _png(fig)


def render_figures(d: ReportData) -> list[tuple[str, str, bytes]]:
    """The page's figures as (file stem, caption, PNG bytes), each only where its data exists; nothing touches disk."""
    import matplotlib

    matplotlib.use("Agg")  # headless: report generation must work on a server without a display
    figs: list[tuple[str, str, bytes]] = []
    makers = [_fig_errors, _fig_rho, _fig_motors, _fig_events]
    if _present(d.p):
        makers.insert(0, _fig_trajectory)
    for make in makers:
        f = make(d)
        if f is not None:
            figs.append((f[0], f"{f[1]} · {d.shows}" if d.shows else f[1], f[2]))
    return figs


# ---------------------------------------------------------------------------------------------
# HTML
# ---------------------------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto; max-width: 1000px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { margin-bottom: 0.2em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.6em; }
.source { color: #555; font-size: 0.9em; word-break: break-all; }
.warnings { background: #fff4e5; border: 2px solid #e08a00; border-radius: 6px; padding: 0.6em 1em; margin: 1em 0; }
.warnings strong { color: #a35a00; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
table table { margin: 0; font-size: 1em; }
code { font-size: 0.95em; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { color: #444; font-size: 0.9em; margin-top: 0.3em; }
.note { color: #666; font-style: italic; }
"""


def _plain(v):
    """JSON-able copy of a value: numpy → Python, floats to 4 significant digits."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple | set):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return _plain(v.item())
    if isinstance(v, float):
        return float(f"{v:.4g}") if np.isfinite(v) else v
    return v


def fmt_value(v) -> str:
    """Display text of one metric/link value: floats to 4 significant digits, containers as compact JSON."""
    if isinstance(v, np.generic):
        v = v.item()
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict | list | tuple | set | np.ndarray):
        return json.dumps(_plain(v), ensure_ascii=False, separators=(",", ":"), default=str)
    return str(v)


def _is_num(v) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


def _td(v) -> str:
    cls = ' class="num"' if _is_num(v) else ""
    return f"<td{cls}>{html.escape(fmt_value(v))}</td>"


def _dict_table(d: dict, depth: int = 0) -> str:
    """Two-column table of a dict; a dict value becomes a nested table (a table of counts sorted, largest first)."""
    items = list(d.items())
    if items and all(_is_num(v) and float(v).is_integer() for _, v in items) and depth > 0:
        items.sort(key=lambda kv: -float(kv[1]))  # an rx_by_type-style count table: most frequent first
    rows = []
    for k, v in items:
        key = f"<th>{html.escape(str(k))}</th>"
        if isinstance(v, dict) and v and depth < 6:
            rows.append(f"<tr>{key}<td>{_dict_table(v, depth + 1)}</td></tr>")
        else:
            rows.append(f"<tr>{key}{_td(v)}</tr>")
    return "<table>" + "".join(rows) + "</table>"


def _link_html(link: dict) -> str:
    """Link statistics: one table per section when nested ({"simulator": {...}, ...}), else one table."""
    if not link:
        return ""
    parts = ["<h2>Link statistics</h2>"]
    if all(isinstance(v, dict) for v in link.values()):
        for name, sec in link.items():
            parts.append(f"<h3>{html.escape(str(name))}</h3>")
            parts.append(_dict_table(sec) if sec else '<p class="note">no statistics</p>')
    else:
        parts.append(_dict_table(link))
    return "\n".join(parts)


def _events_html(events: list[tuple[float, str]]) -> str:
    if not events:
        return ""
    ev = sorted(events, key=lambda e: float(e[0]) if np.isfinite(float(e[0])) else float("inf"))
    shown = ev[:_MAX_EVENT_ROWS]
    rows = "".join(
        f'<tr><td class="num">{html.escape(f"{float(t):.3f}")}</td><td>{html.escape(str(s))}</td></tr>'
        for t, s in shown
    )
    out = [f"<h2>Events ({len(ev)})</h2>", f"<table><tr><th>t (s)</th><th>event</th></tr>{rows}</table>"]
    if len(ev) > len(shown):
        out.append(f'<p class="note">{len(ev) - len(shown)} more event(s) not shown (first {len(shown)} listed).</p>')
    return "\n".join(out)


def build_html(d: ReportData, figures: list[tuple[str, str, bytes]], extra_head: str = "") -> str:
    """One self-contained HTML5 page (figures as data URIs, inline CSS, no scripts) that opens anywhere offline.

    extra_head is inserted verbatim into <head> (trusted input only: tests use it to add a checking script).
    """
    esc = html.escape
    body: list[str] = [f"<h1>{esc(d.title)}</h1>", f'<p class="source">Source: <code>{esc(str(d.source))}</code></p>']
    if d.warnings:
        items = "".join(f"<li>{esc(str(w))}</li>" for w in d.warnings)
        body.append(
            f'<div class="warnings" role="alert"><strong>Warnings ({len(d.warnings)})</strong><ul>{items}</ul></div>'
        )
    if _present(d.t):
        t = np.asarray(d.t, dtype=float)
        t = t[np.isfinite(t)]
        if t.size:
            body.append(f"<p>{t.size} samples, t = {t.min():.4g} … {t.max():.4g} s.</p>")
    if d.metrics:
        rows = "".join(f"<tr><th>{esc(str(k))}</th>{_td(v)}</tr>" for k, v in d.metrics.items())
        body.append(f"<h2>Metrics</h2><table>{rows}</table>")
    if figures:
        body.append("<h2>Figures</h2>")
        for stem, caption, png in figures:
            b64 = base64.b64encode(png).decode("ascii")
            body.append(
                f'<figure id="fig-{esc(stem)}"><img src="data:image/png;base64,{b64}" alt="{esc(caption)}">'
                f"<figcaption>{esc(caption)}</figcaption></figure>"
            )
    body.append(_events_html(d.events))
    body.append(_link_html(d.link))
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{esc(d.title)}</title>\n<style>{_CSS}</style>\n{extra_head}</head>\n<body>\n"
        + "\n".join(b for b in body if b)
        + "\n</body>\n</html>\n"
    )


def write_report(d: ReportData, out_path: str | Path) -> Path:
    """Write the HTML page, and each figure as a PNG in `<stem>_figures/` next to it so single figures can be shared."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figures = render_figures(d)
    fig_dir = out.parent / f"{out.stem}_figures"
    fig_dir.mkdir(exist_ok=True)
    for stale in _FIGURE_STEMS - {s for s, _, _ in figures}:  # a figure from an earlier run that no longer applies
        (fig_dir / f"{stale}.png").unlink(missing_ok=True)
    for stem, _, png in figures:
        (fig_dir / f"{stem}.png").write_bytes(png)
    out.write_text(build_html(d, figures), encoding="utf-8")
    return out
