"""The layers (issue 15): every package of the tree sits in one layer, imports only its own
package and the layers below, and no modules import each other in a circle. The graph is
read from the sources (an AST walk over every import statement, those inside functions
included), so a lazy import cannot hide an edge."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOP = ("quadmodel", "mavio", "companion", "sim_bridge")

# bottom to top; packages on one line are peers and may not import each other
LAYERS: tuple[tuple[str, ...], ...] = (
    ("quadmodel",),  # the shared model: frames, vehicle, state, world, faults, plant, parameters, mission
    ("companion.estimation",),  # the estimators and the fault rule (pure)
    ("companion.control",),  # APF, reference, position loop, FTC, allocation, the cascade (pure)
    ("mavio",),  # MAVLink codec, wire conventions, links, tlog, signals, loop profiler
    ("sim_bridge", "companion.modes", "companion.logs"),  # the simulator; flight modes; log readers
    ("companion.mission",),  # missions flown in-process, batch and over UDP; metrics, plots
    ("companion.autopilot",),  # PX4 and ArduCopter in the loop
    ("companion.replay", "companion.campaign"),  # the tools
    ("companion.cli",),  # the command line
)
# the companion package's __init__ only decides compiled or interpreted math (it imports
# quadmodel and nothing else): it counts as part of the shared model
ROOTS = {"companion": (0, "quadmodel")}


def modules() -> dict[str, Path]:
    out = {}
    for top in TOP:
        for p in sorted((ROOT / top).rglob("*.py")):
            parts = p.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The tree's modules `name` imports (a `from package import module` counts as the module)."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                found.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod)
    return {m for m in found if m.split(".")[0] in TOP and m != name}


def rank(name: str) -> tuple[int, str]:
    if name in ROOTS:
        return ROOTS[name]
    best = None
    for i, layer in enumerate(LAYERS):
        for pkg in layer:
            if (name == pkg or name.startswith(pkg + ".")) and (best is None or len(pkg) > len(best[1])):
                best = (i, pkg)
    assert best is not None, f"{name} is in no layer: add its package to LAYERS"
    return best


@functools.cache
def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: {m for m in imports(name, path, known) if m in known} for name, path in known.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_module_is_in_a_layer():
    for name in modules():
        rank(name)


def test_no_package_imports_one_above_it_or_a_peer():
    wrong = []
    for name, deps in graph().items():
        (ra, pa) = rank(name)
        for d in sorted(deps):
            rb, pb = rank(d)
            if rb > ra or (rb == ra and pb != pa):
                wrong.append(f"{name} ({pa}, layer {ra}) imports {d} ({pb}, layer {rb})")
    assert not wrong, "\n".join(wrong)


def test_the_simulator_stands_on_the_shared_model_and_mavlink_only():
    below = {"quadmodel", "mavio", "sim_bridge"}
    for name, deps in graph().items():
        if name.startswith("sim_bridge"):
            assert {d.split(".")[0] for d in deps} <= below, (name, deps)


def test_no_import_circles():
    assert cycles(graph()) == []


def test_the_checks_can_fail(tmp_path):
    """The walk sees a lazy import inside a function and a relative one, and a circle is found."""
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from mavio.link import UdpEndpoint\n\nfrom . import apf\n")
    known = modules()
    assert imports("companion.control.m", src, known) == {"mavio.link", "companion.control.apf"}
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert rank("companion.control.apf") == (2, "companion.control")
    assert rank("mavio.link") > rank("companion.control.apf")
