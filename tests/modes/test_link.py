"""Issue #3 over real sockets: sim-bridge in lockstep on loopback UDP, the companion in
direct mode, compared with the in-process path; the recorded tlog."""

from __future__ import annotations

import os
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import CpuPressure, free_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.mission.runner import run_mission  # noqa: E402
from companion.mission.udp_runner import run_mission_udp  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"
REALISTIC = ROOT / "configs" / "missions" / "paper-realistic.toml"


def short(path: Path, seconds: float):
    return replace(load_mission(path), duration_s=seconds)


def tlog_records(path: Path) -> list[tuple[int, bytes]]:
    data = path.read_bytes()
    mav = mavutil.mavlink.MAVLink(None)
    mav.robust_parsing = True
    out, i = [], 0
    while i + 8 <= len(data):
        ts = int.from_bytes(data[i : i + 8], "big")
        i += 8
        # MAVLink 2 frame: 0xFD, len, incompat, compat, seq, sys, comp, msgid(3), payload, crc(2) [, sig(13)]
        assert data[i] == 0xFD, f"record at {i} is not a MAVLink 2 frame"
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        out.append((ts, data[i : i + n]))
        i += n
    assert i == len(data)
    return out


def test_udp_lockstep_matches_in_process_at_every_step(tmp_path):
    ms = short(REALISTIC, 6.0)  # noise, motor lag and a fault window: every path exercised
    a = run_mission_udp(ms, tlog_path=str(tmp_path / "s.tlog"))
    b = run_mission(ms)
    assert a.log.data.shape == b.log.data.shape
    assert np.abs(a.log["p"] - b.log["p"]).max() <= 1e-9
    assert np.abs(a.log["rho_hat"] - b.log["rho_hat"]).max() <= 1e-9
    assert np.abs(a.log["f_cmd"] - b.log["f_cmd"]).max() <= 1e-9


def test_tlog_opens_with_mavutil_and_holds_both_directions(tmp_path):
    path = tmp_path / "s.tlog"
    ms = short(PAPER, 2.0)
    run_mission_udp(ms, tlog_path=str(path))
    counts: dict[str, int] = {}
    log = mavutil.mavlink_connection(str(path))
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    ticks = int(round(2.0 * 250)) + 1
    assert counts["HIL_STATE_QUATERNION"] == ticks  # received
    assert counts["LOCAL_POSITION_NED"] == ticks and counts["ATTITUDE_QUATERNION"] == ticks
    assert counts["HIL_SENSOR"] == ticks and counts["HIL_GPS"] == 21  # 10 Hz, t = 0 … 2 s
    assert counts["HIL_ACTUATOR_CONTROLS"] == ticks - 1  # sent, one per interval
    # our hello to the simulator, then the GCS output's 1 Hz heartbeat and 10 Hz ρ̂/D̄̂ (recorded
    # even with no ground station attached, so a replay finds them)
    assert counts["HEARTBEAT"] == 1 + 2
    assert counts["NAMED_VALUE_FLOAT"] == 12 * 21 and counts["DEBUG_FLOAT_ARRAY"] == 21  # RHO, RHOSD, DBAR
    assert sum(counts.values()) == len(tlog_records(path))


def test_same_seed_gives_identical_tlog_payloads(tmp_path):
    ms = short(REALISTIC, 1.5)
    run_mission_udp(ms, tlog_path=str(tmp_path / "a.tlog"))
    run_mission_udp(ms, tlog_path=str(tmp_path / "b.tlog"))
    a = [p for _, p in tlog_records(tmp_path / "a.tlog")]
    b = [p for _, p in tlog_records(tmp_path / "b.tlog")]
    assert len(a) > 1000 and a == b


def test_sim_bridge_refuses_a_port_in_use():
    import subprocess
    import sys

    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "serve", str(PAPER), "--port", str(port)],
                           capture_output=True, text=True, timeout=30)  # fmt: skip
    finally:
        busy.close()
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"sim-bridge: error: udp 127.0.0.1:{port}:")
    assert "Traceback" not in r.stderr


