"""A loopback UDP proxy that makes a link bad on purpose: seeded random loss, delay
jitter (which also reorders), total outages, and injected datagrams that arrive from
the proxy's address as if the real peer had sent them. For testing what a flight stack
does when its link is not perfect (`sim-bridge proxy`).

The client (the companion) sends to the proxy's front port; the proxy forwards to the
server (sim-bridge) from its back socket and relays the answers.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field

TO_SERVER, TO_CLIENT = "to_server", "to_client"


@dataclass
class ProxyStats:
    forwarded: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    dropped: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    injected: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    outages: int = 0


class UdpProxy:
    def __init__(self, target: tuple[str, int], listen: tuple[str, int] = ("127.0.0.1", 0), loss: float = 0.0,
                 jitter_s: tuple[float, float] = (0.0, 0.0), seed: int = 1,
                 outage_after: int | None = None, outage_s: float = 0.0,
                 start_outage_s: float = 0.0, outage_directions: tuple[str, ...] = (TO_SERVER, TO_CLIENT),
                 ) -> None:  # fmt: skip
        """outage_after: after this many datagrams forwarded to the client, drop everything
        both ways for outage_s (a deterministic trigger for a mid-mission link loss);
        start_outage_s: drop everything for this long from the start; outage_directions:
        which ways an outage drops (both by default)."""
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss {loss:g}: a fraction in [0, 1)")
        if jitter_s[0] < 0 or jitter_s[1] < jitter_s[0]:
            raise ValueError(f"jitter {jitter_s}: 0 ≤ min ≤ max")
        self.target = target
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(listen)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.client: tuple[str, int] | None = None
        self.loss, self.jitter = loss, jitter_s
        self.rng = random.Random(seed)
        self.outage_after, self.outage_s = outage_after, outage_s
        self.outage_until = 0.0
        self.start_outage_s = start_outage_s
        if not set(outage_directions) <= {TO_SERVER, TO_CLIENT}:
            raise ValueError(f"outage directions {outage_directions}: {TO_SERVER} and/or {TO_CLIENT}")
        self.outage_directions = frozenset(outage_directions)
        self.stats = ProxyStats()
        self.tap = None  # tap(direction, datagram) after each forward: lets a test act on what passes
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._n = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self.front.getsockname()[1]

    def inject(self, direction: str, datagram: bytes) -> None:
        """Send a datagram on as if the peer had: to the server from the back socket, or to
        the client from the front one."""
        if direction == TO_SERVER:
            self.back.sendto(datagram, self.target)
        elif self.client is not None:
            self.front.sendto(datagram, self.client)
        else:
            return
        self.stats.injected[direction] += 1

    def _schedule(self, direction: str, data: bytes, now: float) -> None:
        st = self.stats
        out = now < self.outage_until and direction in self.outage_directions
        if out or (self.loss > 0.0 and self.rng.random() < self.loss):
            st.dropped[direction] += 1
            return
        delay = self.rng.uniform(*self.jitter) if self.jitter[1] > 0.0 else 0.0
        if delay == 0.0:
            self._send(direction, data)
            return
        with self._lock:
            heapq.heappush(self._queue, (now + delay, self._n, direction, data))
            self._n += 1

    def _send(self, direction: str, data: bytes) -> None:
        if direction == TO_SERVER:
            self.back.sendto(data, self.target)
        else:
            self.front.sendto(data, self.client)
            if self.outage_after is not None and self.stats.forwarded[TO_CLIENT] == self.outage_after:
                self.outage_until = time.monotonic() + self.outage_s
                self.stats.outages += 1
        self.stats.forwarded[direction] += 1
        if self.tap is not None:
            self.tap(direction, data)

    def _run(self) -> None:
        socks = [self.front, self.back]
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                while self._queue and self._queue[0][0] <= now:
                    _, _, d, data = heapq.heappop(self._queue)
                    self._send(d, data)
                wait = min(0.05, self._queue[0][0] - now) if self._queue else 0.05
            ready, _, _ = select.select(socks, [], [], max(wait, 0.0))
            now = time.monotonic()
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.front:
                    self.client = addr
                    self._schedule(TO_SERVER, data, now)
                elif self.client is not None:
                    self._schedule(TO_CLIENT, data, now)

    def start(self) -> UdpProxy:
        if self.start_outage_s > 0.0:
            self.outage_until = time.monotonic() + self.start_outage_s
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()

    def __enter__(self) -> UdpProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
