"""The math modules executed over numpy arrays of scenarios (issue #6's batch simulator).

Each module below is loaded a second time from its own `.py` source, interpreted, with
its imports of the others re-pointed at their array copies and the branch-free
primitives of quadmodel/xmath.py replaced by numpy's. A value that is one float per
scenario is then an array of shape (N,); configuration stays plain floats. The sources
stay the single statement of every equation: the compiled modules run them on floats,
these copies on arrays.

Transcendental functions whose numpy versions differ from the C library in the last bit
(tanh, atan2, asin, tan, hypot, exp) are applied element by element with `math`'s own,
so that a batch gives the bits of N single runs; sqrt (IEEE), sin and cos agree.
"""

from __future__ import annotations

import math
import sys
from types import ModuleType, SimpleNamespace

import numpy as np

from quadmodel import fastpath

# dependency order: a module's imports come before it
MODULES = (
    "quadmodel.state",
    "quadmodel.frames",
    "quadmodel.world",
    "companion.control.allocation",
    "companion.control.apf",
    "companion.control.reference",
    "companion.control.position",
    "companion.control.ftc",
    "companion.estimation.wrench_model",
    "companion.estimation.wrench",
    "companion.estimation.fault_monitor",
    "companion.control.controller",
    "quadmodel.target",
    "mavio.wire",
    "quadmodel.faults",
    "quadmodel.dynamics",
    "quadmodel.sensors",
    "companion.modes.record",
    "companion.mission.runner",
)


def _libm1(f):
    def g(x):
        if isinstance(x, np.ndarray) and x.ndim:
            return np.fromiter(map(f, x.tolist()), np.float64, x.size)
        return f(x)

    return g


def _libm2(f):
    def g(x, y):
        if (isinstance(x, np.ndarray) and x.ndim) or (isinstance(y, np.ndarray) and y.ndim):
            a, b = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
            return np.fromiter(map(f, a.tolist(), b.tolist()), np.float64, a.size)
        return f(x, y)

    return g


def _clamp(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


def _count(c):
    return np.asarray(c, dtype=np.int64)


_nonzero = np.count_nonzero  # ~15× quicker than np.any / np.all's Python-level wrappers


def _anyof(c) -> bool:
    return _nonzero(c) > 0


def _allof(c) -> bool:
    return _nonzero(np.logical_not(c)) == 0


def _f32(values) -> list:
    """wire.f32 over arrays: the same round-to-nearest float32 as array('f')."""
    return [np.asarray(v, np.float32).astype(np.float64) for v in values]


ARRAY_MATH = SimpleNamespace(**{k: getattr(math, k) for k in dir(math) if not k.startswith("_")})
ARRAY_MATH.sqrt = np.sqrt
ARRAY_MATH.sin = np.sin
ARRAY_MATH.cos = np.cos
ARRAY_MATH.isfinite = np.isfinite
for _name in ("tanh", "asin", "tan", "exp"):
    setattr(ARRAY_MATH, _name, _libm1(getattr(math, _name)))
for _name in ("atan2", "hypot"):
    setattr(ARRAY_MATH, _name, _libm2(getattr(math, _name)))

XMATH = {
    "where": np.where,
    "wherei": np.where,
    "fmin": np.minimum,
    "fmax": np.maximum,
    "clamp": _clamp,
    "both": np.logical_and,
    "either": np.logical_or,
    "negate": np.logical_not,
    "count": _count,
    "anyof": _anyof,
    "allof": _allof,
}

_CACHE: dict[str, ModuleType] = {}


def modules() -> SimpleNamespace:
    """The array copies, by last name: .controller, .dynamics, .wire, …"""
    if not _CACHE:
        import importlib

        for name in MODULES:
            orig = importlib.import_module(name)
            private = name + "__array"
            mod = _load(name, private)
            _CACHE[name] = mod
            for k, v in list(vars(mod).items()):
                if k in XMATH and v is getattr(sys.modules["quadmodel.xmath"], k, None):
                    setattr(mod, k, XMATH[k])
                elif v is math:
                    setattr(mod, k, ARRAY_MATH)
                else:
                    _relink(mod, k, v)
            if name == "mavio.wire":
                mod.f32 = _f32
            del orig
    return SimpleNamespace(**{n.rsplit(".", 1)[1]: m for n, m in _CACHE.items()})


def _relink(mod: ModuleType, k: str, v) -> None:
    """Point a global that came from another copied module at that module's copy."""
    for name, copy in _CACHE.items():
        orig = sys.modules[name]
        if copy is mod:
            continue
        if v is orig:
            setattr(mod, k, copy)
            return
        if getattr(orig, k, _MISSING) is v and hasattr(copy, k):
            setattr(mod, k, getattr(copy, k))
            return


_MISSING = object()


def _load(name: str, private: str) -> ModuleType:
    import importlib.util

    if private in sys.modules:
        return sys.modules[private]
    path = fastpath.ROOT / (name.replace(".", "/") + ".py")
    spec = importlib.util.spec_from_file_location(private, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"no source for {name}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[private] = mod  # dataclasses look their module up while the class is built
    spec.loader.exec_module(mod)
    return mod