def test_gcs_output_publishes_rho_hat_and_identifies_as_onboard_controller(tmp_path):
    from companion.mission.udp_runner import sim_bridge_process
    from companion.modes.direct import run_direct
    from companion.modes.record import SLICES
    from mavio.wire import f32

    ms = short(PAPER, 7.0)  # the first fault starts at 5 s
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    try:
        with sim_bridge_process(ms) as (_, port):
            res = run_direct(ms, "improved", ("127.0.0.1", port), str(tmp_path / "s.tlog"), gcs=gcs.getsockname())
        gcs.setblocking(False)
        mav = mavutil.mavlink.MAVLink(None)
        msgs = []
        while True:
            try:
                data = gcs.recv(65535)
            except BlockingIOError:
                break
            msgs += mav.parse_buffer(data) or []
    finally:
        gcs.close()
    rows = np.array(res.rows)
    rho_w, rho_sd, rho_hat = rows[:, SLICES["rho_w"]], rows[:, SLICES["rho_sd"]], rows[:, SLICES["rho_hat"]]
    named = [(m.format_attr("name"), m.value) for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT"]
    series = {}
    for i in range(4):
        got = [v for n, v in named if n == f"RHO{i + 1}"]  # the published estimate (wrench)
        assert len(got) == 71  # 10 Hz over 0 … 7 s
        assert got == f32(rho_w[::25, i][: len(got)])  # published every 25th tick (250 Hz → 10 Hz)
        assert [v for n, v in named if n == f"RHOSD{i + 1}"] == f32(rho_sd[::25, i][:71])
        series[i] = got
        assert [n for n, _ in named].count(f"DBAR{i + 1}") == 71
    assert min(series[1]) < 0.6  # the fault shows (ρ2 = 0.5 from 5 s)
    arrays = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert len(arrays) == 71 and arrays[-1].format_attr("name") == "RHO_HAT"
    for k, arr in enumerate(arrays):  # the array: the estimate as RHO1..4, then σ, D̄̂, the FTC's ρ̂
        assert list(arr.data[:4]) == [series[i][k] for i in range(4)]
        assert list(arr.data[12:16]) == f32(rho_hat[25 * k])
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and all(m.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER for m in hb)
    assert all(m.get_srcComponent() == mavutil.mavlink.MAV_COMP_ID_ONBOARD_COMPUTER for m in hb)
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    # the 5 s fault (ρ = 0.7, 0.5, 0.8, 0.5): every motor is below 0.85 and is reported, with its
    # estimate and confidence, nothing else (no trap by 7 s)
    assert sorted(t.split(" effectiveness")[0] for t in texts) == [f"motor {i}" for i in (1, 2, 3, 4)]
    assert all(" +/- " in t for t in texts)  # ASCII: STATUSTEXT is char[50]
    statuses = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert all(m.severity == mavutil.mavlink.MAV_SEVERITY_WARNING for m in statuses)


def test_vehicle_face_looks_like_a_px4_quadrotor_to_a_pymavlink_gcs(tmp_path):
    """A pymavlink GCS on the vehicle-face port sees a PX4 quadrotor (component 1), gets
    AUTOPILOT_VERSION on request, and during a flight the telemetry and the true ρ."""
    from companion.mission.udp_runner import sim_bridge_process
    from companion.modes.direct import run_direct

    gport = free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255)
    ms = short(PAPER, 6.0)
    try:
        with sim_bridge_process(ms, gcs=("127.0.0.1", gport)) as (_, port):
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)  # sent while waiting for a peer
            assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
            assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 and hb.get_srcComponent() == 1
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            ver = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=10)
            assert ver is not None and ver.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            run_direct(ms, "improved", ("127.0.0.1", port), str(tmp_path / "s.tlog"))
        seen: dict[str, list] = {}
        while (m := gcs.recv_match(blocking=True, timeout=0.5)) is not None:
            seen.setdefault(m.get_type(), []).append(m)
    finally:
        gcs.close()
    for kind in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS", "HOME_POSITION"):
        assert kind in seen, kind
    assert len(seen["GLOBAL_POSITION_INT"]) >= 50  # 10 Hz of simulated time over 6 s
    alt = max(m.relative_alt for m in seen["GLOBAL_POSITION_INT"]) / 1000.0
    assert 7.0 < alt < 10.0  # climbed toward h_d = 9 m
    rhot2 = [m.value for m in seen["NAMED_VALUE_FLOAT"] if m.name == "RHOT2"]
    assert 1.0 in rhot2 and 0.5 in rhot2  # the true ρ2 before and after the 5 s fault
    assert any(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED for m in seen["HEARTBEAT"])


