"""Campaigns (issue 6): sweep validation, seeded scenarios, the local pool and a real Dask
LocalCluster giving the same rows, a lost worker's runs coming back, and a row re-flown
with `mission run --from-campaign`."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
from pathlib import Path

import pytest

from companion.campaign.outcome import COLUMNS, SUCCESS_FINAL_Z1_M, trap_episodes
from companion.campaign.runner import dask_executor, read_rows, specs_for
from companion.campaign.summary import Z95, percentile, summarize, wilson
from companion.campaign.sweep import _dist_to_polyline, _path_points, draw_scenario, load_sweep, target_path
from companion.cli import main

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "configs" / "missions" / "paper-realistic.toml"

# 4 runs × 2 variants of 6 s: small enough for the suite, varied enough to have traps, faults, successes
# and failures (a fast target and a trap pair: too little time to escape and rejoin)
SWEEP = f"""
[campaign]
name = "tiny"
base = "{BASE}"
runs = 4
seed = 11
variants = ["improved", "no-ftc"]
duration_s = 6.0

[target]
segments = [1, 2]
speed_mps = [1.0, 1.4]
heading_deg = [80.0, 100.0]
turn_deg = [-20.0, 20.0]

[obstacles]
count = [1, 2]
along_s = [1.5, 3.5]
offset_m = [-2.0, 2.0]
height = [10.0, 12.0]
r_p = [1.6, 2.0]
r_c = [0.6, 0.9]
trap_pair_probability = 0.8
trap_pair_at_s = [2.0, 3.5]
clear_end_s = 1.0

[faults]
motors = [1, 2]
rho = [0.5, 1.0]
onset_s = [1.0, 4.0]

