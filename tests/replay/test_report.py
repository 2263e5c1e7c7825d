"""The HTML report: figures appear only with their data, text is escaped, and a real browser loads every image."""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from companion.replay.report import Obstacle, ReportData, build_html, render_figures, write_report

PNG_SIG = b"\x89PNG\r\n\x1a\n"
CHROMIUM = "/usr/bin/chromium"
IMG_RE = re.compile(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


def synthetic(n_events: int = 10) -> ReportData:
    """A 25 s flight climbing over two obstacles, motor 3 losing 40 % at t = 10 s, and the bookkeeping around it."""
    n = 500
    t = np.linspace(0.0, 25.0, n)
    x = np.linspace(0.0, 20.0, n)
    z = 2.0 + 3.0 * np.exp(-(((x - 7.0) / 2.0) ** 2)) + 2.5 * np.exp(-(((x - 14.0) / 2.0) ** 2))
    p = np.column_stack([x, 0.3 * np.sin(t / 3.0), z])
    target = np.column_stack([x, np.zeros(n), np.full(n, 2.0)])
    decay = np.exp(-t / 4.0)
    k = 250
    rt = np.linspace(0.0, 25.0, k)
    rho_true = np.ones((k, 4))
    rho_true[rt >= 10.0, 2] = 0.6
    rho_hat = np.ones((k, 4))
    rho_hat[:, 2] = np.where(rt < 10.0, 1.0, 0.6 + 0.4 * np.exp(-(rt - 10.0) / 1.5))
    motor_u = 0.5 + 0.05 * np.sin(rt[:, None] + np.arange(4)) + 0.2 * (rho_true < 1.0)
    base_events = [
        (0.0, "armed"),
        (0.5, "mode OFFBOARD"),
        (3.0, "waypoint 1 reached"),
        (10.0, "fault injected: motor 3 ρ=0.6"),
        (10.8, "fault detected: motor 3 effectiveness 0.78"),
        (12.0, "local-minimum trap escaped"),
        (15.0, "<script>alert('x')</script> & co"),
        (18.0, "link: heartbeat gap 0.4 s"),
        (22.0, "failsafe: RTL armed"),
        (25.0, "disarmed"),
    ]
    events = base_events + [(25.0 * i / max(n_events, 1), f"tick {i}") for i in range(max(0, n_events - 10))]
    return ReportData(
        title="Paper mission <fault run>",
        source="/runs/2024-01-01/paper.tlog",
        t=t,
        p=p,
        obstacles=[Obstacle(7.0, 0.0, 1.0, 4.0), Obstacle(14.0, 0.5, 1.2, 3.5)],
        p_target=target,
        p_ref=p + 0.05,
        z1=np.abs(p - target).sum(axis=1) * decay,
        z3=0.2 * decay,
        z4=0.05 * decay,
        rho_t=rt,
        rho_hat=rho_hat,
        rho_label="ρ̂ (adaptive law)",
        rho_true=rho_true,
        motor_t=rt,
        motor_u=motor_u,
        events=events,
        fault_windows=[(10.0, 25.0)],
        link={
            "simulator": {"tx": 12000, "rx": 11990, "rx_by_type": {"HEARTBEAT": 25, "ODOMETRY": 11000, "ACK": 3}},
            "companion": {"tx": 5000, "loss_pct": 0.08312, "latency_ms": {"p50": 1.234567, "p99": 9.87654}},
        },
        metrics={"rmse_z1_m": 0.0123456, "min_clearance_m": 0.5, "collisions": 0, "per_axis": {"x": 0.111111}},
        warnings=["damaged log region at t = 12.3 s (42 bytes skipped)"],
    )


@pytest.fixture(scope="module")
def full() -> ReportData:
    return synthetic()


@pytest.fixture(scope="module")
def figures(full: ReportData) -> list[tuple[str, str, bytes]]:
    return render_figures(full)


def test_all_figures_present(figures: list[tuple[str, str, bytes]]) -> None:
    assert [s for s, _, _ in figures] == ["trajectory", "tracking_errors", "rho", "motor_commands", "events"]
    for _, caption, png in figures:
        assert caption
        assert png.startswith(PNG_SIG)


def test_write_report(tmp_path: Path, full: ReportData) -> None:
    out = write_report(full, tmp_path / "sub" / "report.html")
    assert out == tmp_path / "sub" / "report.html" and out.is_file()
    page = out.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    assert "<title>Paper mission &lt;fault run&gt;</title>" in page
    assert "<h1>Paper mission &lt;fault run&gt;</h1>" in page
    assert "damaged log region at t = 12.3 s" in page
    assert page.index("damaged log region") < page.index("<h2>")  # the warning comes first
    imgs = IMG_RE.findall(page)
    assert len(imgs) == page.count("<img") == 5
    for b64 in imgs:
        assert base64.b64decode(b64).startswith(PNG_SIG)
    pngs = sorted((tmp_path / "sub" / "report_figures").glob("*.png"))
    assert [p.stem for p in pngs] == sorted(["trajectory", "tracking_errors", "rho", "motor_commands", "events"])
    assert all(p.read_bytes().startswith(PNG_SIG) for p in pngs)
    # escaping: the event text must not become markup
    assert "<script>" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; co" in page
    # metrics: 4 significant digits, nested as compact JSON; link: nested sections and count sub-tables
    assert ">0.01235<" in page and "{&quot;x&quot;:0.1111}" in page
    assert "<h3>simulator</h3>" in page and "<h3>companion</h3>" in page
    assert '<th>ODOMETRY</th><td class="num">11000</td>' in page
    assert ">1.235<" in page and ">0.08312<" in page


def test_rerun_drops_stale_figures(tmp_path: Path, full: ReportData) -> None:
    write_report(full, tmp_path / "r.html")
    write_report(ReportData(title="t", source="s", t=full.t, p=full.p), tmp_path / "r.html")
    assert [p.stem for p in (tmp_path / "r_figures").glob("*.png")] == ["trajectory"]


def test_only_trajectory_without_other_data(full: ReportData) -> None:
    d = ReportData(title="bare", source="x", t=full.t, p=full.p)
    figs = render_figures(d)
    assert [s for s, _, _ in figs] == ["trajectory"]
    page = build_html(d, figs)
    assert page.count("<img") == 1
    assert "Events" not in page and "Link statistics" not in page and "warnings" not in page.split("</style>")[1]


def test_many_events(full: ReportData) -> None:
    d = synthetic(n_events=700)
    d.t = full.t
    figs = dict((s, png) for s, _, png in render_figures(d))
    assert figs["events"].startswith(PNG_SIG)
    page = build_html(d, [])
    assert "<h2>Events (700)</h2>" in page
    assert page.count('<tr><td class="num">') == 500
    assert "200 more event(s) not shown" in page


def test_events_timeline_300(full: ReportData) -> None:
    d = ReportData(title="e", source="s", t=full.t, p=full.p, events=synthetic(300).events)
    stems = [s for s, _, _ in render_figures(d)]
    assert stems == ["trajectory", "events"]


def _chromium_or_fail() -> str:
    if os.access(CHROMIUM, os.X_OK):
        return CHROMIUM
    if os.environ.get("APF_NO_BROWSER") == "1":
        pytest.skip("APF_NO_BROWSER=1: headless browser check disabled")
    pytest.fail(
        f"{CHROMIUM} not found: install Debian's chromium (apt-get install -y chromium) "
        "or set APF_NO_BROWSER=1 to skip the browser check"
    )


CHECK_SCRIPT = """<script>
window.onload = function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
  var div = document.createElement("div");
  div.id = "imgcheck";
  div.textContent = "loaded " + ok + " of " + imgs.length;
  document.body.appendChild(div);
};
</script>
"""


def test_page_loads_in_headless_chromium(tmp_path: Path, full: ReportData, figures: list) -> None:
    exe = _chromium_or_fail()
    assert "<script" not in build_html(full, figures)  # the product page stays script-free
    page = tmp_path / "check.html"
    page.write_text(build_html(full, figures, extra_head=CHECK_SCRIPT), encoding="utf-8")
    cmd = [
        exe,
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-extensions",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--dump-dom",
        "--virtual-time-budget=5000",
        page.as_uri(),
    ]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("chromium did not finish within 60 s")
    finally:
        shutil.rmtree(tmp_path / "profile", ignore_errors=True)
    m = re.search(r'<div id="imgcheck">loaded (\d+) of (\d+)</div>', r.stdout)
    assert m, f"no image check in the dumped DOM (rc={r.returncode}); stderr tail:\n{r.stderr[-2000:]}"
    assert int(m.group(1)) == int(m.group(2)) == len(figures) == 5


def test_flat_link_and_value_formats(full: ReportData) -> None:
    d = ReportData(
        title="flat",
        source="s",
        t=full.t,
        p=full.p,
        link={"rx": 10, "tx": 900, "rx_by_type": {"A": 1, "B": 7}, "window": [1.23456, 2]},
        metrics={"pi": np.float64(np.pi), "n": np.int64(3), "ok": True, "none": None},
    )
    page = build_html(d, [])
    assert page.index("<th>rx</th>") < page.index("<th>tx</th>")  # a section keeps its order
    assert page.index("<th>B</th>") < page.index("<th>A</th>")  # a count table: most frequent first
    assert "[1.235,2]" in page
    assert ">3.142<" in page and ">3<" in page and ">yes<" in page and ">—<" in page