def test_real_time_mode_at_speed_1_keeps_its_deadlines(tmp_path):
    ms = short(PAPER, 2.0)
    with CpuPressure() as psi:
        r = run_mission_udp(ms, tlog_path=str(tmp_path / "rt.tlog"), speed=1.0)
    sim = r.link["simulator"]
    assert sim["mode"] == "real time ×1" and sim["intervals"] == 500
    assert 1.9 < r.wall_time_s  # paced by the wall clock, not lockstep (however loaded the machine)
    assert np.isfinite(r.log["p"]).all() and r.log["p"][-1, 2] > 2.0  # it took off
    # the issue's < 1 % is for an idle machine and a full mission (measured: 3 of 10 000); a test
    # run shares the machine, so it guards the mechanism: a broken real-time mode misses nearly all.
    # Both programs must get a CPU within each 4 ms interval: where the kernel saw tasks waiting
    # for a CPU through more than 5 % of the run (other work on the machine), or the hypervisor took
    # more than 5 % of the CPU time (steal: other machines on the host), a miss is the machine's,
    # and the test says so rather than fail (`make test` runs it after the parallel part)
    misses, wall = sim["deadline_misses"], r.wall_time_s
    if (misses >= 0.05 * sim["intervals"] or wall >= 3.5) and psi.contended(0.05):
        pytest.skip(f"the machine's CPUs were contended ({psi.describe()}): {misses} deadlines missed, {wall:.2f} s")
    assert misses < 0.05 * sim["intervals"]
    assert wall < 3.5


def test_state_adapter_flies_from_hil_state_quaternion_alone():
    """A PX4-API simulator that sends only HIL_STATE_QUATERNION still gives one state."""
    from mavio.adapter import StateAdapter
    from mavio.wire import decode_state
    from quadmodel.frames import euler_to_quat
    from sim_bridge import px4_api

    adapter = StateAdapter()
    q = euler_to_quat(0.1, -0.2, 0.7)
    first = adapter.feed(px4_api.hil_state_quaternion(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0),
                                                      (0.0, 0.0, 0.0)))  # fmt: skip
    assert first is not None
    p, v, w = (3.0, -4.0, 9.0), (1.0, 0.5, -0.2), (0.1, 0.2, -0.3)
    f = adapter.feed(px4_api.hil_state_quaternion(2_000_000, p, v, q, w, (0.0, 0.0, 0.0)))
    s = decode_state(f)
    assert s.t == 2.0 and adapter.fallbacks == 2
    assert all(abs(a - b) < 0.02 for a, b in zip(s.p, p, strict=True))  # degE7 ≈ 1 cm, mm
    assert all(abs(a - b) < 0.006 for a, b in zip(s.v, v, strict=True))  # cm/s
    assert all(abs(a - b) < 1e-6 for a, b in zip(s.omega, w, strict=True))
    assert min(sum((a - b) ** 2 for a, b in zip(s.q, q, strict=True)),
               sum((a + b) ** 2 for a, b in zip(s.q, q, strict=True))) < 1e-12  # fmt: skip


def test_fast_decoded_hil_state_feeds_the_fallback_and_a_corrupt_one_is_dropped():
    from mavio.adapter import StateAdapter
    from mavio.link import UdpEndpoint, mavlink
    from sim_bridge import px4_api

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = px4_api.hil_state_quaternion(4000, (1.0, 2.0, 3.0), (0.0,) * 3, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3,
                                         (0.0,) * 3).pack(mav)  # fmt: skip
    ep = UdpEndpoint(1, 191)
    try:
        ep.fast_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})
        (rec,) = ep._ingest(frame)
        assert rec.get_type() == "HIL_STATE_QUATERNION" and rec.time_usec == 4000
        f = StateAdapter().feed(rec)  # no LOCAL_POSITION_NED / ATTITUDE_QUATERNION: the fallback
        assert f is not None and f.time_usec == 4000
        bad = bytearray(frame)
        bad[20] ^= 0xFF  # a flipped payload byte fails the CRC
        assert ep._ingest(bytes(bad)) == [] and ep.stats.rx_bad == 1 and ep.stats.rx_packets == 1
    finally:
        ep.close()


