"""Issue #5: hard to break. Fuzzed datagrams while a mission flies, link loss and a lossy
link through a real loopback proxy, bad numbers, foreign senders and signing, signals."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.control.controller import Controller  # noqa: E402
from companion.logs.tlog_reader import TlogFile  # noqa: E402
from companion.mission.metrics import compute_metrics, evaluate  # noqa: E402
from companion.mission.udp_runner import run_mission_udp  # noqa: E402
from mavio.adapter import StateAdapter, check_fields  # noqa: E402
from mavio.link import LinkStats, SigningError, UdpEndpoint, load_signing_key  # noqa: E402
from mavio.wire import StateFields, encode_commands  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402
from quadmodel.state import TargetState, VehicleState  # noqa: E402
from sim_bridge.fuzz import KINDS, Fuzzer  # noqa: E402
from sim_bridge.netem import TO_CLIENT, TO_SERVER  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"


def _passes(r) -> bool:
    m = compute_metrics(r)
    return all(ok for _, ok, _ in evaluate(m, r))


@pytest.fixture(scope="module")
def clean():
    """The paper mission over MAVLink with nothing in the way (the reference trajectory)."""
    return run_mission_udp(load_mission(PAPER), proxy={})


# --- 1. fuzzed input while a mission flies ----------------------------------------------


def test_fuzzed_datagrams_during_a_mission_change_nothing(clean):
    sent = {TO_SERVER: 0, TO_CLIENT: 0}
    fz = {TO_SERVER: Fuzzer(seed=11, sysid=1, comp=191), TO_CLIENT: Fuzzer(seed=12, sysid=1, comp=1)}

    def fuzz(px):
        while px.client is None:  # the companion's first datagram tells the proxy where it is
            time.sleep(0.001)
        for _ in range(6000):
            for d in (TO_SERVER, TO_CLIENT):
                px.inject(d, fz[d].next()[1])
                sent[d] += 1
            time.sleep(0.0002)  # pacing (~5 k/s each way), not synchronization: a flood fills the
            # kernel's socket buffers and drops real batches, which is the failsafe test's business

    r = run_mission_udp(load_mission(PAPER), proxy={}, during=fuzz)
    assert sent[TO_SERVER] + sent[TO_CLIENT] == 12000 and all(fz[TO_SERVER].counts[k] > 0 for k in KINDS)
    assert r.completed and not r.collisions and _passes(r)
    assert not any("failsafe" in e for _, e in r.events)  # no stall
    # nothing injected reached a control law: the trajectory is the clean run's, bit for bit
    assert r.log.data.shape == clean.log.data.shape
    assert np.array_equal(r.log["p"], clean.log["p"]) and np.array_equal(r.log["f_cmd"], clean.log["f_cmd"])
    comp, sim = r.link["companion"], r.link["simulator"]["link"]
    for side in (comp, sim):  # every rejection is counted
        assert side["rx_bad"] > 1000 and side["rx_unknown"] > 100 and side["rx_rejected"] > 100
    assert sim["rejected_by"]["actuator controls not finite or outside [0, 1]"] > 100
    assert sim["rejected_by"]["actuator time ahead of the simulator"] > 50


def test_every_input_survives_100_fuzz_kinds_directly():
    """The GCS face and an offboard-style listening endpoint, fuzzed over their sockets."""
    from sim_bridge.vehicle_face import VehicleFace

    face = VehicleFace(("127.0.0.1", 9))
    ep = UdpEndpoint(1, 191, bind=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fz = Fuzzer(seed=5, sysid=1, comp=1)
    try:
        for _ in range(3000):
            data = fz.next()[1]
            tx.sendto(data, ("127.0.0.1", face.ep.port))
            tx.sendto(data, ("127.0.0.1", ep.port))
            face.poll()
            ep.recv(0.001)
        face.poll()
        while ep.recv(0.01):
            pass
        for st in (face.ep.stats, ep.stats):
            assert st.rx_bad > 300 and st.rx_datagrams > 2000
    finally:
        face.close()
        ep.close()
        tx.close()


# --- 2./3. link loss and a lossy link ----------------------------------------------------


def test_one_second_outage_enters_and_leaves_failsafe_without_collision():
    ms = load_mission(PAPER)
    # after 2500 batches to the companion (t ≈ 10 s) the proxy drops everything for 1 s
    r = run_mission_udp(ms, proxy={"outage_after": 2500, "outage_s": 1.0})
    texts = [e for _, e in r.events]
    assert any(t.startswith("failsafe: no state") for t in texts)
    cleared = [t for t in texts if t.startswith("failsafe cleared")]
    assert cleared and float(cleared[0].split("after ")[1].split(" s")[0]) >= 0.4
    assert r.link["companion"]["proxy"]["outages"] == 1 and r.link["companion"]["proxy"]["dropped"][TO_SERVER] > 0
    assert r.completed and not r.collisions and _passes(r)


# --- 4. bad numbers -----------------------------------------------------------------------


GOOD = (1.0, 2.0, -3.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03)


@pytest.mark.parametrize("i", range(13))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e30])
def test_any_bad_state_value_is_rejected(i, bad):
    ned = list(GOOD)
    ned[i] = bad
    assert check_fields(StateFields(1000, tuple(ned))) is not None
    assert check_fields(StateFields(1000, GOOD)) is None


def test_adapter_keeps_the_good_estimate_when_a_bad_one_arrives():
    a = StateAdapter()
    lpn = mavlink.MAVLink_local_position_ned_message(4, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)
    aq = mavlink.MAVLink_attitude_quaternion_message(4, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
    bad = mavlink.MAVLink_local_position_ned_message(4, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
    hsq = mavlink.MAVLink_hil_state_quaternion_message(4000, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    for m in (lpn, aq, bad):
        assert a.feed(m) is None
    f = a.feed(hsq)
    assert f is not None and f.ned[:3] == (1.0, 2.0, -3.0)
    assert a.rejected == {"LOCAL_POSITION_NED value not finite or out of range": 1}
    far = mavlink.MAVLink_hil_state_quaternion_message(2**50, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert a.feed(far) is None and a.rejected["time jumps ahead"] == 1
    old = mavlink.MAVLink_hil_state_quaternion_message(0, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert a.feed(old) is None and a.stale == 1


def test_controller_output_is_finite_and_clipped_for_wild_states():
    ms = load_mission(PAPER)
    rng = np.random.default_rng(3)
    c = Controller(ms.vehicle, ms.controller, ms.obstacles)
    for k in range(2000):
        p = tuple(rng.uniform(-1e4, 1e4, 3))
        v = tuple(rng.uniform(-250, 250, 3))
        q = rng.normal(size=4)
        q = tuple(q / np.linalg.norm(q))
        w = tuple(rng.uniform(-90, 90, 3))
        step = c.update(VehicleState(k * 0.004, p, v, q, w), TargetState((0.0, 5.0, 9.0), (0.0, 1.0, 0.0), (0, 0, 0)))
        u = encode_commands(step.f, ms.vehicle)
        assert all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in u)
    assert encode_commands([math.nan, math.inf, -5.0, 1e9], ms.vehicle) == [0.0, 1.0, 0.0, 1.0]


# --- 5. only those who belong ----------------------------------------------------------------


@pytest.fixture
def key_file(tmp_path):
    k = tmp_path / "mav.key"
    k.write_text("correct horse battery staple\n")
    k.chmod(0o600)
    return k


def _spoofer(signed_key: bytes | None = None, controls: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)):
    """A MAVLink 1/191 (the companion's ids) that commands full thrust on motor 1 (or other
    controls)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    if signed_key is not None:
        mav.signing.secret_key = signed_key  # not the link's key
        mav.signing.sign_outgoing = True

    def spoof(time_usec: int) -> bytes:
        return mavlink.MAVLink_hil_actuator_controls_message(time_usec, list(controls) + [0.0] * 12, 128,
                                                             1).pack(mav)  # fmt: skip

    return spoof


