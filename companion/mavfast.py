"""A fast MAVLink 2 codec for the few message types that cross every lockstep interval.

pymavlink spends ~6 µs packing and ~10 µs parsing one message in pure Python; at 250
intervals per simulated second with five messages each that is a third of the link's
budget. This codec packs and parses unsigned MAVLink 2 frames with one `struct.Struct`
(pymavlink's own, from its generated message class: same wire order, same CRC extra)
and the C CRC that pymavlink itself uses (fastcrc). Its frames are byte-identical to
pymavlink's, and anything it does not handle (signed frames, MAVLink 1, unknown ids,
messages with text fields) is left to pymavlink by the caller.
"""

from __future__ import annotations

import os
from collections import namedtuple
from operator import attrgetter, itemgetter

import fastcrc

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

_crc = fastcrc.crc16.mcrf4xx
_new = tuple.__new__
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


class MessageCodec:
    """Pack and parse one MAVLink message type (numeric fields only)."""

    def __init__(self, cls: type[mavlink.MAVLink_message]) -> None:
        if any(t == "char" for t in cls.fieldtypes) or "s" in cls.unpacker.format:
            raise ValueError(f"{cls.msgname} has text fields; leave it to pymavlink")
        self.cls = cls
        self.msgid = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self._id_bytes = bytes([cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16])
        # orders[j]: wire position of declared field j; lengths: element count per wire position
        wire_names = [None] * len(cls.fieldnames)
        for j, pos in enumerate(cls.orders):
            wire_names[pos] = cls.fieldnames[j]
        if len(wire_names) > 1:
            self._get_wire = attrgetter(*wire_names)
        else:
            self._get_wire = lambda m, g=attrgetter(wire_names[0]): (g(m),)
        self._wire_arrays = [n > 1 for n in cls.lengths]
        self._has_arrays = any(self._wire_arrays)
        # declared field j ← flat slice of the unpacked tuple
        starts = [sum(cls.lengths[:p]) for p in range(len(cls.lengths))]
        self._decl = [(starts[pos], cls.lengths[pos]) for pos in cls.orders]
        picks = [s for s, _ in self._decl]
        self._pick = itemgetter(*picks) if len(picks) > 1 else (lambda t, i=picks[0]: (t[i],))
        base = namedtuple(cls.msgname, [*cls.fieldnames, "raw_frame"])
        attrs = {"__slots__": (), "_msgname": cls.msgname, "_msgid": cls.id}
        self.record = type(cls.msgname, (FastRecord, base), attrs)

    def payload(self, msg: mavlink.MAVLink_message) -> bytes:
        vals = self._get_wire(msg)
        if self._has_arrays:
            flat: list = []
            for v, is_array in zip(vals, self._wire_arrays):
                if is_array:
                    flat.extend(v)
                else:
                    flat.append(v)
            vals = flat
        return self.struct.pack(*vals)

    def frame(self, msg: mavlink.MAVLink_message, seq: int, system: int, component: int) -> bytes:
        """The whole unsigned MAVLink 2 frame, trailing zero bytes of the payload trimmed."""
        body = self.payload(msg).rstrip(b"\0") or b"\0"
        hb = bytes((MAGIC_V2, len(body), 0, 0, seq, system, component, *self._id_bytes)) + body
        return hb + _crc(self.crc_extra, _crc(hb[1:], 0xFFFF)).to_bytes(2, "little")

    def check(self, frame: bytes) -> bool:
        """Does a whole unsigned frame of this type pass its CRC?"""
        n = frame[1]
        got = frame[HEADER_LEN + n] | (frame[HEADER_LEN + n + 1] << 8)
        return _crc(self.crc_extra, _crc(frame[1 : HEADER_LEN + n], 0xFFFF)) == got

    def parse(self, frame: bytes) -> FastRecord | None:
        """A whole unsigned frame of this type → record, or None if its CRC fails."""
        n = frame[1]
        body = frame[HEADER_LEN : HEADER_LEN + n]
        got = frame[HEADER_LEN + n] | (frame[HEADER_LEN + n + 1] << 8)
        if _crc(self.crc_extra, _crc(frame[1 : HEADER_LEN + n], 0xFFFF)) != got:
            return None
        return self.unpack(body, frame)

    def unpack(self, body: bytes, frame: bytes) -> FastRecord:
        """Payload bytes (MAVLink 1 or 2, CRC already checked) → record; `frame` is kept."""
        n = len(body)
        if n < self.size:
            body += bytes(self.size - n)
        t = self.struct.unpack(body[: self.size])
        if self._has_arrays:
            vals = [t[s] if length == 1 else list(t[s : s + length]) for s, length in self._decl]
        else:
            vals = self._pick(t)
        return _new(self.record, (*vals, frame))


_CODECS: dict[tuple[str, int], MessageCodec | None] = {}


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
