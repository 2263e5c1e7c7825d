"""The compiled fast path (quadmodel/fastpath.py): built by `make build`, the same
trajectories as the interpreted sources bit for bit, and never a stale extension."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.mission.runner import run_mission
from quadmodel import fastpath
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"

_FLY = """
import json, sys
from dataclasses import replace
from quadmodel import fastpath
from companion.mission.runner import run_mission
from quadmodel.schema import load_mission
ms = replace(load_mission(sys.argv[1]), duration_s=8.0)
r = run_mission(ms)
cols = [c for c in ("p", "v", "euler", "rho_hat", "rho_w", "f_cmd") ]
print(json.dumps({"mode": fastpath.activate(), "log": {c: r.log[c].tolist() for c in cols}}))
"""


def test_make_build_compiled_every_fast_module():
    st = fastpath.status()
    assert st["complete"], f"not compiled: {sorted(set(fastpath.FAST_MODULES) - set(st['compiled']))} (run make build)"
    assert not st["stale"]
    assert fastpath.activate() == "compiled"
    for rel in fastpath.FAST_MODULES:
        mod = importlib.import_module(fastpath.module_name(rel))
        assert not mod.__file__.endswith(".py"), f"{rel} imported from its source"


def test_compiled_and_interpreted_fly_the_same_mission_bit_for_bit():
    """8 s of the paper mission (take-off, the fault at 5 s, the disturbance) in a child
    process with APF_PURE=1 against this (compiled) process."""
    env = dict(os.environ, APF_PURE="1")
    out = subprocess.run([sys.executable, "-c", _FLY, str(PAPER)], env=env, capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    pure = json.loads(out.stdout)
    assert pure["mode"] == "interpreted"
    r = run_mission(replace(load_mission(PAPER), duration_s=8.0))
    for col, values in pure["log"].items():
        a, b = np.asarray(values), r.log[col]
        assert a.shape == b.shape
        assert np.array_equal(a, b), f"{col}: max |Δ| {np.abs(a - b).max():.3g}"
    assert r.log["p"][-1][2] > 5.0  # it flew


_ESTIMATE = """
import json, sys
from pymavlink import mavutil
from quadmodel import fastpath
from quadmodel.schema import load_mission
from companion.autopilot.live_estimate import LiveEstimator
est = LiveEstimator(load_mission(sys.argv[1]).vehicle)
log = mavutil.mavlink_connection(sys.argv[2])
out = []
while (m := log.recv_match()) is not None:
    if m.get_srcSystem() == 5:
        est.feed(m)
        if m.get_type() == "SERVO_OUTPUT_RAW":
            out.append(list(est.estimate()[0]))
print(json.dumps({"mode": fastpath.activate(), "rho": out, "events": [(e.t, e.motor, e.text) for e in est.events]}))
"""


def test_the_live_estimator_compiled_and_interpreted_read_a_real_px4_flight_bit_for_bit():
    """The online estimator (compiled since it reads every telemetry message of an autopilot
    in the loop) on a real PX4 SITL session with a motor-3 fault, in both modes."""
    args = [str(ROOT / "configs" / "missions" / "paper-px4.toml"),
            str(ROOT / "tests" / "data" / "logs" / "px4_sitl_offboard_session_motor3.tlog")]  # fmt: skip
    runs = {}
    for pure in ("1", "0"):
        env = dict(os.environ, APF_PURE=pure)
        out = subprocess.run([sys.executable, "-c", _ESTIMATE, *args], env=env, capture_output=True, text=True,
                             timeout=120, check=True)  # fmt: skip
        runs[pure] = json.loads(out.stdout)
    assert runs["1"]["mode"] == "interpreted" and runs["0"]["mode"] == "compiled"
    assert len(runs["1"]["rho"]) > 5000
    assert runs["1"]["rho"] == runs["0"]["rho"] and runs["1"]["events"] == runs["0"]["events"]
    assert runs["0"]["events"] and abs(runs["0"]["rho"][-1][2] - 0.6) < 0.05  # it found motor 3


_SENSORS = """
import json, sys
from quadmodel import fastpath
from quadmodel.schema import load_mission
from sim_bridge.engine import SimEngine
from sim_bridge.hil_sensors import HilSensors
from sim_bridge import px4_api
ms = load_mission(sys.argv[1])
eng = SimEngine.for_rate(ms, 250.0)
hs = HilSensors.for_mission(ms, eng.interval_us * 1e-6)
out, v_prev = [], (0.0, 0.0, 0.0)
for k in range(2500):  # 10 s: take-off, the climb, the fault at 5 s
    tr = eng.truth()
    acc = px4_api.acceleration(tr.v, v_prev, 0.004) if k else (0.0, 0.0, 0.0)
    v_prev = tr.v
    out.append([list(hs.hil_sensor_args(eng.time_usec, tr, acc, 9.81))])
    if k % 25 == 0:
        out[-1].append(list(hs.hil_gps_args(eng.time_usec, tr)))
    eng.step([2.2 if k > 50 else 0.0] * 4)