def _spoof_from_elsewhere(px):
    """3000 spoofs sent straight to sim-bridge's port from another socket."""
    spoof = _spoofer()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    while px.client is None:
        time.sleep(0.001)
    for k in range(3000):
        tx.sendto(spoof(k * 4000), px.target)
        time.sleep(0.0002)
    tx.close()


def _spoof_through_the_proxy(px, signed_key: bytes | None = None, controls: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)):
    """An attacker on the peer's path: for every batch sim-bridge sends, a spoofed answer
    with that batch's time races the companion's real one (and arrives first)."""
    spoof = _spoofer(signed_key, controls)

    def tap(direction: str, data: bytes) -> None:
        msgid = data[7] | (data[8] << 8) | (data[9] << 16) if len(data) > 18 and data[0] == 0xFD else None
        if direction == TO_CLIENT and msgid == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:  # a batch opens with it
            px.inject(TO_SERVER, spoof(int.from_bytes(data[10:18], "little")))

    px.tap = tap


def test_spoofed_actuators_from_a_foreign_address_are_ignored(clean):
    r = run_mission_udp(load_mission(PAPER), proxy={}, during=_spoof_from_elsewhere)
    assert r.link["simulator"]["link"]["rx_foreign"] >= 2900
    assert np.array_equal(r.log["p"], clean.log["p"])