[disturbances]
probability = 0.5
amplitude = [0.0, 0.05]
onset_s = [0.0, 3.0]
duration_s = [1.0, 3.0]
"""


def _sweep(tmp: Path, text: str = SWEEP, name: str = "tiny.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _key(rows):
    return sorted(({c: r[c] for c in COLUMNS if c != "wall_s"} for r in rows), key=lambda r: (r["run"], r["variant"]))


@pytest.fixture(scope="module")
def pool_campaign(tmp_path_factory):
    """The tiny campaign through a local pool of 2 processes: (sweep file, rows file, exit code)."""
    d = tmp_path_factory.mktemp("campaign")
    sweep = _sweep(d)
    out = d / "pool.csv"
    rc = main(["campaign", str(sweep), "--workers", "2", "-o", str(out), "--quiet"])
    return sweep, out, rc


# --- the sweep file ----------------------------------------------------------------


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("r_c = [0.6, 0.9]", "r_c = [0.6, 0.9]\nradius = 2.0", "obstacles.radius: unknown key"),
        ('variants = ["improved", "no-ftc"]', 'variants = ["improved", "fast"]', "campaign.variants"),
        ("r_c = [0.6, 0.9]", "r_c = [1.7, 1.9]", "obstacles.r_c"),
        ("rho = [0.5, 1.0]", "rho = [0.5, 1.2]", "faults.rho"),
        ("onset_s = [1.0, 4.0]", "onset_s = [4.0, 1.0]", "faults.onset_s: range must be [low, high]"),
        ("onset_s = [1.0, 4.0]", "onset_s = [1.0, 7.0]", "faults.onset_s: must end before"),
        ("runs = 4\n", "", "campaign.runs: missing"),
        (f'base = "{BASE}"', 'base = "no-such-mission.toml"', "campaign.base"),
        ("[faults]", "[faults]\nwindows = 0", "faults.windows"),
        ("[obstacles]", "[obstacle]", "obstacle: unknown section"),
    ],
)
def test_bad_sweep_files_exit_2_with_one_line(tmp_path, capsys, old, new, key):
    assert old in SWEEP
    p = _sweep(tmp_path, SWEEP.replace(old, new, 1), "bad.toml")
    assert main(["campaign", str(p), "--quiet", "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0] and key in err[0], err
    assert not (tmp_path / "x.csv").exists()


def test_bad_base_mission_names_its_own_file(tmp_path, capsys):
    base = tmp_path / "base.toml"
    text = BASE.read_text().replace("duration_s = 40.0", "duration_s = -1.0")
    base.write_text(text.replace("../", f"{BASE.parent}/../"))
    p = _sweep(tmp_path, SWEEP.replace(str(BASE), str(base)))
    assert main(["campaign", str(p), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(base) in err[0] and "mission.duration_s" in err[0]


# --- scenarios -------------------------------------------------------------------


def test_scenarios_are_seeded_per_run(tmp_path):
    p = _sweep(tmp_path)
    a, b = load_sweep(p), load_sweep(p)
    scen = [draw_scenario(a, k) for k in range(12)]
    assert scen == [draw_scenario(b, k) for k in range(12)]
    assert len({json.dumps(s, sort_keys=True) for s in scen}) == 12
    # run k is the same however many runs the campaign has, and every variant flies it
    few, many = specs_for(a, 2), specs_for(a, 4)
    assert [s.scenario for s in few] == [s.scenario for s in many[:4]]
    assert few[0].scenario == few[1].scenario and {few[0].variant, few[1].variant} == {"improved", "no-ftc"}
    # another campaign seed, other scenarios
    c = load_sweep(_sweep(tmp_path, SWEEP.replace("seed = 11", "seed = 12"), "other.toml"))
    assert all(draw_scenario(c, k)["obstacles"] != scen[k]["obstacles"] for k in range(12))


def test_generator_keeps_start_and_end_clear(tmp_path):
    """The documented rules hold on a crowded field: r_p circles clear of the start and of the
    target's last seconds, collision cylinders apart, faults on 1–2 motors with ρ in range."""
    crowded = SWEEP
    for old, new in (
        ("count = [1, 2]", "count = [6, 10]"),
        ("along_s = [1.5, 3.5]", "along_s = [0.0, 20.0]"),
        ("clear_end_s = 1.0", "clear_end_s = 4.0\nclear_end_m = 0.7\nclear_start_m = 0.8\nmin_gap_m = 0.2"),
        ("duration_s = 6.0", "duration_s = 20.0"),
        ("trap_pair_at_s = [2.0, 3.5]", "trap_pair_at_s = [3.0, 12.0]"),
    ):
        crowded = crowded.replace(old, new)
    sw = load_sweep(_sweep(tmp_path, crowded))
    pairs = placed = 0
    for k in range(150):
        sc = draw_scenario(sw, k)
        path = target_path(sc["target"])
        end = _path_points(path, 16.0, 20.0)
        obs = sc["obstacles"]
        placed += len(obs)
        for x, y, _, r_p, r_c in obs:
            assert math.hypot(x, y) >= r_p + 0.8 - 1e-9
            assert _dist_to_polyline(x, y, end) >= r_p + 0.7 - 1e-9
            assert 0.6 <= r_c <= 0.9 and r_c < r_p
        n_pair = 2 if len(obs) >= 2 and obs[0][2:] == obs[1][2:] and _touching(obs[0], obs[1]) else 0
        pairs += n_pair // 2
        for i in range(n_pair, len(obs)):
            for j in range(i):
                assert math.hypot(obs[i][0] - obs[j][0], obs[i][1] - obs[j][1]) >= obs[i][4] + obs[j][4] + 0.2 - 1e-9
        (on, end_s, rho), = sc["faults"]
        assert 1.0 <= on <= 4.0 and end_s is None
        assert 1 <= sum(r < 1.0 for r in rho) <= 2 and all(0.5 <= r <= 1.0 for r in rho)
    assert 80 < pairs < 150 and placed > 150 * 5


def _touching(a, b) -> bool:
    return abs(math.hypot(a[0] - b[0], a[1] - b[1]) - 2 * a[4]) < 1e-2


def test_missions_travel_as_plain_data():
    """Workers get the base mission as plain data (compiled dataclasses do not unpickle)."""
    import pickle

    from companion.campaign.plain import from_plain, to_plain
    from quadmodel.schema import load_mission

    ms = load_mission(BASE)
    plain = pickle.loads(pickle.dumps(to_plain(ms)))
    assert from_plain(plain) == ms and repr(from_plain(plain)) == repr(ms)
    with pytest.raises(ValueError, match="not a class of this package"):
        from_plain({"__dataclass__": "os:system", "fields": {}})