print(json.dumps({"mode": fastpath.activate(), "out": out}))
"""


def test_px4s_noisy_sensors_compiled_and_interpreted_are_the_same_bit_for_bit():
    """HIL_SENSOR and HIL_GPS with their seeded noise, bias and quantisation (compiled: PX4
    reads one per interval), 10 s of a flight in both modes."""
    runs = {}
    for pure in ("1", "0"):
        env = dict(os.environ, APF_PURE=pure)
        out = subprocess.run([sys.executable, "-c", _SENSORS, str(ROOT / "configs" / "missions" / "paper-px4.toml")],
                             env=env, capture_output=True, text=True, timeout=120, check=True)  # fmt: skip
        runs[pure] = json.loads(out.stdout)
    assert runs["1"]["mode"] == "interpreted" and runs["0"]["mode"] == "compiled"
    assert len(runs["1"]["out"]) == 2500 and runs["1"]["out"] == runs["0"]["out"]
    assert runs["0"]["out"][-1][0][3] != runs["0"]["out"][-2][0][3]  # noisy: no two samples alike

def _fake_tree(tmp_path: Path) -> tuple[Path, tuple[str, ...]]:
    mods = ("pkg/a.py", "pkg/b.py")
    for rel in mods:
        src = tmp_path / rel
        src.parent.mkdir(parents=True, exist_ok=True)
        src.write_text(f"X = {rel!r}\n")
        ext = fastpath._extension_paths(rel, tmp_path)[0]
        ext.write_bytes(b"\x7fELF not really")
    stamp = tmp_path / fastpath.STAMP.relative_to(fastpath.ROOT)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps({"sources": {m: hashlib.sha256((tmp_path / m).read_bytes()).hexdigest()
                                             for m in mods}}))  # fmt: skip
    return tmp_path, mods


def test_status_finds_an_edited_source_stale(tmp_path):
    root, mods = _fake_tree(tmp_path)
    assert fastpath.status(root, mods) == {"compiled": list(mods), "stale": [], "complete": True}
    (root / "pkg/b.py").write_text("X = 'edited'\n")
    assert fastpath.status(root, mods)["stale"] == ["pkg/b.py"]


def test_status_finds_a_missing_extension_incomplete(tmp_path):
    root, mods = _fake_tree(tmp_path)
    fastpath._extension_paths("pkg/a.py", root)[0].unlink()
    st = fastpath.status(root, mods)
    assert st["compiled"] == ["pkg/b.py"] and not st["complete"]


def test_a_process_with_a_stale_build_runs_the_sources_and_says_so(tmp_path):
    """A stamp that does not match the sources (as after an edit) makes a new process
    import the `.py` files, with one warning."""
    data = json.loads(fastpath.STAMP.read_text())
    data["sources"]["companion/control/ftc.py"] = "0" * 64
    doctored = tmp_path / "stamp.json"
    doctored.write_text(json.dumps(data))
    code = "import companion.control.ftc as m, quadmodel.fastpath as f; print(f.activate(), m.__file__.endswith('.py'))"
    env = dict(os.environ, **{fastpath.STAMP_ENV: str(doctored)})
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True, env=env)
    assert out.stdout.split() == ["interpreted", "(stale)", "True"]
    assert "out of date" in out.stderr and "companion/control/ftc.py" in out.stderr


def test_the_compiled_modules_load_from_any_working_directory(tmp_path):
    """The console scripts run from wherever the user is, where the repository root is not
    on sys.path: mypyc's shared library must still be found."""
    code = "import quadmodel.fastpath as f, quadmodel.dynamics as m; print(f.activate(), m.__file__.endswith('.py'))"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60,
                         check=True)  # fmt: skip
    assert out.stdout.split() == ["compiled", "False"], out.stderr


