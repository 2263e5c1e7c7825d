"""SIGTERM handled like SIGINT (KeyboardInterrupt), so a stopped run takes the same
path as Ctrl-C: loops return what they have, logs are flushed, summaries written."""

from __future__ import annotations

import signal

received: list[int] = []


def _raise(signum, frame) -> None:
    received.append(signum)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def install() -> None:
    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, _raise)


def exit_code() -> int:
    """128 + the signal number, the shell's convention (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + (received[-1] if received else signal.SIGINT)
