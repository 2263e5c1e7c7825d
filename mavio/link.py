"""A MAVLink 2 endpoint on a UDP socket: encode/decode (the fast codec for the hot
numeric messages, pymavlink for the rest), count what crosses, record both directions
to a tlog. Translation only; no control logic here."""

from __future__ import annotations

import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
import fastcrc  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavio.framing import next_magic, whole_frames  # noqa: E402
from mavio.framing import walk as _walk  # noqa: E402
from mavio.mavfast import MessageCodec, codec_for  # noqa: E402
from mavio.tlog import TlogWriter  # noqa: E402

_crc = fastcrc.crc16.mcrf4xx
RCVBUF_BYTES = 4 << 20  # the kernel caps it at net.core.rmem_max
_NO_ROUTE: dict = {}
_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)  # where it is missing (Windows), poll said ready
_perf = time.perf_counter
_yield = getattr(os, "sched_yield", lambda: None)  # Windows has none
# A yield that took longer than BUSY_YIELD_S gave the core away: either to other jobs on a
# shared machine, where spinning hands the round trip to the scheduler (measured at load 9
# on 2 cores: 3.6 ms a yield, three quarters of the companion's wall time), or to the
# hypervisor (steal: on a 2-core VM at 12-24 % steal, about 240 late yields in 7 s, median
# 0.3 ms, some of 3-6 ms), where blocking gives nothing back. The kernel tells the two
# apart: time this thread waited on the run queue (schedstat's run_delay) grows with the
# first and not the second (measured: a competitor pinned to the core, 992 of 998 ms of
# late yields; alone, 0.1 of 25 ms). That time goes into a leaky bucket draining at
# SPIN_LOST_SHARE of the wall time; once over SPIN_LOST_LIMIT_S the endpoint blocks in
# poll(2) for SPIN_BACKOFF_S (a woken sleeper gets the core back at once) before it tries
# spinning again. (Backing off at the first late yield blocked the companion through 8 of
# 8.4 s of a lockstep flight on that VM and halved its speed.) Without schedstat, the late
# time itself is counted.
BUSY_YIELD_S = 50e-6
SPIN_LOST_SHARE = 0.1
SPIN_LOST_LIMIT_S = 0.02
SPIN_BACKOFF_S = 1.0
TCP_SEND_TIMEOUT_S = 5  # s a send to a TCP peer may block (see TcpServerEndpoint._accepted)


class _RunDelay:
    """s the calling thread has waited on a run queue (Linux /proc/thread-self/schedstat),
    read without a new file object each time; None where the kernel does not say."""

    def __init__(self) -> None:
        self._fds: dict[int, int | None] = {}

    def __call__(self) -> float | None:
        tid = threading.get_ident()
        fd = self._fds.get(tid, -1)
        if fd == -1:
            if len(self._fds) >= 64:  # threads come and go: their files are not kept forever
                self.close()
            try:
                fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            except (OSError, AttributeError):
                fd = None
            self._fds[tid] = fd
        if fd is None:
            return None
        try:
            return int(os.pread(fd, 128, 0).split()[1]) * 1e-9
        except (OSError, ValueError, IndexError):  # e.g. a thread that ended, its id taken by this one
            os.close(fd)
            del self._fds[tid]
            return None

    def close(self) -> None:
        for fd in self._fds.values():
            if fd is not None:
                os.close(fd)
        self._fds.clear()


_run_delay = _RunDelay()


@dataclass
class LinkStats:
    """What crossed a link, and every reason something that arrived was not used."""

    rx_packets: int = 0
    tx_packets: int = 0
    rx_datagrams: int = 0
    rx_bad: int = 0  # undecodable bytes, bad CRC, wrong length
    rx_unknown: int = 0  # valid framing, message id not in the dialect
    rx_foreign: int = 0  # from an address or system/component that is not the peer
    rx_sig_rejected: int = 0  # unsigned, wrongly signed or replayed on a signing link
    rx_rejected: int = 0  # decoded, but a value is NaN, infinite or out of range (see rejected_by)
    rx_stale: int = 0  # older than what was already used (reordered or duplicated)
    rx_by_type: dict[str, int] = field(default_factory=dict)
    rejected_by: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        self.rx_rejected += 1
        self.rejected_by[reason] = self.rejected_by.get(reason, 0) + 1

    def as_dict(self) -> dict:
        return {"rx_packets": self.rx_packets, "tx_packets": self.tx_packets, "rx_datagrams": self.rx_datagrams,
                "rx_bad": self.rx_bad, "rx_unknown": self.rx_unknown, "rx_foreign": self.rx_foreign,
                "rx_sig_rejected": self.rx_sig_rejected, "rx_rejected": self.rx_rejected,
                "rx_stale": self.rx_stale, "rejected_by": dict(sorted(self.rejected_by.items())),
                "rx_by_type": dict(sorted(self.rx_by_type.items()))}  # fmt: skip