@pytest.mark.slow  # two missions over UDP, ≈ 35 s: `make test-slow` (CI runs it after make sitl)
def test_spoofs_through_the_peers_path_take_effect_unsigned_and_not_signed(clean, key_file):
    ms = load_mission(PAPER)
    # unsigned, the spoof commands hover thrust: full thrust on one motor tumbles the vehicle past
    # the companion's body-rate bound (100 rad/s), every state is then refused, and sim-bridge,
    # stepped by the spoofs alone, goes on: that stretch is fixed in simulated time, so on a loaded
    # machine it outlasted the companion's 5 s wall-clock state timeout ("no state from the simulator")
    hover = tuple(encode_commands([ms.vehicle.m * ms.vehicle.g / 4] * 4, ms.vehicle))
    unsigned = run_mission_udp(ms, proxy={}, during=lambda px: _spoof_through_the_proxy(px, controls=hover))
    assert not np.array_equal(unsigned.log["p"], clean.log["p"])  # without signing the spoof flies the vehicle
    assert unsigned.link["companion"]["proxy"]["injected"][TO_SERVER] > 2900
    signed_clean = run_mission_udp(ms, signing_key=str(key_file))
    signed = run_mission_udp(ms, signing_key=str(key_file), proxy={},
                             during=lambda px: _spoof_through_the_proxy(px, signed_key=bytes(32)))  # fmt: skip
    assert np.array_equal(signed.log["p"], signed_clean.log["p"])  # with signing: no effect
    assert np.array_equal(signed_clean.log["p"], clean.log["p"])  # signing itself changes nothing
    assert signed.link["simulator"]["link"]["rx_sig_rejected"] >= 2900


def test_companion_ignores_foreign_state_and_unsigned_spoofs(key_file):
    """HIL_STATE_QUATERNION and SET_POSITION_TARGET_LOCAL_NED into the companion's socket."""
    key = load_signing_key(key_file)
    ep = UdpEndpoint(1, 191, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9))
    ep.allowed = {(1, 1)}
    ep.lock_peer = False  # the spoofer shares the peer's path (as through a proxy)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        foreign = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        same_id = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        hsq = mavlink.MAVLink_hil_state_quaternion_message(4000, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                           0, 0, 0)  # fmt: skip
        spt = mavlink.MAVLink_set_position_target_local_ned_message(1, 1, 191, 1, 0, 5.0, 5.0, -5.0, 0, 0, 0, 0, 0,
                                                                    0, 0, 0)  # fmt: skip
        tx.sendto(hsq.pack(foreign) + spt.pack(foreign), ("127.0.0.1", ep.port))
        assert ep.recv(1.0) == [] and ep.stats.rx_foreign == 2
        tx.sendto(hsq.pack(same_id), ("127.0.0.1", ep.port))
        assert [m.get_type() for m in ep.recv(1.0)] == ["HIL_STATE_QUATERNION"]  # unsigned: accepted
        ep.setup_signing(key)
        tx.sendto(hsq.pack(same_id) + spt.pack(same_id), ("127.0.0.1", ep.port))
        assert ep.recv(1.0) == [] and ep.stats.rx_sig_rejected == 2
        good = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        good.signing.secret_key, good.signing.sign_outgoing = key, True
        good.signing.timestamp = ep.mav.signing.timestamp
        frame = hsq.pack(good)
        tx.sendto(frame, ("127.0.0.1", ep.port))
        assert [m.get_type() for m in ep.recv(1.0)] == ["HIL_STATE_QUATERNION"]  # correctly signed
        tx.sendto(frame, ("127.0.0.1", ep.port))  # the same packet again: a replay
        assert ep.recv(1.0) == [] and ep.stats.rx_sig_rejected == 3
    finally:
        ep.close()
        tx.close()


