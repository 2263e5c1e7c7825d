"""A MAVLink 2 endpoint on a UDP socket: encode/decode (the fast codec for the hot
numeric messages, pymavlink for the rest), count what crosses, record both directions
to a tlog. Translation only; no control logic here."""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.mavfast import codec_for  # noqa: E402
from companion.tlog import TlogWriter  # noqa: E402


@dataclass
class LinkStats:
    rx_packets: int = 0
    tx_packets: int = 0
    rx_bad: int = 0  # undecodable bytes / bad CRC
    rx_by_type: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"rx_packets": self.rx_packets, "tx_packets": self.tx_packets, "rx_bad": self.rx_bad,
                "rx_by_type": dict(sorted(self.rx_by_type.items()))}  # fmt: skip


class UdpEndpoint:
    """One UDP socket speaking MAVLink 2 as (system, component). `bind` listens on a port;
    `peer` is where sends go (learned from the first datagram when listening)."""

    def __init__(self, system: int, component: int, bind: tuple[str, int] | None = None,
                 peer: tuple[str, int] | None = None, tlog: TlogWriter | None = None) -> None:  # fmt: skip
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if bind is not None:
            self.sock.bind(bind)
        self.peer = peer
        self.tlog = tlog
        self.stats = LinkStats()
        # message ids parsed by the fast codec into records (attribute access, get_type())
        self.fast_ids: frozenset[int] = frozenset()
        # message ids this endpoint CRC-checks, counts and records but does not decode
        self.skip_ids: frozenset[int] = frozenset()
        # lockstep peers answer within microseconds: poll this long before sleeping in the
        # kernel, which saves the wake-up latency twice per interval (0: always block)
        self.spin_s = 0.0
        self._timeout: float | None = -1.0  # the socket's timeout as last set (-1: unknown)
        self.record_unsent = False

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _frames(self, msgs) -> list[bytes]:
        """Encode, each with the next sequence number: the fast codec where it applies
        (byte-identical), pymavlink for text fields and signed links."""
        mav = self.mav
        fast = not mav.signing.sign_outgoing
        bufs = []
        for m in msgs:
            c = codec_for(m.get_msgId()) if fast else None
            bufs.append(c.frame(m, mav.seq, mav.srcSystem, mav.srcComponent) if c else m.pack(mav))
            mav.seq = (mav.seq + 1) & 0xFF
        self.stats.tx_packets += len(bufs)
        if self.tlog is not None:
            self.tlog.write_many(bufs)
        return bufs

    def send(self, *msgs: mavlink.MAVLink_message) -> None:
        """Send the messages in one datagram (a lockstep batch costs one wake-up, not five).
        With no peer they are dropped, or only recorded where `record_unsent` is set (a
        session's debug values belong in its tlog even when no ground station listens)."""
        if self.peer is None:
            if self.record_unsent and self.tlog is not None:
                self._frames(msgs)
                self.stats.tx_packets -= len(msgs)  # recorded, not sent
            return
        self.sock.sendto(b"".join(self._frames(msgs)), self.peer)

    def recv(self, timeout_s: float | None) -> list:
        """Messages from the next datagram (empty on timeout). Learns the peer if unset."""
        data = None
        sock = self.sock
        if self.spin_s > 0.0 and timeout_s:
            if self._timeout != 0.0:  # each mode change is a system call: only when it changes
                sock.setblocking(False)
                self._timeout = 0.0
            end = time.perf_counter() + min(self.spin_s, timeout_s)
            while True:
                try:
                    data, addr = sock.recvfrom(65535)
                    break
                except BlockingIOError:
                    if time.perf_counter() > end:
                        break
        if data is None:
            if self._timeout != timeout_s:
                sock.settimeout(timeout_s)
                self._timeout = timeout_s
            try:
                data, addr = sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                return []
        if self.peer is None:
            self.peer = addr
        return self._ingest(data)

    def _ingest(self, data: bytes) -> list:
        """Frame, check, count and record one datagram, in arrival order. Whole unsigned
        MAVLink 2 frames of `fast_ids` are parsed by the fast codec and of `skip_ids` only
        CRC-checked; everything else (and anything not a clean run of frames) goes to
        pymavlink."""
        out: list = []
        recorded: list[bytes] = []
        stats = self.stats
        by_type = stats.rx_by_type
        fast_ids, skip_ids = self.fast_ids, self.skip_ids
        plain = self.mav.signing.secret_key is None  # a signing link checks every frame in pymavlink
        i, n = 0, len(data)
        while plain and (fast_ids or skip_ids) and i + 12 <= n and data[i] == 0xFD and not data[i + 2] & 1:
            size = 12 + data[i + 1]
            if i + size > n:
                break
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            frame = data[i : i + size]
            i += size
            c = codec_for(msgid) if (msgid in fast_ids or msgid in skip_ids) else None
            if c is None:
                out += self._parse(frame, recorded)
                continue
            if msgid in fast_ids:
                rec = c.parse(frame)
                if rec is None:
                    stats.rx_bad += 1
                    continue
                out.append(rec)
            elif not c.check(frame):
                stats.rx_bad += 1
                continue
            stats.rx_packets += 1
            name = c.cls.msgname
            by_type[name] = by_type.get(name, 0) + 1
            recorded.append(frame)
        if i < n:
            out += self._parse(data[i:] if i else data, recorded)
        if self.tlog is not None and recorded:
            self.tlog.write_many(recorded)
        return out

    def _parse(self, data: bytes, recorded: list[bytes]) -> list:
        out = []
        stats = self.stats
        by_type = stats.rx_by_type
        for msg in self.mav.parse_buffer(data) or []:
            name = msg.get_type()
            if name == "BAD_DATA":
                stats.rx_bad += 1
                continue
            stats.rx_packets += 1
            by_type[name] = by_type.get(name, 0) + 1
            out.append(msg)
            recorded.append(msg.get_msgbuf())
        return out

    def close(self) -> None:
        self.sock.close()
        if self.tlog is not None:
            self.tlog.close()


class TcpServerEndpoint(UdpEndpoint):
    """The same MAVLink endpoint over one accepted TCP connection: PX4 SITL connects to
    its simulator on TCP 4560 + instance. A byte stream, so frames may span reads; the
    pymavlink parser keeps the remainder between calls."""

    def __init__(self, system: int, component: int, bind: tuple[str, int], tlog: TlogWriter | None = None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(bind)
        self.listener.listen(1)
        self.sock = self.listener  # until a flight stack connects
        self.peer = None
        self.conn: socket.socket | None = None
        self.tlog = tlog
        self.stats = LinkStats()
        self.fast_ids = frozenset()
        self.skip_ids = frozenset()

    @property
    def port(self) -> int:
        return self.listener.getsockname()[1]

    def send(self, *msgs: mavlink.MAVLink_message) -> None:
        if self.conn is None:
            return
        self.conn.sendall(b"".join(self._frames(msgs)))

    def recv(self, timeout_s: float | None) -> list[mavlink.MAVLink_message]:
        if self.conn is None:
            self.listener.settimeout(timeout_s)
            try:
                self.conn, self.peer = self.listener.accept()
            except TimeoutError:
                return []
            self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn.settimeout(timeout_s)
        try:
            data = self.conn.recv(65536)
        except TimeoutError:
            return []
        if not data:
            raise ConnectionError("the flight stack closed the connection")
        recorded: list[bytes] = []
        out = self._parse(data, recorded)  # a byte stream: pymavlink keeps partial frames
        if self.tlog is not None and recorded:
            self.tlog.write_many(recorded)
        return out

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listener.close()
        if self.tlog is not None:
            self.tlog.close()
