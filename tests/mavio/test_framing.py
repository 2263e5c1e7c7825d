"""The compiled walk over a datagram's common-case frames (mavio/framing.py)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mavio.framing import next_magic, walk, whole_frames
from mavio.mavfast import codec_for


def _frame(msg, system=1, component=1) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    return bytes(msg.pack(mav))


LPN = mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
HB = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


def _routes(decode: bool = True) -> dict:
    c = codec_for(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    return {c.msgid: (c.crc_extra, c.unpack if decode else None, c.name)}


def test_it_takes_routed_frames_and_stops_at_the_first_it_does_not_route():
    a, hb = _frame(LPN), _frame(HB)
    data = a + a + hb + a
    out, rec, by = [], [], {}
    i, taken, bad = walk(data, 0, _routes(), None, by, out, rec)
    assert (i, taken, bad) == (2 * len(a), 2, 0)
    assert [m.x for m in out] == [1.0, 1.0] and rec == [a, a] and by == {"LOCAL_POSITION_NED": 2}
    assert walk(data, i + len(hb), _routes(), None, by, out, rec)[:2] == (len(data), 1)


def test_a_bad_crc_is_counted_and_the_walk_goes_on_at_the_next_magic_byte():
    a = _frame(LPN)
    broken = a[:-1] + bytes([a[-1] ^ 0xFF])
    out: list = []
    i, taken, bad = walk(broken + a, 0, _routes(), None, {}, out, [])
    assert (i, taken, bad) == (len(broken) + len(a), 1, 1) and len(out) == 1


def test_a_sender_outside_allowed_and_a_check_only_route_are_respected():
    a, other = _frame(LPN), _frame(LPN, system=7)
    out, rec = [], []
    assert walk(other, 0, _routes(), {(1, 1)}, {}, out, rec) == (0, 0, 0)  # left to the endpoint
    assert walk(a, 0, _routes(decode=False), {(1, 1)}, {}, out, rec) == (len(a), 1, 0)
    assert out == [] and rec == [a]  # checked and recorded, not decoded


def test_next_magic_finds_either_version():
    assert next_magic(b"\x00\x00\xfe\x00\xfd", 0) == 2
    assert next_magic(b"\x00\xfd\xfe", 0) == 1
    assert next_magic(b"\x00\x00", 0) == 2


def test_whole_frames_stops_before_a_frame_a_read_cut():
    a = _frame(LPN)
    assert whole_frames(a + a[:7]) == len(a)
    assert whole_frames(b"\x00\x01" + a) == 2 + len(a)  # junk counts as taken (the endpoint skips it)
    assert whole_frames(a + a) == 2 * len(a) and whole_frames(b"\xfd") == 0
