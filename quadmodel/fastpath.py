"""The compiled fast path: the pure math modules compiled by mypyc from their own source.

There is one source of truth for every equation — the `.py` files. `make build` compiles
the modules in FAST_MODULES to C extensions beside them; Python then imports the extension
in place of the `.py`. The compiled code runs the same float operations in the same
order, so trajectories are bit-for-bit those of the interpreted modules
(tests/project/test_fastpath.py checks it).

A stale extension would silently run old code after an edit, so the build records the
hash of every source it compiled; at import time `activate()` compares them and, on any
difference (or with APF_PURE=1 in the environment), makes Python import the `.py` files
instead, with one warning on stderr when the cause is staleness.
"""

from __future__ import annotations

import copyreg
import dataclasses
import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAMP = ROOT / "quadmodel" / "_fastpath_stamp.json"
# where activate() reads the build's record (tests point it at a doctored copy)
STAMP_ENV = "APF_FASTPATH_STAMP"

# Hot per profile of a mission run: physics, the control cascade, the estimator, wire; over
# UDP lockstep also sim-bridge's message builders (px4_api) and the state adapter; with an autopilot
# in the loop the live estimator, fed every telemetry message (22.6 → 7.2 µs a message).
FAST_MODULES = (
    "quadmodel/dynamics.py",
    "quadmodel/faults.py",
    "sim_bridge/engine.py",
    "quadmodel/world.py",
    "quadmodel/sensors.py",
    "sim_bridge/px4_api.py",
    "sim_bridge/hil_sensors.py",
    "quadmodel/xmath.py",
    "quadmodel/params.py",
    "quadmodel/vehicle.py",
    "quadmodel/state.py",
    "quadmodel/frames.py",
    "companion/control/allocation.py",
    "companion/control/ftc.py",
    "companion/control/apf.py",
    "companion/control/reference.py",
    "companion/control/position.py",
    "quadmodel/target.py",
    "companion/control/controller.py",
    "companion/estimation/wrench_model.py",
    "companion/estimation/wrench.py",
    "companion/estimation/fault_monitor.py",
    "mavio/wire.py",
    "mavio/framing.py",
    "mavio/adapter.py",
    "companion/autopilot/live_estimate.py",
    "quadmodel/mission.py",
    "companion/modes/record.py",
    "companion/mission/runner.py",
)


def module_name(rel: str) -> str:
    return rel[: -len(".py")].replace("/", ".")


def _digest(rel: str, root: Path = ROOT) -> str:
    return hashlib.sha256((root / rel).read_bytes()).hexdigest()


def _extension_paths(rel: str, root: Path = ROOT) -> list[Path]:
    p = root / rel
    return [p.with_name(p.stem + suffix) for suffix in importlib.machinery.EXTENSION_SUFFIXES]


def status(root: Path = ROOT, modules: tuple[str, ...] = FAST_MODULES) -> dict:
    """What is compiled and whether it matches the sources now."""
    built = {}
    stamp = root / STAMP.relative_to(ROOT)
    if root == ROOT and os.environ.get(STAMP_ENV):
        stamp = Path(os.environ[STAMP_ENV])
    if stamp.is_file():
        try:
            built = json.loads(stamp.read_text()).get("sources", {})
        except (OSError, ValueError):
            built = {}
    present = [rel for rel in modules if any(x.is_file() for x in _extension_paths(rel, root))]
    stale = [rel for rel in present if built.get(rel) != _digest(rel, root)]
    return {"compiled": present, "stale": stale, "complete": len(present) == len(modules)}


class _SourceFirst(importlib.abc.MetaPathFinder):
    """Imports the `.py` source of the fast modules even where an extension sits beside it."""

    def __init__(self, names: set[str]) -> None:
        self.names = names

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in self.names:
            return None
        src = ROOT / (fullname.replace(".", "/") + ".py")
        return importlib.util.spec_from_file_location(fullname, src)


def _rebuild(cls: type, kwargs: dict):
    return cls(**kwargs)


def _reduce_dataclass(obj):
    return _rebuild, (type(obj), {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init})


def register_pickling(module) -> None:
    """mypyc's frozen dataclasses unpickle by assigning their fields, which the frozen
    class refuses: pickle them through their constructor instead (copyreg)."""
    for v in vars(module).values():
        if isinstance(v, type) and v.__module__ == module.__name__ and dataclasses.is_dataclass(v):
            if v.__dataclass_params__.frozen:  # type: ignore[attr-defined]
                copyreg.pickle(v, _reduce_dataclass)


class _RegisteringLoader(importlib.abc.Loader):
    def __init__(self, inner, finder: _CompiledPickling) -> None:
        self.inner = inner
        self.finder = finder

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module) -> None:
        self.inner.exec_module(module)
        # mypyc initializes the modules one imports inside its shared library, past the
        # import system: register every fast module loaded so far
        for name in self.finder.names - self.finder.done:
            mod = sys.modules.get(name)
            if mod is not None:
                register_pickling(mod)
                self.finder.done.add(name)


