"""Stopping an autopilot SITL started in its own process group (PX4, ArduCopter)."""

from __future__ import annotations

import os
import signal
import subprocess


def stop_group(proc: subprocess.Popen, signals: tuple[int, ...], timeout_s: float = 10.0) -> int | None:
    """Send each signal in turn to proc's process group, waiting timeout_s for it to exit
    after each (SIGKILL, when listed last, is waited for without a limit); its exit code."""
    if proc.poll() is None:
        for sig in signals:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=timeout_s if sig != signal.SIGKILL else None)
                break
            except subprocess.TimeoutExpired:
                continue
    return proc.returncode
