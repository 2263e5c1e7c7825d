"""A fast MAVLink 2 codec for the few message types that cross every lockstep interval.

pymavlink spends ~6 µs packing and ~10 µs parsing one message in pure Python; at 250
intervals per simulated second with five messages each that is a third of the link's
budget. This codec packs and parses unsigned MAVLink 2 frames with one `struct.Struct`
(pymavlink's own, from its generated message class: same wire order, same CRC extra)
and the C CRC that pymavlink itself uses (fastcrc). Its frames are byte-identical to
pymavlink's, and anything it does not handle (signed frames, MAVLink 1, unknown ids,
messages with text fields) is left to pymavlink by the caller.

The hot senders skip the pymavlink message object altogether: `frame_args` packs the
arguments its constructor would take (declared order, arrays as sequences), so a value
goes to the wire exactly as `cls(*args).pack(mav)` would send it. That holds for text
fields too (pymavlink packs the bytes it was given), so `packer_for` also serves
messages such as NAMED_VALUE_FLOAT, for packing only.
"""

from __future__ import annotations

import os
import struct
from collections import namedtuple

import fastcrc

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

_crc = fastcrc.crc16.mcrf4xx
_new = tuple.__new__
_header = struct.Struct("<BBBBBB3s").pack  # after the magic: len, incompat, compat, seq, sys, comp, msgid
_crc_bytes = struct.Struct("<H").pack
MAGIC_V2 = 0xFD
HEADER_LEN = 10
IFLAG_SIGNED = 0x01


class FastRecord:
    """Mixin for decoded records: the pymavlink message methods consumers use."""

    __slots__ = ()
    _msgname = ""  # underscored: messages have fields called "id"
    _msgid = -1

    def get_type(self) -> str:
        return self._msgname

    def get_msgId(self) -> int:
        return self._msgid

    def get_msgbuf(self) -> bytes:
        return self.raw_frame

    def get_srcSystem(self) -> int:
        f = self.raw_frame
        return f[5] if f[0] == MAGIC_V2 else f[3]  # MAVLink 1: magic, len, seq, sys, comp, id

    def get_srcComponent(self) -> int:
        f = self.raw_frame
        return f[6] if f[0] == MAGIC_V2 else f[4]

    def get_seq(self) -> int:
        f = self.raw_frame
        return f[4] if f[0] == MAGIC_V2 else f[2]


def _generated(name: str, params: list[str], expr: str, env: dict, body: str = ""):
    """A small function built from the message's layout (as namedtuple builds its
    classes): one call that puts fields in wire order and back, instead of a Python loop
    per field. Only argument names and integer indices go into the source."""
    src = f"def {name}({', '.join(params)}):\n{body}    return {expr}\n"
    ns: dict = {}
    exec(compile(src, f"<mavfast {name}>", "exec"), env, ns)
    return ns[name]


