"""Mission/config errors through the CLI (schema contract): every problem is exit
code 2 and exactly one stderr line 'companion: error: FILE: KEY: reason', no traceback."""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "configs" / "missions"
VEHICLE = ROOT / "configs" / "vehicles" / "paper-quad.toml"
GAINS = ROOT / "configs" / "gains" / "paper-ideal.toml"

PAPER_TEXT = (MISSIONS / "paper.toml").read_text()
INCLUDE_LINE = 'include = ["../vehicles/paper-quad.toml", "../gains/paper-ideal.toml"]'
assert INCLUDE_LINE in PAPER_TEXT
BASE = PAPER_TEXT.replace(INCLUDE_LINE, f'include = ["{VEHICLE}", "{GAINS}"]')

OBST1 = "x = -1.0\ny = 2.0\nheight = 12.0\nr_p = 2.0\nr_c = 1.0"
FAULT1 = "end_s = 20.0\nrho = [0.7, 0.5, 0.8, 0.5]"
FAULT2 = "end_s = 35.0\nrho = [0.7, 0.5, 0.8, 0.5]"
AMPL = "amplitude = [0.05, 0.05, 0.05, 0.05]"
HLIM = "height_limits = [ { obstacle = 3, max_m = 11.0 } ]"
for _s in (OBST1, FAULT1, FAULT2, AMPL, HLIM):
    assert BASE.count(_s) == 1, _s


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=60
    )


def sub(old: str, new: str):
    return lambda text: text.replace(old, new, 1)


def add(extra: str):
    return lambda text: text + "\n" + extra + "\n"


# (id, edit of the paper mission, key named, reason fragment); key None: no key applies
CASES = [
    ("unknown-section", add("[wind]\nspeed = 3.0"), "wind", "unknown section"),
    ("unknown-vehicle-key", add("[vehicle]\nmass = 0.55"), "vehicle.mass", "unknown key"),
    ("m-wrong-type", add('[vehicle]\nm = "heavy"'), "vehicle.m", "must be a number"),
    ("m-zero", add("[vehicle]\nm = 0.0"), "vehicle.m", "must be > 0"),
    ("m-negative", add("[vehicle]\nm = -0.55"), "vehicle.m", "must be > 0"),
    (
        "rc-not-below-rp",
        sub(OBST1, OBST1.replace("r_c = 1.0", "r_c = 2.0")),
        "obstacles[0].r_c",
        "must be less than safety radius r_p",
    ),
    (
        "rc-above-rp",
        sub(OBST1, OBST1.replace("r_c = 1.0", "r_c = 2.5")),
        "obstacles[0].r_c",
        "must be less than safety radius r_p",
    ),
    ("rho-above-1", sub(FAULT2, "end_s = 35.0\nrho = [0.7, 1.5, 0.8, 0.5]"), "faults[1].rho", "must be ≤ 1"),
    ("rho-negative", sub(FAULT1, "end_s = 20.0\nrho = [0.7, 0.5, -0.1, 0.5]"), "faults[0].rho", "must be ≥ 0"),
    ("k3-negative", add("[ftc]\nk3 = [40.0, -60.0, 60.0, 8.0]"), "ftc.k3", "must be > 0"),
    ("apf-faster-than-ftc", add("[rates]\napf_hz = 500.0"), "rates.apf_hz", "must not exceed rates.ftc_hz"),
    (
        "fault-ends-before-start",
        sub(FAULT1, "end_s = 4.0\nrho = [0.7, 0.5, 0.8, 0.5]"),
        "faults[0].end_s",
        "must be after start_s",
    ),
    ("bad-toml", add("[vehicle\nm = 0.55"), None, "not valid TOML"),
    ("duplicate-key-toml", add("[vehicle]\nm = 0.5\nm = 0.6"), None, "not valid TOML"),
    (
        "disturbance-amplitude-length",
        sub(AMPL, "amplitude = [0.05, 0.05, 0.05]"),
        "disturbances[0].amplitude",
        "needs 4 values, got 3",
    ),
    ("sat-unknown", add('[ftc]\nsat = "sign"'), "ftc.sat", "must be one of tanh, sgn"),
    (
        "height-limit-unknown-obstacle",
        sub(HLIM, HLIM.replace("obstacle = 3", "obstacle = 4")),
        "criteria.height_limits[0].obstacle",
        "no obstacle 4",
    ),
    ("f-max-string", add('[vehicle]\nf_max = "inf"'), "vehicle.f_max", "must be a number"),
    ("missing-duration", sub("duration_s = 40.0", "# no duration"), "mission.duration_s", "missing"),
    (
        "physics-slower-than-ftc",
        sub("physics_rate_hz = 1000.0", "physics_rate_hz = 100.0"),
        "mission.physics_rate_hz",
        "must be at least rates.ftc_hz",
    ),
]