def test_key_files_must_be_private(tmp_path):
    k = tmp_path / "k"
    k.write_text("00" * 32)
    k.chmod(0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        load_signing_key(k)
    k.chmod(0o600)
    assert load_signing_key(k) == bytes(32)
    assert LinkStats().as_dict()["rx_sig_rejected"] == 0


def test_no_key_in_the_session_record(key_file, tmp_path):
    tlog = tmp_path / "s.tlog"
    run_mission_udp(replace(load_mission(PAPER), duration_s=0.5), tlog_path=str(tlog), signing_key=str(key_file))
    secret = load_signing_key(key_file)
    for f in (tlog, Path(str(tlog) + ".json")):
        data = f.read_bytes()
        assert secret not in data and b"battery staple" not in data and secret.hex().encode() not in data


# --- 6. nothing lost on signals -------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_killed_mission_keeps_its_tlog_and_summary(tmp_path, sig):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "companion.cli", "mission", "run", str(PAPER), "--out", str(out),
                          "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    tlog = out / "session.tlog"
    deadline = time.monotonic() + 30
    while (not tlog.exists() or tlog.stat().st_size < 200_000) and time.monotonic() < deadline:
        time.sleep(0.02)  # wait until it is flying (not a synchronization of results)
    t0 = time.monotonic()
    p.send_signal(sig)
    _, err = p.communicate(timeout=10)
    assert time.monotonic() - t0 < 2.0
    assert p.returncode == 128 + sig and "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["interrupted"] is True
    log = TlogFile(tlog)
    assert log.scan.partial_tail == 0 and not log.scan.damaged  # flushed: the last record parses
    r = subprocess.run([sys.executable, "-m", "companion.cli", "replay", str(tlog), "--quiet"], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and "identical" in r.stdout


def test_a_stranger_sending_first_does_not_become_sim_bridges_peer():
    """Actuator commands sent to the lockstep port before the companion's heartbeat are not
    an introduction: the companion still flies the mission, and nothing the stranger sent counts."""
    from companion.mission.udp_runner import sim_bridge_process
    from companion.modes.direct import run_direct

    ms = replace(load_mission(PAPER), duration_s=2.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        with sim_bridge_process(ms) as (proc, port):
            for _ in range(50):
                m = mavlink.MAVLink_hil_actuator_controls_message(0, [1.0, 0.0, 0.0, 0.0] + [0.0] * 12, 128, 1)
                tx.sendto(m.pack(mav), ("127.0.0.1", port))
            res = run_direct(ms, "improved", ("127.0.0.1", port))
            proc.wait(timeout=30)
    finally:
        tx.close()
    assert res.completed and proc.returncode == 0


def test_a_lost_hello_is_repeated_until_state_arrives():
    """The proxy drops the companion's first datagrams (its hello heartbeat): it says hello
    again, and the mission flies."""
    r = run_mission_udp(replace(load_mission(PAPER), duration_s=1.0), proxy={"start_outage_s": 0.35})
    assert r.completed and r.link["companion"]["proxy"]["dropped"][TO_SERVER] >= 1
