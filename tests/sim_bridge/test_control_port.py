"""sim-bridge's control port over real loopback UDP: the mission epoch, and the lockstep
pacing itself to a client outside it (a companion flying an autopilot)."""

from __future__ import annotations

import threading
import time

from mavio.link import mavlink
from sim_bridge.control import ControlClient, ControlPort


def _pair(**kw) -> tuple[ControlPort, ControlClient, list[float]]:
    epochs: list[float] = []
    port = ControlPort(("127.0.0.1", 0), epochs.append, **kw)
    return port, ControlClient(port.ep.sock.getsockname()[1]), epochs


def test_epoch_is_acknowledged_and_set() -> None:
    port, client, epochs = _pair()
    stop = threading.Event()
    th = threading.Thread(target=lambda: [port.poll(0.01) for _ in iter(stop.is_set, True)])
    th.start()
    try:
        assert client.epoch(12.5) is True
    finally:
        stop.set()
        th.join()
        port.close()
        client.close()
    assert epochs == [12.5]


def test_hold_waits_for_the_client_then_lets_the_lockstep_on() -> None:
    port, client, _ = _pair(lead_s=0.05, wait_wall_s=5.0)
    try:
        port.hold(100.0)  # nobody asked to be waited for: no wait at all
        assert port.stats.waits == 0
        client.gate = True
        client.clock(1.0)
        port.poll(1.0)
        assert port.gating and port.client_s == 1.0
        port.hold(1.04)  # within the lead: goes on
        assert port.stats.waits == 0

        def catch_up() -> None:  # the client processes up to 2.0 s a little later
            time.sleep(0.2)
            client.clock(2.0)

        th = threading.Thread(target=catch_up)
        th.start()
        t0 = time.perf_counter()
        port.hold(1.5)  # 0.5 s ahead of the client: waits for its next report
        waited = time.perf_counter() - t0
        th.join()
        assert port.client_s == 2.0 and port.stats.waits == 1 and port.stats.timeouts == 0
        assert waited >= 0.15
        client.gate = False
        client.clock(2.0)
        port.poll(1.0)
        assert not port.gating
        port.hold(50.0)  # released: no wait
        assert port.stats.waits == 1
    finally:
        port.close()
        client.close()


def test_a_silent_client_does_not_hang_the_simulator() -> None:
    port, client, _ = _pair(lead_s=0.05, wait_wall_s=0.2)
    try:
        client.gate = True
        client.clock(1.0)
        port.poll(1.0)
        t0 = time.perf_counter()
        port.hold(3.0)
        assert time.perf_counter() - t0 < 2.0
        assert port.stats.waits == 1 and port.stats.timeouts == 1
        t0 = time.perf_counter()
        port.hold(3.1)  # still silent: no second wait (a dead client must not slow every later step)
        assert port.stats.waits == 1 and time.perf_counter() - t0 < 0.1
        client.clock(1.5)  # it is back: paced again
        port.poll(1.0)
        port.hold(3.2)
        assert port.stats.waits == 2
    finally:
        port.close()
        client.close()


def test_a_burst_of_clock_reports_does_not_delay_the_epoch() -> None:
    """One recv reads one datagram: the port drains everything queued, so the epoch queued
    behind hundreds of clock reports is still handled in one poll."""
    port, client, epochs = _pair()
    try:
        client.gate = True
        for k in range(300):
            client.clock(k * 0.02)
        client.ep.send(mavlink.MAVLink_command_long_message(1, 200, 31010, 0, 7000.0, 0, 0, 0, 0, 0, 0))
        port.poll(0.5)  # loopback UDP: every datagram is queued once its sendto returned
        assert epochs == [7.0] and port.client_s == 299 * 0.02
    finally:
        port.close()
        client.close()