def test_scenario_as_a_mission_file_is_the_same_mission(tmp_path):
    """Over MAVLink sim-bridge reads a file: the scenario written as one (including the base)
    loads to the mission the campaign flew."""
    from dataclasses import replace

    from companion.campaign.outcome import CRITERIA
    from companion.campaign.sweep import build_mission, scenario_toml
    from quadmodel.schema import load_mission

    sw = load_sweep(_sweep(tmp_path))
    for k in range(6):
        sc = draw_scenario(sw, k)
        f = tmp_path / f"run{k}.toml"
        f.write_text(scenario_toml(sc, BASE))
        flown = build_mission(sw.base, sc, CRITERIA)
        assert replace(load_mission(f), criteria=CRITERIA, source=flown.source) == flown


# --- statistics --------------------------------------------------------------------


def test_wilson_interval_is_the_score_test_inversion():
    for k, n in ((0, 10), (3, 10), (95, 100), (100, 100), (412, 1000)):
        lo, hi = wilson(k, n)
        p = k / n
        assert 0.0 <= lo <= p <= hi <= 1.0
        for q in (lo, hi):  # the ends are where |p̂ − q| = z·√(q(1−q)/n)
            if 0.0 < q < 1.0:
                assert abs(abs(p - q) - Z95 * math.sqrt(q * (1 - q) / n)) < 1e-12
    assert wilson(0, 10)[0] == 0.0 and abs(wilson(0, 10)[1] - 0.2775) < 1e-4
    assert wilson(0, 0) == (0.0, 1.0)


def test_summary_counts_and_percentiles():
    def row(run, variant, ok, conv, clear):
        return {"run": run, "variant": variant, "success": ok, "failure": "" if ok else "stall", "collisions": 0,
                "min_surface_clearance_m": clear, "traps": 1, "trap_escapes": int(ok), "rho_err": 0.1,
                "rho_conv_s": conv, "est_conv_s": conv, "wall_s": 1.0}  # fmt: skip

    rows = [row(k, "a", k != 2, math.inf if k == 3 else float(k), 0.1 * k) for k in range(5)]
    rows += [row(k, "b", k == 0, 1.0, None) for k in range(5)]
    s = summarize(rows, ["a", "b"])
    a = s["a"]
    assert a["successes"] == 4 and a["failed"] == [{"run": 2, "class": "stall"}]
    assert a["surface_clearance_m"] == {"n": 5, "min": 0.0, "p5": 0.0, "median": 0.2}
    assert a["rho_conv_s"] == {"n": 5, "median": 2.0, "p90": None, "never": 1}  # p90 is the inf one
    assert s["b"]["paired_with_a"] == {"runs": 5, "both": 1, "only_a": 3, "only_b": 0, "neither": 1}
    assert percentile([3.0, 1.0, 2.0], 50) == 2.0 and percentile([], 50) is None


def test_trap_episodes_merge_chatter():
    import numpy as np

    t = np.arange(0, 10, 0.1)
    flag = ((t > 1) & (t < 2)) | ((t > 2.5) & (t < 3)) | (t > 8)
    assert trap_episodes(t, flag) == [(pytest.approx(1.1), pytest.approx(3.0)), (pytest.approx(8.1), None)]


# --- running it ----------------------------------------------------------------------


def test_local_pool_campaign_rows_and_summary(pool_campaign, tmp_path):
    sweep, out, rc = pool_campaign
    assert rc == 0
    rows = read_rows(out)
    assert sorted((r["run"], r["variant"]) for r in rows) == [(k, v) for k in range(4) for v in ("improved", "no-ftc")]
    for r in rows:
        assert r["success"] == (r["collisions"] == 0 and r["final_z1_m"] < SUCCESS_FINAL_Z1_M)
        assert (r["failure"] == "") == r["success"]
        assert json.loads(r["scenario"])["run"] == r["run"] and r["wall_s"] > 0
        assert r["rho_err"] is not None  # every run has a fault
    nf = [r for r in rows if r["variant"] == "no-ftc"]
    assert all(r["rho_conv_s"] == math.inf for r in nf)  # ρ̂ frozen at 1 never settles
    doc = json.loads(out.with_name("pool.summary.json").read_text())
    s = doc["variants_summary"]
    assert doc["errors"] == [] and s["improved"]["runs"] == 4 and s["no-ftc"]["runs"] == 4
    ok = sum(r["success"] for r in rows if r["variant"] == "improved")
    assert s["improved"]["successes"] == ok and s["improved"]["success_ci95"] == [round(x, 6) for x in wilson(ok, 4)]
    # one worker (in this process) gives the same rows
    out1 = tmp_path / "serial.csv"
    assert main(["campaign", str(sweep), "--workers", "1", "-o", str(out1), "--quiet"]) == 0
    assert _key(read_rows(out1)) == _key(rows)


