"""The fast codec against pymavlink: same bytes out, same values in, for the numeric
messages of the common dialect, and CRC failures caught.

`make test` checks a deterministic sample of the message classes that still holds every
kind of field the dialect has (each type as scalar and array, base and extension field),
both id ranges and the hot lockstep messages; APF_CODEC_ALL=1 (`make test-all`) sweeps
every class."""

from __future__ import annotations

import inspect
import os
import random
import struct

import pytest

from mavio.link import mavlink
from mavio.mavfast import MessageCodec, codec_for, packer_for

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


ALL_NUMERIC = [cls for cls in mavlink.mavlink_map.values() if codec_for(cls.id) is not None]
# the messages the lockstep and offboard paths decode or pack fast: always in the sample
HOT = {mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_GPS,
       mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
       mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
       mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
       mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE}  # fmt: skip
EXTRA = 12  # seeded extra classes beyond the covering set (other lengths, orders, CRC extras)


def features(cls) -> set[tuple]:
    """What a class exercises in the codec: each field's type as scalar or array, as a base
    or an extension field (the constructor's defaulted arguments), and its id range."""
    defaulted = {n for n, p in inspect.signature(cls.__init__).parameters.items() if p.default is not p.empty}
    out = {("id", cls.id > 255), ("extensions", bool(defaulted))}
    for j, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        n = cls.array_lengths[cls.orders[j]]
        out.add((ftype, "array" if n else "scalar", "extension" if name in defaulted else "base"))
    return out


def sample(classes: list, seed: int = 15) -> list:
    """A greedy cover of every feature of `classes` (largest new share first, ties by id),
    the hot messages, and EXTRA more drawn with a fixed seed: the same list every run."""
    if os.environ.get("APF_CODEC_ALL") == "1":
        return classes
    feats = {cls.id: features(cls) for cls in classes}
    chosen = {cls.id for cls in classes if cls.id in HOT}
    left = set().union(*feats.values()) - set().union(set(), *(feats[i] for i in chosen))
    while left:
        best = max(sorted(feats), key=lambda i: len(feats[i] & left))
        chosen.add(best)
        left -= feats[best]
    rest = sorted(set(feats) - chosen)
    chosen |= set(random.Random(seed).sample(rest, min(EXTRA, len(rest))))
    return [cls for cls in classes if cls.id in chosen]


NUMERIC = sample(ALL_NUMERIC)


def test_most_of_the_dialect_is_covered():
    assert len(ALL_NUMERIC) > 150
    assert codec_for(mavlink.MAVLINK_MSG_ID_STATUSTEXT) is None  # text: pymavlink's


def test_the_sample_holds_every_kind_of_field_and_is_the_same_every_run():
    every = set().union(*(features(cls) for cls in ALL_NUMERIC))
    assert set().union(*(features(cls) for cls in NUMERIC)) == every
    assert {("float", "array", "extension"), ("uint8_t", "scalar", "extension"), ("id", True)} <= every
    assert HOT <= {cls.id for cls in NUMERIC}
    assert [cls.id for cls in sample(ALL_NUMERIC)] == [cls.id for cls in NUMERIC]
    if os.environ.get("APF_CODEC_ALL") != "1":
        assert len(NUMERIC) < len(ALL_NUMERIC) // 3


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


ALL_TEXT = [cls for cls in mavlink.mavlink_map.values() if codec_for(cls.id) is None]
TEXT = sample(ALL_TEXT)  # the same cover for the text messages (char fields of every kind)


def test_the_text_sample_holds_every_kind_of_field():
    assert set().union(*(features(cls) for cls in TEXT)) == set().union(*(features(cls) for cls in ALL_TEXT))
    assert any(ftype == "char" for ftype, *_ in set().union(*(features(cls) for cls in TEXT)))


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
