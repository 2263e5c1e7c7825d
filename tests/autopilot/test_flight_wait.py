"""The OFFBOARD client's waits on the vehicle's clock (companion.autopilot.flight.Px4Offboard.wait)
over real UDP: time the link was silent does not count against a wait, time heard does. Found in
the telemetry-loss test (tests/modes/test_offboard.py): after a 4 s silence the first message back
(ATTITUDE_QUATERNION) leapt the clock, the state (LOCAL_POSITION_NED) was a datagram behind, and
the mission ended with "not within 2 s of vehicle time"."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest
from conftest import free_port

from companion.autopilot.flight import FlightError, Px4Offboard
from quadmodel.schema import load_mission

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MISSION = Path(__file__).resolve().parents[2] / "configs" / "missions" / "paper-px4.toml"


class _Autopilot:
    """The autopilot's side: state messages stamped with its clock (ms)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def attitude(self, ms: int) -> None:
        self.sock.sendto(mavlink.MAVLink_attitude_quaternion_message(
            ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4).pack(self.mav), self.dest)  # fmt: skip

    def position(self, ms: int) -> None:
        self.sock.sendto(mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, -2.5, 0.0, 0.0, 0.0).pack(self.mav),
                         self.dest)  # fmt: skip


@pytest.fixture
def link():
    port = free_port()
    fl = Px4Offboard(load_mission(MISSION), ("127.0.0.1", port), log=lambda s: None)
    ap = _Autopilot(port)
    ap.attitude(7700)
    ap.position(7700)
    fl.wait(lambda: fl.state is not None, 1.0, "the first state")
    try:
        yield fl, ap
    finally:
        fl.ep.close()
        ap.sock.close()


def _wait_for_state(fl: Px4Offboard, during) -> None:
    fl.state_new = False
    fl.wait(lambda: fl.state_new, 2.0, "state from the autopilot", during)


def test_a_silence_does_not_count_against_the_wait(link) -> None:
    fl, ap = link
    time.sleep(fl.link_timeout_s + 0.1)  # the autopilot says nothing for a while …
    ap.attitude(11700)  # … then its clock is back 4 s on, the state a datagram behind
    calls = []

    def during() -> None:  # the state only once the wait has read the leap and looked at its budget
        calls.append(fl.clock.s)
        if len([c for c in calls if c >= 11.7]) == 2:
            ap.position(11704)

    _wait_for_state(fl, during)
    assert fl.state_new and fl.clock.s == pytest.approx(11.704)


def test_time_heard_without_the_state_still_ends_the_wait(link) -> None:
    fl, ap = link
    ap.attitude(9000)  # no silence: the clock moves on, heard, and no state comes within 2 s of it
    ap.attitude(11700)
    with pytest.raises(FlightError, match="not within 2 s of vehicle time"):
        _wait_for_state(fl, None)
