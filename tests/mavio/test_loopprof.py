"""Issue 18's instruments and the link changes they led to: the per-interval time
accounting (mavio.loopprof), the tlog records written after the answer, and the
spin that backs off when its yields come back late."""

from __future__ import annotations

import json
import os
import socket
import struct
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import mavio.link as link
from companion.mission.udp_runner import run_mission_udp
from mavio import loopprof
from mavio.tlog import TlogWriter
from quadmodel.schema import load_mission

PAPER = Path(__file__).resolve().parents[2] / "configs" / "missions" / "paper.toml"


def test_wrapped_parts_are_exclusive_and_add_up(monkeypatch, tmp_path):
    ticks = iter(range(0, 10_000_000, 100))  # a clock that advances 100 ns per reading
    monkeypatch.setattr(loopprof, "_ns", lambda: next(ticks))
    prof = loopprof.LoopProfile("p", str(tmp_path))
    inner = prof.wrap("inner", lambda: None)
    outer = prof.wrap("outer", lambda: inner())
    prof.start()
    for _ in range(10):
        outer()
    prof.stop(10)
    r = json.loads(prof.write().read_text())
    parts = r["per_interval_us"]
    assert r["calls_per_interval"] == {"inner": 1.0, "outer": 1.0}
    # inner: its own two readings, 100 ns apart; outer: its span less the inner call's
    assert parts["inner"] == 0.1 and parts["outer"] == 0.2
    assert abs(sum(parts.values()) - r["interval_us"]) < 1e-9  # loop is the rest


def test_profiled_udp_run_writes_both_processes_and_flies_the_same(monkeypatch, tmp_path):
    ms = replace(load_mission(PAPER), duration_s=0.5)
    plain = run_mission_udp(ms)
    monkeypatch.setenv(loopprof.ENV, str(tmp_path / "prof"))
    profiled = run_mission_udp(ms, tlog_path=str(tmp_path / "p.tlog"))
    # timing changes nothing flown: the commands and the trajectory bit for bit
    assert np.array_equal(plain.log["f_cmd"], profiled.log["f_cmd"])
    assert np.array_equal(plain.log["p"], profiled.log["p"])
    comp = json.loads((tmp_path / "prof" / "companion.json").read_text())
    sim = json.loads((tmp_path / "prof" / "sim-bridge.json").read_text())
    assert sim["intervals"] == 125 and comp["intervals"] == 126  # the companion also answers t = 0.5 s
    for r, own in ((comp, ("control", "book", "tlog")), (sim, ("physics", "state", "truth"))):
        parts = r["per_interval_us"]
        for k in ("wait", "socket", "decode", "encode", "loop", *own):
            assert k in parts and parts[k] >= 0.0, (r["process"], k)
        assert abs(sum(parts.values()) - r["interval_us"]) < 1e-6 * r["interval_us"]
        assert r["calls_per_interval"]["socket"] > 1.9  # a recvfrom and a sendto (none after the last state)


def _records(path: Path) -> list[tuple[int, bytes]]:
    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        (t,) = struct.unpack(">Q", data[i : i + 8])
        n = 12 + data[i + 9]  # an unsigned MAVLink 2 frame: 10 header, payload, 2 CRC
        out.append((t, data[i + 8 : i + 8 + n]))
        i += 8 + n
    return out


def test_deferred_tlog_records_keep_their_order_and_stamp(tmp_path):
    def frame(k: int) -> bytes:
        return bytes([0xFD, 1, 0, 0, k, 1, 1, 0, 0, 0, k, 0, 0])

    w = TlogWriter(tmp_path / "t.tlog")
    w.write_many([frame(1)])
    w.defer_many([frame(2), frame(3)])  # received: stamped now, written with the next record
    time.sleep(0.002)
    w.write_many([frame(4)])
    w.defer_many([frame(5)])  # still pending at close
    w.close()
    recs = _records(tmp_path / "t.tlog")
    assert [f[4] for _, f in recs] == [1, 2, 3, 4, 5] and w.records == 5
    assert recs[1][0] == recs[2][0] and recs[3][0] - recs[2][0] >= 2000  # stamped when deferred


def test_spin_keeps_on_through_the_hypervisors_occasional_late_yield(monkeypatch):
    """A VM's steal makes a yield late now and then (measured: 3 % of the wall time, median
    0.27 ms); blocking would not give that back, so the spin stays on."""
    rx = link.UdpEndpoint(1, 1, bind=("127.0.0.1", 0))
    try:
        rx.spin_s = 0.002
        due = [time.perf_counter()]

        def stolen() -> None:  # 0.3 ms lost every 10 ms of wall time
            if time.perf_counter() >= due[0]:
                time.sleep(0.0003)
                due[0] += 0.01

        monkeypatch.setattr(link, "_yield", stolen)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 0.15:
            assert rx.recv(0.002) == []
        assert rx.spin_backoffs == 0
    finally:
        rx.close()


def test_late_yields_without_run_queue_wait_are_the_hypervisors_and_keep_the_spin(monkeypatch):
    """Every yield late (as in the back-off test below), but this thread never waited on the
    run queue: the time went to the hypervisor, and blocking would not give it back."""
    rx = link.UdpEndpoint(1, 1, bind=("127.0.0.1", 0))
    try:
        rx.spin_s = 0.002
        monkeypatch.setattr(link, "_yield", lambda: time.sleep(0.0005))
        monkeypatch.setattr(link, "_run_delay", lambda: 1.0)
        for _ in range(20):
            assert rx.recv(0.002) == []
        assert rx.spin_backoffs == 0
    finally:
        rx.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="schedstat is Linux's")
def test_the_run_queue_wait_is_read_from_the_kernel():
    a = link._run_delay()
    os.sched_yield()
    b = link._run_delay()
    assert a is not None and b is not None and 0.0 <= a <= b


def test_spin_backs_off_when_yields_keep_coming_back_late(monkeypatch):
    rx = link.UdpEndpoint(1, 1, bind=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.spin_s = 0.002
        queued = [0.0]

        def competitor() -> None:  # another job took the core: this thread waited on the run queue
            time.sleep(0.0005)
            queued[0] += 0.0005

        monkeypatch.setattr(link, "_yield", competitor)
        monkeypatch.setattr(link, "_run_delay", lambda: queued[0])
        spun = time.perf_counter()
        for _ in range(20):  # 2 ms of late yields a call, 10 % of it drained: over 20 ms in the twelfth
            assert rx.recv(0.002) == []
            if rx.spin_backoffs:
                break
        assert rx.spin_backoffs == 1
        assert time.perf_counter() - spun >= link.SPIN_LOST_LIMIT_S  # not at the first late yield
        assert rx._spin_resume > time.perf_counter()  # blocking in poll for a while now
        assert rx.recv(0.005) == [] and rx.spin_backoffs == 1  # no spin, so no second back-off
        hb = link.mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
        tx.sendto(hb.pack(link.mavlink.MAVLink(None, 255, 190)), ("127.0.0.1", rx.port))
        got = rx.recv(1.0)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
    finally:
        tx.close()
        rx.close()
