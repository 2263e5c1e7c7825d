"""Real-time mode when sim-bridge itself falls behind the wall clock (held up by the
scheduler: on 2 cores PX4's real-time threads preempt it). It must catch up answer by
answer, never bursting batches: PX4 took a burst in one read and its EKF integrated it
as one long IMU step; in the paper mission the velocity estimate went off by up to 1 m/s
and the height by up to 3 m."""

from __future__ import annotations

import json
import os
import select
import signal
import time
from pathlib import Path

import numpy as np
from conftest import px4_like_client

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"
SPEED = 0.25  # 16 ms of wall clock an interval: a stand-in answering within 2 ms is never late
ANSWER_AFTER_S = 0.002  # the stand-in's "compute": what arrives meanwhile was sent unanswered
STALL_S = 0.2  # sim-bridge stopped this long: ≈ 12 intervals behind


def _fly(tmp_path: Path) -> tuple[int, int, dict]:
    """A PX4-like stand-in on sim-bridge's TCP port at --speed SPEED; sim-bridge is stopped
    (SIGSTOP) for STALL_S once. Returns (most batches pending at once after the start,
    batches seen, sim-bridge's summary)."""
    truth = tmp_path / "truth.npz"
    with px4_like_client(PAPER, "--duration", "0.8", "--speed", str(SPEED), "--no-gcs",
                         "--truth-log", str(truth)) as (proc, sock, mav):  # fmt: skip
        u_hover = 0.55 * 9.81 / 4.0 / 20.0  # paper-quad.toml: m, g, f_max
        pending: list[int] = []
        seen, most, stalled, done, first_at = 0, 0, False, False, 0.0

        def take(data: bytes) -> None:
            nonlocal seen, first_at
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "HIL_SENSOR":
                    if not pending:
                        first_at = time.perf_counter()
                    pending.append(msg.time_usec)
                    seen += 1

        while not done:
            data = sock.recv(65536)
            if not data:
                break
            take(data)
            if not pending:
                continue
            end = time.perf_counter() + ANSWER_AFTER_S  # whatever comes before the answer was not waited for
            while (left := end - time.perf_counter()) > 0 and select.select([sock], [], [], left)[0]:
                more = sock.recv(65536)
                if not more:
                    done = True
                    break
                take(more)
            # past the start (PX4's handshake: batches unanswered until its first answer), and where
            # the stand-in answered within the interval (a stand-in held up longer is itself late)
            if seen > 10 and time.perf_counter() - first_at < 0.004 / SPEED:
                most = max(most, len(pending))
            sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                pending[-1], [u_hover] * 4 + [0.0] * 12, 128, 1).pack(mav))  # fmt: skip
            pending.clear()
            if seen >= 50 and not stalled:  # 0.2 s of simulated time: hold sim-bridge up
                stalled = True
                os.kill(proc.pid, signal.SIGSTOP)
                time.sleep(STALL_S)
                os.kill(proc.pid, signal.SIGCONT)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    with np.load(truth) as z:
        meta = json.loads(str(z["meta"]))
    return most, seen, meta


def test_behind_the_wall_clock_it_catches_up_answer_by_answer(tmp_path: Path) -> None:
    most, seen, meta = _fly(tmp_path)
    assert seen >= 190  # 0.8 s of 4 ms intervals (the last is not sent)
    assert meta["caught_up_intervals"] >= 5  # the stall put it ≈ 12 intervals behind
    assert most == 1, f"{most} batches were sent before the stand-in had answered the first"
    # caught up: the mission still ends on the wall clock (0.8 s / SPEED, plus the stall)
    assert meta["wall_time_s"] < 0.8 / SPEED + STALL_S + 1.0
