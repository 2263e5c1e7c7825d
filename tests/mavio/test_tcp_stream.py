"""The TCP endpoint (PX4's simulator link) reads a byte stream through the datagram path:
frames cut anywhere by a read arrive whole and in order on a later read, junk and a bad CRC
are counted, and the hot messages come from the fast codec."""

from __future__ import annotations

import socket

from mavio.link import TcpServerEndpoint, mavlink
from mavio.mavfast import FastRecord


def _frames(n: int) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        m = mavlink.MAVLink_hil_actuator_controls_message(4000 * k, [0.1 * (k % 9)] * 16, 128, 1)
        out.append(m.pack(mav))
    out.append(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
    return out


def _server() -> tuple[TcpServerEndpoint, socket.socket]:
    ep = TcpServerEndpoint(1, 1, bind=("127.0.0.1", 0))
    ep.fast_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
    cli = socket.create_connection(("127.0.0.1", ep.port))
    assert ep.recv(0.0) == []  # accepts (the handshake is done once connect returns); nothing sent yet
    assert ep.conn is not None
    return ep, cli


def _read_all(ep: TcpServerEndpoint, want: int) -> list:
    got: list = []
    while len(got) < want:
        msgs = ep.recv(2.0)
        assert msgs or ep._rest, "the stream stalled"
        got += msgs
    return got


def test_frames_cut_at_every_byte_arrive_whole_and_in_order():
    frames = _frames(6)
    stream = b"".join(frames)
    ep, cli = _server()
    try:
        for cut in range(1, len(frames[0]) + 1):  # each possible cut of the first frame, then the rest
            cli.sendall(stream[:cut])
            got = ep.recv(2.0)
            if cut < len(frames[0]):
                assert got == [] and ep._rest == stream[:cut]  # nothing whole yet: kept for the next read
            cli.sendall(stream[cut:])
            got += _read_all(ep, len(frames) - len(got))
            assert [m.get_msgbuf() for m in got] == frames
            assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"] * 6 + ["HEARTBEAT"]
            assert isinstance(got[0], FastRecord) and got[3].time_usec == 12000
            assert ep._rest == b""
        assert ep.stats.rx_bad == 0 and ep.stats.rx_packets == len(frames) * len(frames[0])
    finally:
        cli.close()
        ep.close()


def test_junk_and_a_bad_crc_in_the_stream_are_counted_and_skipped():
    frames = _frames(3)
    bad = bytearray(frames[1])
    bad[-1] ^= 0xFF  # its CRC
    ep, cli = _server()
    try:
        cli.sendall(b"\x00\x01junk" + frames[0] + bytes(bad) + frames[2][:7])
        got = ep.recv(2.0)
        cli.sendall(frames[2][7:] + frames[3])
        got += _read_all(ep, 3 - len(got))
        assert [m.get_msgbuf() for m in got] == [frames[0], frames[2], frames[3]]
        assert ep.stats.rx_bad >= 2  # the junk run and the frame whose CRC fails
    finally:
        cli.close()
        ep.close()


def test_a_sender_outside_allowed_is_counted_foreign():
    ep, cli = _server()
    ep.allowed = {(1, 1)}
    try:
        other = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
        cli.sendall(hb.pack(other) + _frames(1)[0])
        got = _read_all(ep, 1)
        assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"] and ep.stats.rx_foreign == 1
    finally:
        cli.close()
        ep.close()
