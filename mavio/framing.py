"""The common case of reading a MAVLink datagram, compiled with the fast path: a walk over
its whole unsigned MAVLink 2 frames of routed message ids from allowed senders, each
CRC-checked, counted, decoded (or only checked) and kept for the tlog. Pure: no sockets.

The endpoint (mavio.link) calls it for a datagram and handles itself whatever the walk
stops at (MAVLink 1, signed frames, other ids, junk), then walks on: the same frames are
taken, checked and counted in the same order as one loop over the datagram would."""

from __future__ import annotations

from typing import Any

import fastcrc

_crc = fastcrc.crc16.mcrf4xx


def next_magic(data: bytes, start: int) -> int:
    """Where the next frame may start (a MAVLink 2 or 1 magic byte) at or after start."""
    a = data.find(b"\xfd", start)
    b = data.find(b"\xfe", start)
    if a < 0:
        return b if b >= 0 else len(data)
    return a if b < 0 or a < b else b


def walk(data: bytes, i: int, routes: dict[int, tuple[bytes, Any, str]], allowed: set[tuple[int, int]] | None,
         by_type: dict[str, int], out: list, recorded: list[bytes]) -> tuple[int, int, int]:  # fmt: skip
    """Take the common-case frames of data from i on: routes maps a message id to (its CRC
    extra, the record maker or None to only check it, its name). A frame whose CRC fails is
    counted bad and the walk goes on at the next magic byte (its length may be what is
    wrong). → (where the walk stopped: len(data) or a frame it does not take, frames taken,
    frames bad)."""
    n = len(data)
    taken = 0
    bad = 0
    while i < n:
        if not (data[i] == 0xFD and i + 12 <= n and data[i + 2] == 0):
            break
        r = routes.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        end = i + 10 + data[i + 1]
        if r is None or end + 2 > n or (allowed is not None and (data[i + 5], data[i + 6]) not in allowed):
            break
        extra, unpack, name = r
        if _crc(data[i + 1 : end] + extra) != data[end] | (data[end + 1] << 8):
            bad += 1
            i = next_magic(data, i + 1)
            continue
        frame = data[i : end + 2]
        if unpack is not None:
            out.append(unpack(data[i + 10 : end], frame))
        taken += 1
        by_type[name] = by_type.get(name, 0) + 1
        recorded.append(frame)
        i = end + 2
    return i, taken, bad


def whole_frames(data: bytes) -> int:
    """Where the whole frames (and junk) at the start of a stream chunk end: the rest is
    the start of a frame still on its way (a TCP read cuts frames anywhere)."""
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == 0xFD:
            if i + 3 > n:
                break
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif b == 0xFE:
            if i + 2 > n:
                break
            size = 8 + data[i + 1]
        else:  # junk: the endpoint counts it and skips to the next magic byte
            i += 1
            continue
        if i + size > n:
            break
        i += size
    return i