# in this process, one batch of 4 per variant (≈ 35 s of CPU), and batches of 3 and 1 over 2 workers
# (≈ 65 s): both in `make test-slow` (CI runs it after make sitl)
@pytest.mark.parametrize(("workers", "size"), [pytest.param("1", "4", marks=pytest.mark.slow),
                                               pytest.param("2", "3", marks=pytest.mark.slow)])  # fmt: skip
def test_batch_simulator_campaign_gives_the_pool_rows(pool_campaign, tmp_path, workers, size):
    """--batch flies the runs of a variant together (plants as arrays over scenarios): the
    rows equal the one-by-one pool's, in this process and over 2 workers."""
    sweep, out, _ = pool_campaign
    ref = _key(read_rows(out))
    b = tmp_path / f"batch-{workers}.csv"
    assert main(["campaign", str(sweep), "--batch", size, "--workers", workers, "-o", str(b), "--quiet"]) == 0
    assert _key(read_rows(b)) == ref


def test_dask_local_cluster_same_rows_and_lost_worker(pool_campaign):
    from distributed import Client, LocalCluster

    sweep, out, _ = pool_campaign
    ref = _key(read_rows(out))
    # death_timeout bounds each worker's start; close(timeout) bounds the teardown
    cluster = LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                           dashboard_address=None, death_timeout=20)  # fmt: skip
    try:
        dask_out = out.with_name("dask.csv")
        rc = main(["campaign", str(sweep), "--dask", cluster.scheduler_address, "-o", str(dask_out), "--quiet"])
        assert rc == 0
        assert _key(read_rows(dask_out)) == ref
        # a worker killed while it is flying runs: the scheduler gives them to the other worker
        specs = specs_for(load_sweep(sweep))
        rows, killed = [], None
        with Client(cluster.scheduler_address, timeout=20) as c:
            for _, row in dask_executor(c, stall_timeout_s=60)(specs):
                assert not isinstance(row, str), row
                rows.append(row)
                busy = {w: ks for w, ks in c.processing().items() if ks}
                if killed is None and busy and len(rows) < len(specs) - 2:
                    w, killed = next(iter(busy.items()))  # the runs it was flying
                    os.kill(c.run(os.getpid, workers=[w])[w], signal.SIGKILL)
        assert killed and _key(rows) == ref
    finally:
        cluster.close(timeout=30)


def test_from_campaign_reflies_a_row(pool_campaign, tmp_path, capsys):
    _, out, _ = pool_campaign
    rows = read_rows(out)
    picks = [next(r for r in rows if r["success"]), next(r for r in rows if not r["success"])]
    for row in picks:
        js = tmp_path / f"m{row['run']}{row['variant']}.json"
        rc = main(["mission", "run", "--from-campaign", f"{out}:{row['run']}", "--variant", row["variant"],
                   "--in-process", "--quiet", "--json", str(js)])  # fmt: skip
        assert rc == (0 if row["success"] else 1)
        m = json.loads(js.read_text())
        assert m["campaign_row"]["matches"] is True, m["campaign_row"]
        assert m["final_tracking_error_m"] == row["final_z1_m"]
        assert len(m["collisions"]) == row["collisions"] and m["seed"] == row["seed"]
        assert m["min_surface_clearance_m"] == row["min_surface_clearance_m"]
        assert "the re-flown metrics equal the row's" in capsys.readouterr().out


def test_dask_scheduler_not_there_exit_2(tmp_path, capsys):
    from conftest import free_port

    sweep = _sweep(tmp_path)
    addr = f"tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    assert main(["campaign", str(sweep), "--dask", addr, "--dask-timeout", "2", "-o", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"companion: error: dask scheduler {addr}: cannot connect"), err
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("spec,msg", [("nofile.csv:3", "nofile.csv: file not found"), ("X", "expected ROWS:RUN"),
                                      ("ROWS:99", "no run 99")])  # fmt: skip
def test_from_campaign_bad_rowspec_exit_2(pool_campaign, capsys, spec, msg):
    spec = spec.replace("ROWS", str(pool_campaign[1]))
    assert main(["mission", "run", "--from-campaign", spec, "--in-process", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]
