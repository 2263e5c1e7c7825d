"""MAVProxy-style telemetry log: each packet preceded by an 8-byte big-endian timestamp in
µs since the Unix epoch; both directions of a session go in one file."""

from __future__ import annotations

import struct
import time
from pathlib import Path

_stamp = struct.Struct(">Q").pack
BUFFER_BYTES = 1 << 16  # lockstep: one write system call per ~150 intervals, not per ~20


class TlogWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb", buffering=BUFFER_BYTES)  # noqa: SIM115 - closed in close()
        self.records = 0
        self._deferred: list[bytes] = []  # stamped records not yet written (see defer_many)

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        if t_us is None:
            t_us = time.time_ns() // 1000
        if self._deferred:
            self._flush_deferred()
        self._fh.write(_stamp(t_us) + packet)
        self.records += 1

    def write_many(self, packets: list[bytes], t_us: int | None = None) -> None:
        """Several packets that crossed together (one datagram), one timestamp."""
        if not packets:
            return
        if t_us is None:
            t_us = time.time_ns() // 1000
        ts = _stamp(t_us)
        if self._deferred:
            self._flush_deferred()
        self._fh.write(ts + ts.join(packets))  # each packet after its timestamp
        self.records += len(packets)

    def defer_many(self, packets: list[bytes]) -> None:
        """`write_many`, stamped now but written with the next write (or at close): a
        lockstep peer records what it received after it has sent its answer, off the
        round trip; the file holds the same records in the same order."""
        if packets:
            ts = _stamp(time.time_ns() // 1000)
            self._deferred.append(ts + ts.join(packets))
            self.records += len(packets)

    def _flush_deferred(self) -> None:
        self._fh.write(b"".join(self._deferred))
        self._deferred.clear()

    def close(self) -> None:
        if not self._fh.closed:
            if self._deferred:
                self._flush_deferred()
            self._fh.flush()
            self._fh.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
