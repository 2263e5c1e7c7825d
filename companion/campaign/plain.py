"""Missions as plain data (dicts, tuples, numbers, strings) for shipping to worker processes.

Pickling the dataclasses themselves is not an option: with the compiled fast path
(quadmodel/fastpath.py, mypyc) frozen dataclasses do not unpickle. Rebuilding through each
class's constructor works for compiled and interpreted classes alike.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

_TAG = "__dataclass__"
_PACKAGES = ("quadmodel.", "mavio.", "companion.", "sim_bridge.")  # the only classes from_plain builds


def to_plain(x: Any) -> Any:
    """A dataclass tree as nested plain values (its init fields only)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        cls = type(x)
        fields = {f.name: to_plain(getattr(x, f.name)) for f in dataclasses.fields(x) if f.init}
        return {_TAG: f"{cls.__module__}:{cls.__qualname__}", "fields": fields}
    if isinstance(x, tuple):
        return tuple(to_plain(v) for v in x)
    if isinstance(x, list):
        return [to_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: to_plain(v) for k, v in x.items()}
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    raise TypeError(f"cannot make {type(x).__name__} plain")


def from_plain(x: Any) -> Any:
    """The inverse of to_plain."""
    if isinstance(x, dict) and _TAG in x:
        mod, _, qual = x[_TAG].partition(":")
        if not mod.startswith(_PACKAGES):
            raise ValueError(f"refusing to build {x[_TAG]}: not a class of this package")
        obj: Any = importlib.import_module(mod)
        for part in qual.split("."):
            obj = getattr(obj, part)
        return obj(**{k: from_plain(v) for k, v in x["fields"].items()})
    if isinstance(x, tuple):
        return tuple(from_plain(v) for v in x)
    if isinstance(x, list):
        return [from_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: from_plain(v) for k, v in x.items()}
    return x