def test_ingest_keeps_arrival_order_across_fast_skipped_and_pymavlink_frames():
    from mavio.link import UdpEndpoint, mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink.MAVLink_statustext_message(4, b"hello", 0, 0),
            mavlink.MAVLink_local_position_ned_message(1, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_hil_gps_message(1, 3, 1, 2, 3, 100, 100, 0, 0, 0, 0, 0, 10, 0, 0),
            mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)]  # fmt: skip
    data = b"".join(m.pack(mav) for m in msgs)
    ep = UdpEndpoint(1, 191)
    try:
        ep.fast_ids = frozenset({mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
        ep.skip_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_GPS})
        out = ep._ingest(data)
        assert [m.get_type() for m in out] == ["STATUSTEXT", "LOCAL_POSITION_NED", "HEARTBEAT"]
        assert out[1].z == 3.0 and ep.stats.rx_by_type["HIL_GPS"] == 1 and ep.stats.rx_packets == 4
    finally:
        ep.close()


def test_lockstep_batch_packed_from_arguments_is_the_pymavlink_batch(tmp_path):
    """sim-bridge packs its batch without message objects: the datagram and the tlog are
    what pymavlink's packing of the builders' messages gives, and stock pymavlink reads
    back every field."""
    from mavio.link import UdpEndpoint, mavlink
    from mavio.tlog import TlogWriter
    from mavio.wire import f32
    from sim_bridge import px4_api
    from sim_bridge.engine import SimEngine

    ms = load_mission(PAPER)
    eng = SimEngine.for_rate(ms, ms.controller.ftc_rate_hz)
    hover = [ms.vehicle.m * ms.vehicle.g / 4 * 1.1] * 4
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    tlog = TlogWriter(tmp_path / "a.tlog")
    ep = UdpEndpoint(1, 1, peer=rx.getsockname(), tlog=tlog)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    v_prev = (0.0, 0.0, 0.0)
    try:
        for _ in range(26):  # the GPS joins the batch at 10 Hz: twice
            tr, us = eng.truth(), eng.time_usec
            acc = px4_api.acceleration(tr.v, v_prev, eng.interval_us * 1e-6)
            v_prev = tr.v
            meas = eng.measured(tr)
            batch = px4_api.lockstep_batch(us, tr, meas, acc, ms.vehicle.g, us % 100_000 == 0)
            ep.send_args(*batch)
            fields = px4_api.encode_state(meas, us)
            objs = [px4_api.hil_sensor(us, tr.q, tr.omega, acc, px4_api.HOME_ALT_M + tr.p[2], ms.vehicle.g)]
            objs += [px4_api.hil_gps(us, tr.p, tr.v)] if us % 100_000 == 0 else []
            objs += [px4_api.local_position_ned(fields), px4_api.attitude_quaternion(fields),
                     px4_api.hil_state_quaternion(us, tr.p, tr.v, tr.q, tr.omega, acc)]  # fmt: skip
            frames = []
            for m in objs:
                frames.append(m.pack(ref))
                ref.seq = (ref.seq + 1) & 0xFF
            assert rx.recv(65535) == b"".join(frames)
            got = [parser.decode(bytearray(f)) for f in frames]
            assert [g.get_type() for g in got] == [m.get_type() for m in objs]
            assert got[-1].get_type() == "HIL_STATE_QUATERNION" and got[-1].time_usec == us
            for g, m in zip(got, objs, strict=True):  # every value as sent (float fields: at float32)
                for name, ftype in zip(m.fieldnames, m.fieldtypes, strict=True):
                    want = getattr(m, name)
                    if ftype == "float":
                        want = f32(want) if isinstance(want, list) else f32([want])[0]
                    assert getattr(g, name) == want, (m.get_type(), name)
            eng.step(hover)
    finally:
        ep.close()
        rx.close()
    assert [p for _, p in tlog_records(tmp_path / "a.tlog")][-1] == frames[-1]