class SigningError(ValueError):
    """A signing key that cannot be used (one line, names the file)."""


def load_signing_key(path: str | os.PathLike) -> bytes:
    """A 32-byte MAVLink 2 secret key from a file only its owner can read: 64 hex digits,
    or any passphrase (hashed with SHA-256, as MAVProxy's `signing setup` does)."""
    import hashlib
    import stat

    try:
        st = os.stat(path)
    except OSError as e:
        raise SigningError(f"signing key {path}: cannot read: {e.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        mode = stat.S_IMODE(st.st_mode)
        raise SigningError(f"signing key {path}: readable by others (mode {mode:04o}); chmod 600 it")
    try:
        text = open(path, "rb").read().strip()  # noqa: SIM115
    except OSError as e:
        raise SigningError(f"signing key {path}: cannot read: {e.strerror}") from None
    if not text:
        raise SigningError(f"signing key {path}: empty")
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode())
    except ValueError:
        pass
    return hashlib.sha256(text).digest()


def _poller(sock: socket.socket):
    """wait(timeout_ms) → a non-empty list once a datagram is waiting (None: no time limit)."""
    if hasattr(select, "poll"):
        p = select.poll()
        p.register(sock, select.POLLIN)
        return p.poll

    def wait(timeout_ms: float | None) -> list:  # no poll(2) (Windows): select, in seconds
        return select.select((sock,), (), (), None if timeout_ms is None else timeout_ms * 1e-3)[0]

    return wait


