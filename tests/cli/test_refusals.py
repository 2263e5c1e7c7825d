"""Issue #5.7: clear refusals. Each bad invocation exits 2 with one line naming what is
wrong, and no traceback."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port

ROOT = Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "missions" / "paper.toml")
COMPANION = [sys.executable, "-m", "companion.cli"]
SIM = [sys.executable, "-m", "sim_bridge.cli"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("refusals")
    (d / "bad.toml").write_text("[mission\nname = ")
    k644 = d / "open.key"
    k644.write_text("00" * 32)
    k644.chmod(0o644)
    empty_key = d / "empty.key"
    empty_key.write_text("")
    empty_key.chmod(0o600)
    (d / "empty.tlog").write_bytes(b"")
    (d / "nolog").mkdir()
    return d


@pytest.fixture(scope="module")
def busy():
    """A UDP port somebody already holds."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


CASES = [
    ("mission file missing", COMPANION + ["mission", "run", "{d}/missing.toml"], "missing.toml"),
    ("mission file is a directory", COMPANION + ["mission", "run", "{d}/nolog"], "nolog"),
    ("mission file not TOML", COMPANION + ["mission", "run", "{d}/bad.toml"], "bad.toml"),
    ("validate a bad file", COMPANION + ["mission", "validate", "{d}/bad.toml"], "bad.toml"),
    (
        "signing in process",
        COMPANION + ["mission", "run", PAPER, "--in-process", "--signing-key", "{d}/open.key"],
        "--signing-key",
    ),
    ("speed in process", COMPANION + ["mission", "run", PAPER, "--in-process", "--speed", "1"], "--speed"),
    (
        "mission key readable by others",
        COMPANION + ["mission", "run", PAPER, "--signing-key", "{d}/open.key"],
        "chmod 600",
    ),
    ("bad connect URL", COMPANION + ["run", PAPER, "--connect", "tcp:1:2"], "udp:HOST:PORT"),
    ("key file missing", COMPANION + ["run", PAPER, "--signing-key", "{d}/nokey"], "nokey"),
    ("key file empty", COMPANION + ["run", PAPER, "--signing-key", "{d}/empty.key"], "empty"),
    ("link timeout zero", COMPANION + ["run", PAPER, "--link-timeout", "0"], "--link-timeout"),
    (
        "simulator never answers",
        COMPANION
        + [
            "run",
            PAPER,
            "--connect",
            "udp:127.0.0.1:{free}",
            "--state-timeout",
            "1",
            "--link-timeout",
            "0.3",
            "--tlog",
            "{d}/x.tlog",
        ],
        "no state from the simulator for 1 s",
    ),
    (
        "offboard port in use",
        COMPANION + ["run", PAPER, "--mode", "offboard", "--connect", "udpin:127.0.0.1:{busy}", "--tlog", "{d}/y.tlog"],
        "{busy}",
    ),
    ("replay missing log", COMPANION + ["replay", "{d}/missing.tlog"], "no such file"),
    ("replay empty log", COMPANION + ["replay", "{d}/empty.tlog"], "empty file"),
    ("report of a directory without logs", COMPANION + ["report", "{d}/nolog"], "no .tlog or .ulg"),
    ("sim port in use", SIM + ["serve", PAPER, "--port", "{busy}", "--no-gcs"], "{busy}"),
    (
        "sim peer never appears",
        SIM + ["serve", PAPER, "--port", "0", "--no-gcs", "--peer-timeout", "0.5"],
        "no peer within 0.5 s",
    ),
    ("sim negative speed", SIM + ["serve", PAPER, "--speed", "-1", "--no-gcs"], "--speed"),
    ("sim key readable by others", SIM + ["serve", PAPER, "--signing-key", "{d}/open.key", "--no-gcs"], "chmod 600"),
    ("sim bad --allow", SIM + ["serve", PAPER, "--allow", "1:999"], "SYS:COMP"),
    ("sim mission missing", SIM + ["serve", "{d}/missing.toml"], "missing.toml"),
]


@pytest.mark.parametrize(("what", "argv", "says"), CASES, ids=[c[0] for c in CASES])
def test_refusal(files, busy, what, argv, says):
    fill = {"d": str(files), "busy": str(busy), "free": str(free_port())}
    argv = [a.format(**fill) for a in argv]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (what, r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ": error:" in ln]
    assert len(errors) == 1, r.stderr
    assert says.format(**fill) in errors[0], errors[0]


def test_there_are_at_least_15_cases():
    assert len(CASES) >= 15