def assert_config_error(r: subprocess.CompletedProcess, shown: str, key: str | None, reason: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert line.startswith("companion: error: "), line
    assert shown in line, line
    if key is not None:
        assert f"{shown}: {key}: " in line, line
    assert reason in line, line
    assert r.stdout == ""


@pytest.fixture(scope="module")
def validate_results(tmp_path_factory):
    """Every table case, written to its own file and validated; the CLI runs in parallel
    (a process start costs ~0.25 s, the table is the bulk of this suite's time)."""
    root = tmp_path_factory.mktemp("cases")
    paths = {}
    for name, edit, _key, _reason in CASES:
        paths[name] = root / f"{name}.toml"
        paths[name].write_text(edit(BASE))
    with ThreadPoolExecutor(max_workers=4) as pool:
        runs = dict(zip(paths, pool.map(lambda n: cli("mission", "validate", str(paths[n])), paths)))
    return {n: (paths[n], runs[n]) for n in paths}


@pytest.mark.parametrize("name,key,reason", [(c[0], c[2], c[3]) for c in CASES], ids=[c[0] for c in CASES])
def test_invalid_mission_validate(validate_results, name, key, reason):
    path, r = validate_results[name]
    assert_config_error(r, str(path), key, reason)


@pytest.mark.parametrize(
    "edit,key,reason",
    [c[1:] for c in CASES if c[0] in ("m-zero", "rc-not-below-rp", "bad-toml")],
    ids=["m-zero", "rc-not-below-rp", "bad-toml"],
)
def test_invalid_mission_run(tmp_path, edit, key, reason):
    path = tmp_path / "mission.toml"
    path.write_text(edit(BASE))
    assert_config_error(cli("mission", "run", "--quiet", str(path)), str(path), key, reason)


def test_missing_mission_file(tmp_path):
    path = tmp_path / "nope.toml"
    assert_config_error(cli("mission", "validate", str(path)), str(path), None, "file not found")
    assert_config_error(cli("mission", "run", str(path)), str(path), None, "file not found")


def test_missing_include_file(tmp_path):
    missing = tmp_path / "vehicles" / "gone.toml"
    path = tmp_path / "mission.toml"
    path.write_text(BASE.replace(f'include = ["{VEHICLE}", "{GAINS}"]', f'include = ["{missing}", "{GAINS}"]'))
    r = cli("mission", "validate", str(path))
    # names the including file, the key and the missing file
    assert_config_error(r, str(path), "mission.include", "file not found")
    assert str(missing) in r.stderr


def test_relative_include_is_shown_relative_to_the_mission(tmp_path):
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "mission.toml"
    path.write_text(BASE.replace(f'include = ["{VEHICLE}", "{GAINS}"]', 'include = ["../absent.toml"]'))
    r = cli("mission", "validate", str(path))
    assert_config_error(r, str(path), "mission.include", "file not found")
    assert str(tmp_path / "sub" / ".." / "absent.toml") in r.stderr


def test_error_in_included_file_names_that_file(tmp_path):
    veh = tmp_path / "veh.toml"
    veh.write_text(VEHICLE.read_text().replace("m = 0.55", "m = -1.0"))
    path = tmp_path / "mission.toml"
    path.write_text(BASE.replace(f'include = ["{VEHICLE}", "{GAINS}"]', f'include = ["{veh}", "{GAINS}"]'))
    r = cli("mission", "validate", str(path))
    assert_config_error(r, str(veh), "vehicle.m", "must be > 0")
    assert str(path) not in r.stderr


def test_cross_check_error_in_included_rows_names_that_file(tmp_path):
    """obstacles defined in an included file with r_c ≥ r_p: the error must name the included
    file, like a per-field error in the same rows does (see test above)."""
    obs = tmp_path / "obstacles.toml"
    obs.write_text("[[obstacles]]\nx = 0.0\ny = 5.0\nheight = 12.0\nr_p = 2.0\nr_c = 3.0\n")
    path = tmp_path / "mission.toml"
    path.write_text(f'[mission]\nduration_s = 5.0\ninclude = ["{obs}"]\n')
    r = cli("mission", "validate", str(path))
    assert_config_error(r, str(obs), "obstacles[0].r_c", "must be less than safety radius r_p")


def test_rotor_table_must_have_four_rows(tmp_path):
    """SCHEMA says vehicle.rotors is a list of 4; a 3-rotor table must be a config error, not a crash."""
    rows = "".join(
        f'[[vehicle.rotors]]\nx_frd = {x}\ny_frd = {y}\nspin = "{s}"\n'
        for x, y, s in ((0.0778, 0.0778, "ccw"), (-0.0778, -0.0778, "ccw"), (0.0778, -0.0778, "cw"))
    )
    path = tmp_path / "mission.toml"
    path.write_text(f"[mission]\nduration_s = 1.0\n{rows}")
    assert_config_error(cli("mission", "validate", str(path)), str(path), "vehicle.rotors", "4")


@pytest.mark.parametrize("name", ["paper.toml", "paper-realistic.toml"])
def test_shipped_missions_validate(name):
    path = MISSIONS / name
    r = cli("mission", "validate", str(path))
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert r.stdout.startswith(f"{path}: ok")
    assert "3 obstacles" in r.stdout and "2 fault windows" in r.stdout


def test_base_of_the_table_is_valid(tmp_path):
    """The unedited copy the cases start from validates: each case fails for its own edit only."""
    path = tmp_path / "mission.toml"
    path.write_text(BASE)
    r = cli("mission", "validate", str(path))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    ("patch", "key", "reason"),
    [
        ("f_max = 1.0\nm = 0.55", "vehicle.f_max", "cannot lift"),
        (
            "f_max = 4.0\n[reference]\nthrust_frac = 0.05\nlift_floor_frac = 0.5",
            "reference.thrust_frac",
            "below the lift floor",
        ),
    ],
)
def test_infeasible_vehicle_limits_are_refused(tmp_path, patch, key, reason):
    path = tmp_path / "mission.toml"
    path.write_text(BASE + f"\n[vehicle]\n{patch}\n")
    assert_config_error(cli("mission", "validate", str(path)), str(path), key, reason)