class UdpEndpoint:
    """One UDP socket speaking MAVLink 2 as (system, component). `bind` listens on a port;
    `peer` is where sends go (learned from the first datagram when listening)."""

    def __init__(self, system: int, component: int, bind: tuple[str, int] | None = None,
                 peer: tuple[str, int] | None = None, tlog: TlogWriter | None = None) -> None:  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # room for bursts (a flood of junk must not push real batches out of the queue)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        if bind is not None:
            self.sock.bind(bind)
        # recv waits in poll(2), then reads without blocking: two system calls, and no socket
        # timeout to set (a timeout makes every read poll first); sends block as ever
        self._poll = _poller(self.sock)
        self._init_link(system, component, peer, tlog)

    def _init_link(self, system: int, component: int, peer: tuple[str, int] | None, tlog: TlogWriter | None) -> None:
        """What every endpoint holds beside its socket (the TCP endpoint shares it)."""
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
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
        self.spin_backoffs = 0  # times late yields switched the spin off for SPIN_BACKOFF_S
        self._spin_resume = 0.0
        self._lost_s = 0.0  # the late yields' bucket (see SPIN_LOST_SHARE) and when it was last drained
        self._lost_at = 0.0
        self._queued_s: float | None = None  # run_delay at the last late yield
        self.record_unsent = False
        # who belongs: once the peer is known, datagrams from other addresses are dropped;
        # messages from (system, component) pairs outside `allowed` are dropped (None: any)
        self.lock_peer = True
        self.allowed: set[tuple[int, int]] | None = None
        self.peer_types: set[str] | None = None  # message types that may introduce a peer (None: any)
        self.signing = False
        self.max_datagram = 16384
        self._route_key = None
        self._route: dict = {}
        self._route_fast: dict = {}

    def setup_signing(self, key: bytes, link_id: int = 0) -> None:
        """MAVLink 2 signing on this link: sign what is sent; accept only packets signed with
        this key and newer than the last one seen from their stream (pymavlink's checks)."""
        self.mav.signing.secret_key = key
        self.mav.signing.link_id = link_id
        self.mav.signing.sign_outgoing = True
        self.mav.signing.allow_unsigned_callback = None
        # pymavlink's initial timestamp: 10 µs units since 2015-01-01, from the wall clock
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, int((time.time() - 1420070400) * 1e5))
        self.signing = True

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
        return bufs

    def _frames_args(self, items) -> list[bytes]:
        """`_frames` of (codec, constructor arguments) pairs, without message objects on an
        unsigned link (a signed one builds them: pymavlink signs)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self._frames([c.cls(*args) for c, args in items])
        seq, system, component = mav.seq, mav.srcSystem, mav.srcComponent
        bufs = []
        for c, args in items:
            bufs.append(c.frame_args(args, seq, system, component))
            seq = (seq + 1) & 0xFF
        mav.seq = seq
        self.stats.tx_packets += len(bufs)
        return bufs

    def send(self, *msgs: mavlink.MAVLink_message) -> None:
        """Send the messages in one datagram (a lockstep batch costs one wake-up, not five).
        With no peer they are dropped, or only recorded where `record_unsent` is set (a
        session's debug values belong in its tlog even when no ground station listens)."""
        if self.peer is None:
            if self.record_unsent and self.tlog is not None:
                self.tlog.write_many(self._frames(msgs))
                self.stats.tx_packets -= len(msgs)  # recorded, not sent
            return
        bufs = self._frames(msgs)
        self.sock.sendto(b"".join(bufs), self.peer)
        if self.tlog is not None:  # recorded after the send: off a lockstep peer's round trip
            self.tlog.write_many(bufs)

    def send_args(self, *items: tuple[MessageCodec, tuple]) -> None:
        """`send` for the hot messages, given as (codec, the arguments of its message
        class): the same bytes, without building pymavlink message objects."""
        if self.peer is None:
            if self.record_unsent and self.tlog is not None:
                self.tlog.write_many(self._frames_args(items))
                self.stats.tx_packets -= len(items)
            return
        bufs = self._frames_args(items)
        self.sock.sendto(b"".join(bufs), self.peer)
        if self.tlog is not None:
            self.tlog.write_many(bufs)

    def _readable(self, poll, timeout_s: float | None) -> bool:
        """Wait until `poll` (the socket's poller) says a read will not block: the spin
        (spin_s, its back-off) and then poll(2); False on timeout."""
        if poll(0):
            return True
        if timeout_s is not None and timeout_s <= 0.0:
            return False
        if self.spin_s > 0.0 and timeout_s and (now := _perf()) >= self._spin_resume:
            end = now + min(self.spin_s, timeout_s)
            while (now := _perf()) <= end:
                _yield()  # a peer sharing this core runs now (on a free core this returns at once)
                if poll(0):
                    return True
                if (late := _perf() - now) > BUSY_YIELD_S and self._late_yield(now, late):
                    break  # … or other jobs did, too often: block for a while
        return bool(poll(None if timeout_s is None else timeout_s * 1e3))

    def recv(self, timeout_s: float | None) -> list:
        """Messages from the next datagram (empty on timeout). Learns the peer if unset."""
        if not self._readable(self._poll, timeout_s):
            return []
        try:
            data, addr = self.sock.recvfrom(65535, _DONTWAIT)
        except BlockingIOError:  # nothing after all (a datagram with a bad checksum is dropped late)
            return []
        stats = self.stats
        stats.rx_datagrams += 1
        if self.peer is None:
            out = self._ingest(data)
            types = self.peer_types
            if types is not None:  # only an introduction (e.g. a HEARTBEAT) makes a peer
                out = [m for m in out if m.get_type() in types]
            if out:  # the peer is whoever first sends such a valid message from an allowed sender
                self.peer = addr
            return out
        if self.lock_peer and addr != self.peer:
            stats.rx_foreign += 1
            return []
        return self._ingest(data)

    def _late_yield(self, now: float, late: float) -> bool:
        """A yield came back `late` s after `now`: what other jobs took of the time since the
        last one into the bucket; True (and the spin off for SPIN_BACKOFF_S) once it is over its limit."""
        back = now + late
        queued = _run_delay()
        if queued is not None:  # only what other jobs took counts (see BUSY_YIELD_S); the first sets the base
            late = max(queued - self._queued_s, 0.0) if self._queued_s is not None else 0.0
            self._queued_s = queued
        lost = max(self._lost_s - (now - self._lost_at) * SPIN_LOST_SHARE, 0.0) + late
        self._lost_at = back
        if lost <= SPIN_LOST_LIMIT_S:
            self._lost_s = lost
            return False
        self._lost_s = 0.0
        self._spin_resume = now + SPIN_BACKOFF_S
        self.spin_backoffs += 1
        return True

    def _ingest(self, data: bytes) -> list:
        """Frame, check, count and record one datagram, in arrival order. A datagram stands
        alone: it is split into MAVLink 1/2 frames at their magic bytes, junk between them
        skipped and counted. Unsigned frames of `fast_ids` go to the fast codec, of
        `skip_ids` are only CRC-checked; any other frame is CRC-checked here and decoded by
        pymavlink (which also checks signatures on a signing link)."""
        out: list = []
        recorded: list[bytes] = []
        stats = self.stats
        n = len(data)
        if n > self.max_datagram:
            stats.rx_bad += 1  # no MAVLink sender batches this much
            return out
        by_type = stats.rx_by_type
        if self._route_key != (self.fast_ids, self.skip_ids):
            self._build_routes()
        fast = self._route_fast if not self.signing else _NO_ROUTE
        allowed = self.allowed
        fast_ok = 0
        i = 0
        while i < n:
            # the common case, compiled (mavio.framing): whole unsigned MAVLink 2 frames of a
            # routed id from an allowed sender; whatever it stops at, _ingest_other
            i, taken, bad = _walk(data, i, fast, allowed, by_type, out, recorded)
            fast_ok += taken
            stats.rx_bad += bad
            if i < n:
                i = self._ingest_other(data, i, out, recorded)
        stats.rx_packets += fast_ok
        if self.tlog is not None and recorded:
            # written with the next record (our answer, sent first), in this order: see defer_many
            self.tlog.defer_many(recorded)
        return out

    def _build_routes(self) -> None:
        """msgid → (codec, decode?) for the fast path, and for its common case (CRC extra,
        the record maker or None to only check, name); rebuilt when fast_ids or skip_ids change."""
        key = (self.fast_ids, self.skip_ids)
        self._route = {m: (codec_for(m), m in key[0]) for m in key[0] | key[1] if codec_for(m) is not None}
        self._route_fast = {m: (c.crc_extra, c.unpack if d else None, c.name) for m, (c, d) in self._route.items()}
        self._route_key = key

    def _ingest_other(self, data: bytes, i: int, out: list, recorded: list[bytes]) -> int:
        """The frame (or junk) at data[i] that is not the common case: delimited, its sender
        checked, then the fast codec (routed MAVLink 2 ids) or pymavlink. Returns where to go on."""
        stats = self.stats
        n = len(data)
        b0 = data[i]
        if b0 == 0xFD:
            if i + 12 > n:
                stats.rx_bad += 1
                return n
            flags = data[i + 2]
            size = 12 + data[i + 1] + (13 if flags & 1 else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif b0 == 0xFE:
            if i + 8 > n:
                stats.rx_bad += 1
                return n
            flags, size, msgid = 0, 8 + data[i + 1], data[i + 5]
        else:
            stats.rx_bad += 1
            return self._next_magic(data, i + 1)
        if i + size > n or flags & 0xFE:
            stats.rx_bad += 1
            return self._next_magic(data, i + 1)
        allowed = self.allowed
        if allowed is not None:
            sender = (data[i + 5], data[i + 6]) if b0 == 0xFD else (data[i + 3], data[i + 4])
            if sender not in allowed:  # not decoded at all (the CRC is not even checked)
                stats.rx_foreign += 1
                return i + size
        frame = data[i : i + size]
        r = (self._route if not self.signing else _NO_ROUTE).get(msgid) if b0 == 0xFD else None
        if r is not None:
            return self._ingest_routed(r, data, i, frame, out, recorded)
        cls = mavlink.mavlink_map.get(msgid)
        if cls is not None and not flags & 1:
            hdr = 10 if b0 == 0xFD else 6
            body_end = hdr + data[i + 1]
            got = frame[body_end] | (frame[body_end + 1] << 8)
            if _crc(bytes([cls.crc_extra]), _crc(frame[1:body_end], 0xFFFF)) != got:
                stats.rx_bad += 1
                return self._next_magic(data, i + 1)
        m = self._decode_one(frame, recorded)
        if m is not None:
            out.append(m)
        return i + size

    def _ingest_routed(self, r: tuple, data: bytes, i: int, frame: bytes, out: list, recorded: list[bytes]) -> int:
        """A delimited frame of a routed id through its codec: parsed (fast_ids) or only checked (skip_ids)."""
        stats = self.stats
        c, decode = r
        if decode:
            rec = c.parse(frame)
            ok = rec is not None
        else:
            rec, ok = None, c.check(frame)
        if not ok:
            stats.rx_bad += 1
            return self._next_magic(data, i + 1)  # the length may be what is wrong
        if rec is not None:
            out.append(rec)
        stats.rx_packets += 1
        name = c.name
        stats.rx_by_type[name] = stats.rx_by_type.get(name, 0) + 1
        recorded.append(frame)
        return i + len(frame)

    _next_magic = staticmethod(next_magic)

    def _decode_one(self, frame: bytes, recorded: list[bytes]):
        """One delimited frame through pymavlink (signature checks, unknown ids)."""
        stats = self.stats
        try:
            msg = self.mav.decode(bytearray(frame))
        except mavlink.MAVError as e:
            if "signature" in str(e).lower():
                stats.rx_sig_rejected += 1
            else:
                stats.rx_bad += 1
            return None
        except Exception:  # pymavlink fails in other ways on some malformed frames
            stats.rx_bad += 1
            return None
        name = msg.get_type()
        if name.startswith("UNKNOWN_"):
            stats.rx_unknown += 1
            recorded.append(frame)
            return None
        stats.rx_packets += 1
        stats.rx_by_type[name] = stats.rx_by_type.get(name, 0) + 1
        recorded.append(frame)
        return msg

    def close(self) -> None:
        self.sock.close()
        if self.tlog is not None:
            self.tlog.close()


class TcpServerEndpoint(UdpEndpoint):
    """The same MAVLink endpoint over one accepted TCP connection: PX4 SITL connects to
    its simulator on TCP 4560 + instance. A byte stream, so frames may span reads: the
    whole frames of each read go through the datagram path (`_ingest`: the fast codec,
    the same checks and counts), a frame cut by the read waits for the next."""

    def __init__(self, system: int, component: int, bind: tuple[str, int], tlog: TlogWriter | None = None) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(bind)
        self.listener.listen(1)
        self.sock = self.listener  # until a flight stack connects
        self.conn: socket.socket | None = None
        self._conn_poll = None
        self._init_link(system, component, None, tlog)
        self.max_datagram = 1 << 17  # one read (64 KiB) and a cut frame before it
        self._rest = b""  # the start of a frame the last read cut

    @property
    def port(self) -> int:
        return self.listener.getsockname()[1]

    def _accepted(self, conn: socket.socket) -> None:
        """The connection reads through poll(2) and a non-blocking recv (no socket timeout:
        with one, every send and read polls first); a send that cannot go on for
        TCP_SEND_TIMEOUT_S (a peer that stopped reading) fails instead of hanging."""
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(None)
        try:
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", TCP_SEND_TIMEOUT_S, 0))
        except (OSError, AttributeError, struct.error):
            pass
        self.conn = conn
        self._conn_poll = _poller(conn)

    _whole = staticmethod(whole_frames)

    def send(self, *msgs: mavlink.MAVLink_message) -> None:
        if self.conn is None:
            return
        bufs = self._frames(msgs)
        self.conn.sendall(b"".join(bufs))
        if self.tlog is not None:
            self.tlog.write_many(bufs)

    def send_args(self, *items: tuple[MessageCodec, tuple]) -> None:
        if self.conn is None:
            return
        bufs = self._frames_args(items)
        self.conn.sendall(b"".join(bufs))
        if self.tlog is not None:
            self.tlog.write_many(bufs)

    def recv(self, timeout_s: float | None) -> list:
        if self.conn is None:
            self.listener.settimeout(timeout_s)
            try:
                conn, self.peer = self.listener.accept()
            except (TimeoutError, BlockingIOError):
                return []
            self._accepted(conn)
        conn = self.conn
        if not self._readable(self._conn_poll, timeout_s):
            return []
        try:
            data = conn.recv(65536, _DONTWAIT)
        except BlockingIOError:
            return []
        if not data:
            raise ConnectionError("the flight stack closed the connection")
        self.stats.rx_datagrams += 1
        if self._rest:
            data = self._rest + data
        end = self._whole(data)
        self._rest = data[end:]
        return self._ingest(data[:end] if end < len(data) else data) if end else []

    def close(self) -> None:
        if self.conn is not None:
            # an orderly end: what the peer sent last is read first, so it sees our FIN, not a reset
            try:
                self.conn.shutdown(socket.SHUT_WR)
                self.conn.settimeout(0.2)
                while self.conn.recv(65536):
                    pass
            except OSError:
                pass
            self.conn.close()
        self.listener.close()
        if self.tlog is not None:
            self.tlog.close()
