"""Seeded hostile datagrams for MAVLink inputs: random bytes, bad CRCs, truncated and
wrong-length frames, unknown message ids, oversized datagrams, MAVLink 1 among 2, and
well-formed packets whose values are absurd (NaN, ±inf, 1e30, times from the future).
Every kind is deterministic for a seed, so a failure reproduces."""

from __future__ import annotations

import math
import os
import random

import fastcrc

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

_crc = fastcrc.crc16.mcrf4xx
ABSURD = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38)
KINDS = ("random", "bad_crc", "truncated", "wrong_length", "unknown_id", "oversized", "mavlink1", "absurd",
         "concatenated")  # fmt: skip


def _v2(msgid: int, payload: bytes, seq: int, sysid: int, comp: int, crc_extra: int) -> bytes:
    head = bytes((0xFD, len(payload), 0, 0, seq & 0xFF, sysid, comp, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
    crc = _crc(bytes([crc_extra]), _crc(head[1:] + payload, 0xFFFF))
    return head + payload + crc.to_bytes(2, "little")


def _absurd_message(rng: random.Random, sysid: int, comp: int):
    a = lambda: rng.choice(ABSURD)  # noqa: E731
    kind = rng.randrange(5)
    if kind == 0:
        return mavlink.MAVLink_local_position_ned_message(rng.randrange(2**32), a(), a(), a(), a(), a(), a())
    if kind == 1:
        return mavlink.MAVLink_attitude_quaternion_message(rng.randrange(2**32), a(), a(), a(), a(), a(), a(), a(),
                                                           [0.0] * 4)  # fmt: skip
    if kind == 2:
        return mavlink.MAVLink_hil_actuator_controls_message(rng.randrange(2**63), [a() for _ in range(16)], 128, 1)
    if kind == 3:  # plausible controls, time far in the future
        return mavlink.MAVLink_hil_actuator_controls_message(2**62 + rng.randrange(2**40), [0.5] * 16, 128, 1)
    return mavlink.MAVLink_hil_state_quaternion_message(
        rng.randrange(2**63), [a(), a(), a(), a()], a(), a(), a(), rng.randrange(-(2**31), 2**31),
        rng.randrange(-(2**31), 2**31), rng.randrange(-(2**31), 2**31), 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


class Fuzzer:
    """fuzzer.next() → (kind, datagram); `sysid`/`comp` are what the packets claim to be."""

    def __init__(self, seed: int = 1, sysid: int = 1, comp: int = 1) -> None:
        self.rng = random.Random(seed)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)
        self.sysid, self.comp = sysid, comp
        self.counts = dict.fromkeys(KINDS, 0)

    def _valid(self) -> bytes:
        m = _absurd_message(self.rng, self.sysid, self.comp)
        self.mav.seq = self.rng.randrange(256)
        return m.pack(self.mav)

    def next(self) -> tuple[str, bytes]:
        rng = self.rng
        kind = KINDS[rng.randrange(len(KINDS))]
        self.counts[kind] += 1
        if kind == "random":
            data = rng.randbytes(rng.randrange(0, 300))
        elif kind == "bad_crc":
            b = bytearray(self._valid())
            b[rng.randrange(10, len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        elif kind == "truncated":
            b = self._valid()
            data = b[: rng.randrange(1, len(b))]
        elif kind == "wrong_length":
            b = bytearray(self._valid())
            b[1] = (b[1] + rng.randrange(1, 255)) & 0xFF
            data = bytes(b)
        elif kind == "unknown_id":
            data = _v2(rng.randrange(60000, 2**24), rng.randbytes(rng.randrange(1, 60)), rng.randrange(256),
                       self.sysid, self.comp, rng.randrange(256))  # fmt: skip
        elif kind == "oversized":
            data = rng.randbytes(rng.randrange(9000, 60000))
        elif kind == "mavlink1":
            m = _absurd_message(rng, self.sysid, self.comp)
            v1 = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.comp)
            try:
                data = m.pack(v1, force_mavlink1=True)
            except Exception:  # ids above 255 have no MAVLink 1 form
                data = rng.randbytes(40)
        elif kind == "absurd":
            data = self._valid()
        else:
            parts = [self._valid(), rng.randbytes(rng.randrange(1, 20)), self._valid()[: rng.randrange(1, 30)]]
            rng.shuffle(parts)
            data = b"".join(parts)
        return kind, data