class _CompiledPickling(importlib.abc.MetaPathFinder):
    """Finds the compiled fast modules as usual and fixes their pickling once loaded."""

    def __init__(self, names: set[str]) -> None:
        self.names = names
        self.done: set[str] = set()

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in self.names:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return None
        spec.loader = _RegisteringLoader(spec.loader, self)
        return spec


_active: str | None = None


def activate() -> str:
    """Called when `companion` or `sim_bridge` is first imported: decide compiled or
    interpreted for this process. Returns "compiled", "interpreted" or "interpreted (stale)"."""
    global _active
    if _active is not None:
        return _active
    names = {module_name(rel) for rel in FAST_MODULES}
    present = [rel for rel in FAST_MODULES if any(x.is_file() for x in _extension_paths(rel))]
    if not present:
        _active = "interpreted"
        return _active
    pure = os.environ.get("APF_PURE", "") not in ("", "0")
    if not pure:
        st = status()
        if st["stale"] or not st["complete"]:
            pure = True
            _active = "interpreted (stale)"
            print(
                "companion: the compiled fast path is out of date with the sources "
                f"({', '.join(st['stale']) or 'incomplete build'}); running the interpreted modules. "
                "Rebuild with `make build`.",
                file=sys.stderr,
            )
    if not pure and not _load_group_lib():
        pure = True
        _active = "interpreted (stale)"
        print("companion: the compiled fast path's shared library is missing; running the interpreted "
              "modules. Rebuild with `make build`.", file=sys.stderr)  # fmt: skip
    if pure:
        sys.meta_path.insert(0, _SourceFirst(names))
        _active = _active or "interpreted"
    else:
        sys.meta_path.insert(0, _CompiledPickling(names))
        _active = "compiled"
    return _active


def _load_group_lib() -> bool:
    """mypyc puts the compiled code in one top-level shared library beside the sources'
    root, which is not on sys.path when the console scripts run elsewhere: load it by path."""
    try:
        lib = json.loads(STAMP.read_text()).get("group_lib")
    except (OSError, ValueError):
        return False
    if not lib or not (ROOT / lib).is_file():
        return False
    name = lib.split(".", 1)[0]
    if name in sys.modules:
        return True
    spec = importlib.util.spec_from_file_location(name, ROOT / lib)
    if spec is None or spec.loader is None:
        return False
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return True


def clean() -> None:
    for rel in FAST_MODULES:
        for x in _extension_paths(rel):
            x.unlink(missing_ok=True)
    for x in list(ROOT.glob("*__mypyc*")) + list((ROOT / "quadmodel").glob("*__mypyc*")):
        x.unlink(missing_ok=True)
    STAMP.unlink(missing_ok=True)


def build(quiet: bool = False, if_stale: bool = False) -> int:
    """Compile FAST_MODULES with mypyc in place. Returns the mypyc exit code (0 = built)."""
    if if_stale:
        st = status()
        if st["complete"] and not st["stale"]:
            return 0
    mypyc = shutil.which("mypyc", path=str(Path(sys.executable).parent)) or shutil.which("mypyc")
    if mypyc is None:
        print("fastpath: mypyc not found (pip install mypy); the interpreted modules will be used", file=sys.stderr)
        return 1
    clean()
    env = dict(os.environ, MYPYC_OPT_LEVEL=os.environ.get("MYPYC_OPT_LEVEL", "3"))
    out = None if not quiet else subprocess.DEVNULL
    if not quiet:
        print(f"fastpath: compiling {len(FAST_MODULES)} modules with mypyc (about a minute)", file=sys.stderr)
    rc = subprocess.call([mypyc, *FAST_MODULES], cwd=ROOT, env=env, stdout=out)
    if rc != 0:
        clean()
        print("fastpath: mypyc failed; the interpreted modules will be used", file=sys.stderr)
        return rc
    libs = sorted(p.name for p in ROOT.glob("*__mypyc*") if p.suffix == ".so" or ".so" in p.name)
    STAMP.write_text(json.dumps({"sources": {rel: _digest(rel) for rel in FAST_MODULES},
                                 "group_lib": libs[0] if libs else None}, indent=1) + "\n")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="quadmodel.fastpath", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("action", choices=("build", "clean", "status"))
    ap.add_argument("--quiet", action="store_true", help="no compiler output")
    ap.add_argument("--if-stale", action="store_true", help="build only when missing or out of date")
    a = ap.parse_args(argv)
    if a.action == "build":
        return build(a.quiet, a.if_stale)
    if a.action == "clean":
        clean()
        return 0
    st = status()
    print(json.dumps({**st, "this process": activate()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