def test_compiled_missions_pickle_through_their_constructors(tmp_path):
    """mypyc's frozen dataclasses cannot unpickle by assigning fields; the fast path registers
    constructor-based pickling, so process pools can ship missions (fresh process, compiled)."""
    code = (
        "import pickle, sys\n"
        "from quadmodel import fastpath\n"
        "from quadmodel.schema import load_mission\n"
        "ms = load_mission(sys.argv[1])\n"
        "print(fastpath.activate(), pickle.loads(pickle.dumps(ms)) == ms)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "configs" / "missions" / "paper-realistic.toml")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.stdout.split() == ["compiled", "True"], out.stderr


def test_no_interpreted_constructor_runs_in_a_compiled_tick():
    """mypyc compiles a dataclass's methods but not the `__init__` that @dataclass writes
    (exec'd Python: 1.7 µs a frozen VehicleState against 0.16 µs native), so the classes
    built every tick define their own. A new per-tick class without one fails here,
    named: nothing but compiled code runs in 2 s of a compiled mission."""
    ms = replace(load_mission(PAPER), duration_s=2.0)
    ran: dict[str, int] = {}

    def seen(frame, event, arg):
        if event == "call" and frame.f_code.co_name == "__init__" and frame.f_code.co_filename == "<string>":
            name = type(frame.f_locals.get("self")).__name__
            ran[name] = ran.get(name, 0) + 1

    run_mission(ms)  # the set-up's one-off objects (mission, controller) are built here, not timed below
    sys.setprofile(seen)
    try:
        r = run_mission(ms)
    finally:
        sys.setprofile(None)
    ticks = len(r.log.data)
    per_tick = {k: n for k, n in ran.items() if n >= ticks // 2}
    assert not per_tick, f"interpreted dataclass __init__ per tick: {per_tick} (give the class its own __init__)"


def test_the_hand_written_constructors_take_the_dataclass_fields():
    """Each dataclass of the fast path with its own `__init__` takes exactly its fields, in
    order, with the same defaults (so `replace`, pickling and a reader of the fields see one
    class), read from the sources."""
    import ast

    checked = 0
    for rel in fastpath.FAST_MODULES:
        for node in ast.walk(ast.parse((ROOT / rel).read_text())):
            if not isinstance(node, ast.ClassDef) or not any("dataclass" in ast.unparse(d)
                                                             for d in node.decorator_list):
                continue
            init = next((b for b in node.body if isinstance(b, ast.FunctionDef) and b.name == "__init__"), None)
            if init is None:
                continue
            fields = [(b.target.id, ast.unparse(b.value) if b.value else None) for b in node.body
                      if isinstance(b, ast.AnnAssign) and isinstance(b.target, ast.Name)]  # fmt: skip
            args = init.args.args[1:]
            defaults = [None] * (len(args) - len(init.args.defaults)) + [ast.unparse(d) for d in init.args.defaults]
            assert [(a.arg, d) for a, d in zip(args, defaults)] == fields, f"{rel}: {node.name}"
            checked += 1
    assert checked >= 13