class MessageCodec:
    """Pack and parse one MAVLink message type (numeric fields only; with `pack_only`,
    any type, through `frame_args` alone)."""

    def __init__(self, cls: type[mavlink.MAVLink_message], pack_only: bool = False) -> None:
        text = any(t == "char" for t in cls.fieldtypes) or "s" in cls.unpacker.format
        if text and not pack_only:
            raise ValueError(f"{cls.msgname} has text fields; leave it to pymavlink")
        self.cls = cls
        self.name = cls.msgname
        self.msgid = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self._pad = bytes(self.size)
        self._id_bytes = bytes([cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16])
        nf = len(cls.fieldnames)
        # cls.orders[j]: wire position of declared field j; cls.lengths: element count per wire position
        declared_at = [0] * nf
        for j, pos in enumerate(cls.orders):
            declared_at[pos] = j
        starts = [sum(cls.lengths[:p]) for p in range(nf)]
        params = [f"a{j}" for j in range(nf)]
        # declared-order arguments → payload bytes (an array argument is spread in place)
        wire_args = [f"*a{j}" if cls.lengths[pos] > 1 else f"a{j}" for pos, j in enumerate(declared_at)]
        self.pack_args = _generated("pack", params, f"_pack({', '.join(wire_args)})", {"_pack": self.struct.pack})
        # frame_args(args, seq, system, component): the whole frame of cls(*args), in one call
        from_args = [f"*a[{j}]" if cls.lengths[pos] > 1 else f"a[{j}]" for pos, j in enumerate(declared_at)]
        env = {"_pack": self.struct.pack, "_header": _header, "_id": self._id_bytes, "_crc": _crc,
               "_crc_bytes": _crc_bytes, "_extra": self.crc_extra}  # fmt: skip
        self.frame_args = _generated(
            "frame_args",
            ["a", "seq", "system", "component"],
            'b"\\xfd" + h + _crc_bytes(_crc(h + _extra))',
            env,
            f"    p = _pack({', '.join(from_args)}).rstrip(b'\\0') or b'\\0'\n"
            "    h = _header(len(p), 0, 0, seq, system, component, _id) + p\n",
        )
        if pack_only:
            return  # pymavlink decodes text its own way: no records here
        # unpacked wire tuple t and the frame → record (declared order; arrays as lists, as pymavlink gives them)
        picks = []
        for pos in cls.orders:
            s, n = starts[pos], cls.lengths[pos]
            picks.append(f"list(t[{s}:{s + n}])" if n > 1 else f"t[{s}]")
        base = namedtuple(cls.msgname, [*cls.fieldnames, "raw_frame"])
        attrs = {"__slots__": (), "_msgname": cls.msgname, "_msgid": cls.id}
        self.record = type(cls.msgname, (FastRecord, base), attrs)
        # payload bytes (MAVLink 2 trims trailing zeros: padded back) and the frame → record
        pad = ("    n = len(b)\n"
               "    if n != _size:\n"
               "        b = b + _pad[n:] if n < _size else b[:_size]\n"
               "    t = _unpack(b)\n")  # fmt: skip
        env = {"_new": _new, "_rec": self.record, "_size": self.size, "_pad": self._pad, "_unpack": self.struct.unpack}
        self.unpack = _generated("unpack", ["b", "f"], f"_new(_rec, ({', '.join(picks)}, f))", env, pad)
        self._declared = _generated("declared", ["m"], f"({', '.join(f'm.{n}' for n in cls.fieldnames)},)", {})

    def payload(self, msg: mavlink.MAVLink_message) -> bytes:
        return self.pack_args(*self._declared(msg))

    def _finish(self, payload: bytes, seq: int, system: int, component: int) -> bytes:
        body = payload.rstrip(b"\0") or b"\0"
        hb = _header(len(body), 0, 0, seq, system, component, self._id_bytes) + body
        return b"\xfd" + hb + _crc_bytes(_crc(hb + self.crc_extra))

    def frame(self, msg: mavlink.MAVLink_message, seq: int, system: int, component: int) -> bytes:
        """The whole unsigned MAVLink 2 frame, trailing zero bytes of the payload trimmed."""
        return self._finish(self.pack_args(*self._declared(msg)), seq, system, component)

    # frame_args(args, seq, system, component): the frame of `cls(*args)` without building
    # it, args in the constructor's order (built per type in __init__)

    def check(self, frame: bytes) -> bool:
        """Does a whole unsigned frame of this type pass its CRC?"""
        end = HEADER_LEN + frame[1]
        return _crc(frame[1:end] + self.crc_extra) == frame[end] | (frame[end + 1] << 8)

    def parse(self, frame: bytes) -> FastRecord | None:
        """A whole unsigned frame of this type → record, or None if its CRC fails."""
        end = HEADER_LEN + frame[1]
        if _crc(frame[1:end] + self.crc_extra) != frame[end] | (frame[end + 1] << 8):
            return None
        return self.unpack(frame[HEADER_LEN:end], frame)

    # unpack(body, frame): payload bytes (MAVLink 1 or 2, CRC already checked) → record,
    # `frame` kept with it (built per type in __init__)


_CODECS: dict[tuple[str, int], MessageCodec | None] = {}
_PACKERS: dict[int, MessageCodec] = {}


def packer_for(msgid: int) -> MessageCodec:
    """A codec of the common dialect that only packs (`frame_args`), for any message,
    text fields included."""
    c = _PACKERS.get(msgid)
    if c is None:
        c = _PACKERS[msgid] = MessageCodec(mavlink.mavlink_map[msgid], pack_only=True)
    return c


def codec_for(msgid: int, dialect=mavlink) -> MessageCodec | None:
    """The codec for a message id of a pymavlink dialect module (common by default),
    built on first use; None where pymavlink must do it."""
    key = (dialect.__name__, msgid)
    c = _CODECS.get(key)
    if c is None and key not in _CODECS:
        cls = dialect.mavlink_map.get(msgid)
        try:
            c = MessageCodec(cls) if cls is not None else None
        except ValueError:
            c = None
        _CODECS[key] = c
    return c
