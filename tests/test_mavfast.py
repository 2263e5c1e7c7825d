"""The fast codec against pymavlink: same bytes out, same values in, for every numeric
message of the common dialect, and CRC failures caught."""

from __future__ import annotations

import random
import struct

import pytest

from companion.link import mavlink
from companion.mavfast import MessageCodec, codec_for, packer_for

_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
           "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-(2**63), 2**63 - 1),
           "uint64_t": (0, 2**64 - 1)}  # fmt: skip


def _value(rng: random.Random, ftype: str):
    if ftype in ("float", "double"):
        x = rng.choice([0.0, rng.uniform(-1e6, 1e6), rng.uniform(-1, 1)])
        return struct.unpack("<f", struct.pack("<f", x))[0] if ftype == "float" else x
    lo, hi = _RANGES[ftype]
    return rng.choice([0, lo, hi, rng.randint(lo, hi)])


def _random_message(cls, rng: random.Random):
    args = []
    for j, ftype in enumerate(cls.fieldtypes):
        n = cls.array_lengths[cls.orders[j]]  # array_lengths is in wire order
        args.append([_value(rng, ftype) for _ in range(n)] if n else _value(rng, ftype))
    return cls(*args)


NUMERIC = [cls for cls in mavlink.mavlink_map.values() if codec_for(cls.id) is not None]


def test_most_of_the_dialect_is_covered():
    assert len(NUMERIC) > 150
    assert codec_for(mavlink.MAVLINK_MSG_ID_STATUSTEXT) is None  # text: pymavlink's


@pytest.mark.parametrize("cls", NUMERIC, ids=lambda c: c.msgname)
def test_frames_are_byte_identical_to_pymavlink(cls):
    rng = random.Random(cls.id)
    codec = codec_for(cls.id)
    for _ in range(8):
        msg = _random_message(cls, rng)
        mav = mavlink.MAVLink(None, srcSystem=rng.randint(1, 255), srcComponent=rng.randint(0, 255))
        mav.seq = rng.randint(0, 255)
        assert codec.frame(msg, mav.seq, mav.srcSystem, mav.srcComponent) == msg.pack(mav)


@pytest.mark.parametrize("cls", NUMERIC, ids=lambda c: c.msgname)
def test_parsed_values_equal_pymavlink(cls):
    rng = random.Random(1000 + cls.id)
    codec = codec_for(cls.id)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=42)
    parser = mavlink.MAVLink(None)
    for _ in range(4):
        frame = _random_message(cls, rng).pack(mav)
        ref = parser.decode(bytearray(frame))
        rec = codec.parse(frame)
        assert rec.get_type() == ref.get_type()
        assert (rec.get_srcSystem(), rec.get_srcComponent(), rec.get_seq()) == (7, 42, 0)
        for name in cls.fieldnames:
            assert getattr(rec, name) == getattr(ref, name), name
        assert rec.get_msgbuf() == frame


def test_a_flipped_bit_fails_the_crc():
    cls = mavlink.MAVLink_hil_actuator_controls_message
    frame = bytearray(cls(5, [0.5] * 16, 128, 1).pack(mavlink.MAVLink(None)))
    codec = codec_for(cls.id)
    assert codec.parse(bytes(frame)) is not None
    for i in range(1, len(frame)):
        bad = bytearray(frame)
        bad[i] ^= 0x10
        if i == 1:
            continue  # the length byte moves the CRC: the framer's job, not parse's
        assert codec.parse(bytes(bad)) is None, i


def test_text_messages_are_refused():
    with pytest.raises(ValueError, match="text"):
        MessageCodec(mavlink.MAVLink_statustext_message)


@pytest.mark.parametrize("cls", NUMERIC, ids=lambda c: c.msgname)
def test_frames_packed_from_constructor_arguments_are_pymavlinks(cls):
    """The hot senders skip the message object: its arguments alone give the same bytes."""
    rng = random.Random(2000 + cls.id)
    codec = codec_for(cls.id)
    mav = mavlink.MAVLink(None, srcSystem=rng.randint(1, 255), srcComponent=rng.randint(0, 255))
    for _ in range(4):
        msg = _random_message(cls, rng)
        args = tuple(getattr(msg, name) for name in cls.fieldnames)
        mav.seq = rng.randint(0, 255)
        assert codec.frame_args(args, mav.seq, mav.srcSystem, mav.srcComponent) == cls(*args).pack(mav)


TEXT = [cls for cls in mavlink.mavlink_map.values() if codec_for(cls.id) is None]


@pytest.mark.parametrize("cls", TEXT, ids=lambda c: c.msgname)
def test_text_messages_pack_from_arguments_as_pymavlink_does(cls):
    rng = random.Random(3000 + cls.id)
    packer = packer_for(cls.id)
    mav = mavlink.MAVLink(None, srcSystem=9, srcComponent=191)
    for _ in range(4):
        args = []
        for j, ftype in enumerate(cls.fieldtypes):
            n = cls.array_lengths[cls.orders[j]]
            if ftype == "char":  # text: up to its length, sometimes shorter (zero-padded on the wire)
                args.append(bytes(rng.randint(32, 126) for _ in range(rng.randint(0, n or 1))))
            else:
                args.append([_value(rng, ftype) for _ in range(n)] if n else _value(rng, ftype))
        mav.seq = rng.randint(0, 255)
        assert packer.frame_args(tuple(args), mav.seq, 9, 191) == cls(*args).pack(mav)
