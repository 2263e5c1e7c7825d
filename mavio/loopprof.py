"""Where a lockstep interval's time goes, per process, measured: on only when the
environment variable APF_LOOP_PROFILE names a folder (each process writes
`<folder>/<process>.json` when its loop ends), so a normal run carries no timing code.

It times what it is handed by wrapping callables: an endpoint's poll (wait), its
socket's recvfrom/sendto (socket), its datagram decoder and frame encoders (decode,
encode), its tlog writes (tlog), and whatever the loop adds (control, physics, …).
Times are exclusive (a part called inside another is taken out of the outer one), so
the parts add up to the loop's busy time; `loop` is the rest (the loop's own Python).
The wrappers cost a little themselves: `overhead_ns_per_call` is measured at start and
`calls` says how many there were, so a reader can take it out.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

ENV = "APF_LOOP_PROFILE"
# APF_LOOP_PROFILE_CLOCK=cpu: this thread's CPU time instead of the wall clock (on a machine
# shared with other work, time spent preempted is then left out; waiting in poll counts ~0)
CLOCK_ENV = "APF_LOOP_PROFILE_CLOCK"
_ns = time.thread_time_ns if os.environ.get(CLOCK_ENV) == "cpu" else time.perf_counter_ns


class LoopProfile:
    """Exclusive time per part, and the calls made, for one process's loop."""

    def __init__(self, process: str, folder: str) -> None:
        self.process = process
        self.folder = Path(folder)
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[int] = [0]  # child time of the frames being timed
        self.intervals = 0
        self.t0 = 0
        self.t1 = 0
        self.overhead_ns = self._calibrate()

    def wrap(self, part: str, fn):
        """fn, timed under `part` (exclusive of any wrapped call inside it)."""
        acc, calls, stack = self.ns, self.calls, self._stack
        acc.setdefault(part, 0)
        calls.setdefault(part, 0)

        def timed(*a, **k):
            stack.append(0)
            t = _ns()
            try:
                return fn(*a, **k)
            finally:
                dt = _ns() - t
                child = stack.pop()
                acc[part] += dt - child
                calls[part] += 1
                stack[-1] += dt

        timed.__wrapped__ = fn  # type: ignore[attr-defined]
        return timed

    def _calibrate(self, n: int = 20000) -> float:
        """ns a wrapped call costs beyond the call itself (one wrapper around a no-op)."""

        def noop() -> None:
            return None

        w = LoopProfile.wrap(self, "_calibration", noop)
        t = _ns()
        for _ in range(n):
            noop()
        bare = _ns() - t
        t = _ns()
        for _ in range(n):
            w()
        wrapped = _ns() - t
        del self.ns["_calibration"], self.calls["_calibration"]
        return max(wrapped - bare, 0) / n

    def endpoint(self, ep) -> None:
        """Time a mavio.link.UdpEndpoint's parts: receiving less reading and decoding
        (wait: poll, the spin before it and its yields), recvfrom/sendto (socket),
        datagram decoding (decode), frame encoding (encode), tlog writes (tlog)."""
        # wait: the time in recv outside recvfrom and decoding (poll, the spin and its yields)
        ep.recv = self.wrap("wait", ep.recv)
        ep.sock = _TimedSocket(ep.sock, self)
        ep._ingest = self.wrap("decode", ep._ingest)
        ep._frames = self.wrap("encode", ep._frames)
        ep._frames_args = self.wrap("encode", ep._frames_args)
        if ep.tlog is not None and not hasattr(ep.tlog.write_many, "__wrapped__"):
            ep.tlog.write_many = self.wrap("tlog", ep.tlog.write_many)

    def start(self) -> None:
        """From now on (what was timed before, e.g. waiting for the peer, is dropped)."""
        for k in self.ns:
            self.ns[k] = 0
            self.calls[k] = 0
        self.t0 = _ns()

    def stop(self, intervals: int) -> None:
        self.t1 = _ns()
        self.intervals = intervals

    def report(self) -> dict:
        """Per interval, µs: each part and `loop`, the rest of the loop's wall time."""
        wall = self.t1 - self.t0
        n = max(self.intervals, 1)
        parts = {k: v / n / 1e3 for k, v in self.ns.items()}
        parts["loop"] = (wall - sum(self.ns.values())) / n / 1e3
        return {"process": self.process, "clock": "cpu" if _ns is time.thread_time_ns else "wall",
                "intervals": self.intervals, "wall_s": wall * 1e-9,
                "interval_us": wall / n / 1e3, "per_interval_us": parts,
                "calls_per_interval": {k: v / n for k, v in self.calls.items()},
                "overhead_ns_per_call": self.overhead_ns}  # fmt: skip

    def write(self) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{self.process}.json"
        path.write_text(json.dumps(self.report(), indent=1) + "\n")
        return path


class TimedProxy:
    """An object whose named methods are timed, each under its part; everything else passes
    through (for compiled classes, whose instances take no new attributes)."""

    def __init__(self, obj, prof: LoopProfile, **parts: str) -> None:
        self.__dict__["_obj"] = obj
        for name, part in parts.items():
            self.__dict__[name] = prof.wrap(part, getattr(obj, name))

    def __getattr__(self, name: str):
        return getattr(self._obj, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._obj, name, value)


class _TimedSocket:
    """A socket whose recvfrom and sendto are timed (the rest passes through)."""

    def __init__(self, sock, prof: LoopProfile) -> None:
        self._sock = sock
        self.recvfrom = prof.wrap("socket", sock.recvfrom)
        self.sendto = prof.wrap("socket", sock.sendto)

    def __getattr__(self, name: str):
        return getattr(self._sock, name)


def for_process(process: str) -> LoopProfile | None:
    """A profile for this process's loop when APF_LOOP_PROFILE is set, else None."""
    folder = os.environ.get(ENV)
    return LoopProfile(process, folder) if folder else None
