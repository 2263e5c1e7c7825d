"""MAVLink lockstep benchmark: the 40 s paper mission with sim-bridge as a subprocess on
loopback UDP and the companion in direct mode; median real-time factor over repeats and
where the time goes per control interval (target: ≥ 30× real time, issue 6; 20× in issue 3).

Two figures: the lockstep flight (first control interval to the last, as the simulator
times it) and end to end (also starting the sim-bridge process, its imports and the
truth log it writes, ≈ 0.4 s here)."""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from targets import limit, text

import mavio.link as link
from companion.mission.udp_runner import run_mission_udp
from quadmodel.schema import load_mission

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"


def measure(ms, repeats: int = 3, progress=None) -> tuple[list[float], list[float], list[dict[str, float]]]:
    """Fly ms over UDP lockstep `repeats` times: (flight RTFs, end-to-end RTFs, per-interval splits in µs)."""
    # time the companion's blocking waits and its decoding without changing what it does
    acc = {"wait": 0.0, "decode": 0.0}
    orig_recv, orig_ingest = link.UdpEndpoint.recv, link.UdpEndpoint._ingest

    def ingest(self, data):
        t = time.perf_counter()
        out = orig_ingest(self, data)
        acc["decode"] += time.perf_counter() - t
        return out

    def recv(self, timeout_s):
        t = time.perf_counter()
        out = orig_recv(self, timeout_s)
        acc["wait"] += time.perf_counter() - t
        return out

    link.UdpEndpoint.recv, link.UdpEndpoint._ingest = recv, ingest
    rtfs, e2e, splits = [], [], []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(repeats):
                if progress:
                    progress(f"UDP lockstep run {i + 1}/{repeats}")
                acc.update(wait=0.0, decode=0.0)
                r = run_mission_udp(ms, tlog_path=str(Path(tmp) / f"{i}.tlog"))
                ticks = len(r.log.data)
                flight = r.link["simulator"]["wall_time_s"]
                rtfs.append(ms.duration_s / flight)
                e2e.append(ms.duration_s / r.wall_time_s)
                tick = r.log["tick_s"].sum()
                splits.append({
                    "interval_us": flight / ticks * 1e6,
                    "companion_control_us": tick / ticks * 1e6,
                    "companion_decode_us": acc["decode"] / ticks * 1e6,
                    "waiting_for_sim_us": (acc["wait"] - acc["decode"]) / ticks * 1e6,
                })  # fmt: skip
    finally:
        link.UdpEndpoint.recv, link.UdpEndpoint._ingest = orig_recv, orig_ingest
    return rtfs, e2e, splits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    ms = load_mission(PAPER)
    rtfs, e2e, splits = measure(ms, a.repeats)
    rtf = statistics.median(rtfs)
    med = {k: statistics.median(s[k] for s in splits) for k in splits[0]}
    print(f"UDP lockstep paper mission: {rtf:.1f}× real time in flight (median of {a.repeats}; "
          f"{min(rtfs):.1f}–{max(rtfs):.1f}×), target {text('paper_udp_lockstep_rtf')}×, "
          f"ratio {rtf / limit('paper_udp_lockstep_rtf'):.2f}")  # fmt: skip
    print(f"  end to end, with sim-bridge's start-up and truth log: {statistics.median(e2e):.1f}× "
          f"({min(e2e):.1f}–{max(e2e):.1f}×)")  # fmt: skip
    print("per control interval (median µs):")
    for k, v in med.items():
        print(f"  {k:24s} {v:8.1f}")
    other = med["interval_us"] - sum(med[k] for k in ("companion_control_us", "companion_decode_us",
                                                     "waiting_for_sim_us"))  # fmt: skip
    print(f"  {'companion other':24s} {other:8.1f}   (state adapter, encode, send, tlog, logging)")
    print("  the sim's share (physics, sensors, encoding, its decode) and the loopback round trip are in")
    print("  waiting_for_sim_us; a bare UDP round trip between two spinning processes costs ≈ 13 µs here")
    if a.json:
        Path(a.json).write_text(
            json.dumps({"udp_lockstep_rtf": rtf, "end_to_end_rtf": statistics.median(e2e), "split_us": med}, indent=2)
            + "\n"
        )


if __name__ == "__main__":
    main()
