"""Function lengths (issue 15): the functions split so that each fits on a screen stay that way.

A length is end_lineno - lineno + 1 of the def in the AST (decorators not counted, nested
functions inside it counted). The test prints the five longest functions of the code base
(`pytest -s` shows them) so a new long one is seen.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIMIT = 60

# (file, qualified name): the long functions issue 15 split; each must stay within LIMIT lines
SPLIT = (
    ("quadmodel/schema.py", "load_mission"),
    ("companion/cli.py", "build_parser"),
    ("companion/logs/tlog_reader.py", "_read_part"),
    ("companion/logs/dataflash_reader.py", "read_dataflash"),
    ("companion/mission/plots.py", "write_plots"),
    ("companion/campaign/sweep.py", "load_sweep"),
    ("mavio/link.py", "UdpEndpoint._ingest"),
    ("companion/mission/metrics.py", "compute_metrics"),
    ("companion/autopilot/ardupilot_mission.py", "fly_ardupilot"),
    ("companion/autopilot/mavsdk_flight.py", "MavsdkPx4Offboard.__init__"),
    ("companion/campaign/cli.py", "cmd_campaign"),
    ("companion/replay/session.py", "_replay_one"),
    ("companion/cli.py", "cmd_mission_run"),
    ("companion/cli.py", "cmd_mission_autopilot"),
)


def function_lengths(root: Path = ROOT) -> dict[tuple[str, str], int]:
    """(file relative to root, qualified name) → lines, for every def in the four packages."""
    out: dict[tuple[str, str], int] = {}
    for pkg in ("quadmodel", "mavio", "companion", "sim_bridge"):
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            _walk(ast.parse(path.read_text(encoding="utf-8"), rel), rel, "", out)
    return out


def _walk(node: ast.AST, rel: str, prefix: str, out: dict[tuple[str, str], int]) -> None:
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f"{prefix}{child.name}"
            if not isinstance(child, ast.ClassDef):
                assert child.end_lineno is not None
                out[(rel, name)] = child.end_lineno - child.lineno + 1
            _walk(child, rel, f"{name}.", out)
        else:
            _walk(child, rel, prefix, out)


@pytest.fixture(scope="module")
def lengths() -> dict[tuple[str, str], int]:
    return function_lengths()


def test_the_five_longest_functions_are_shown(lengths):
    longest = sorted(lengths.items(), key=lambda kv: -kv[1])[:5]
    print("\nthe five longest functions (lines):")
    for (rel, name), n in longest:
        print(f"  {n:4d}  {rel}:{name}")
    assert len(longest) == 5


@pytest.mark.parametrize(("rel", "name"), SPLIT, ids=[n for _, n in SPLIT])
def test_split_function_fits_on_a_screen(lengths, rel, name):
    assert (rel, name) in lengths, f"{rel}:{name} not found (renamed? update SPLIT)"
    assert lengths[(rel, name)] <= LIMIT, f"{rel}:{name} is {lengths[(rel, name)]} lines (limit {LIMIT})"
