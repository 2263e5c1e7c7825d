"""Shared test helpers."""

from __future__ import annotations

import socket
from contextlib import contextmanager
from pathlib import Path


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port nobody holds right now (UDP by default)."""
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@contextmanager
def mission_variant(base: Path, old: str, new: str, name: str):
    """A copy of a mission file with one text replaced, beside the original (so its
    includes resolve), removed afterwards."""
    text = base.read_text()
    assert old in text, f"{old!r} not in {base}"
    path = base.parent / f"_test_{name}.toml"
    path.write_text(text.replace(old, new))
    try:
        yield path
    finally:
        path.unlink()
