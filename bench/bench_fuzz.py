"""Fuzz benchmark (issue #5): 100,000 hostile datagrams per input, seeded.

- the companion's simulator link and sim-bridge's lockstep port, injected through a
  loopback proxy (so they come from the peer's own address) while the paper mission
  flies, stretched to 200 s so the stream lasts;
- sim-bridge's GCS face and an offboard-style listening endpoint, sent to directly.
Prints, per input, what was sent, what each counter caught, and whether the mission
still flew clean (no exception, no stall, no failsafe, no collision).
"""

from __future__ import annotations

import argparse
import json
import socket
import time
from dataclasses import replace
from pathlib import Path

from companion.mission.metrics import compute_metrics, evaluate
from companion.mission.udp_runner import run_mission_udp
from mavio.link import UdpEndpoint
from quadmodel.schema import load_mission
from sim_bridge.fuzz import Fuzzer
from sim_bridge.netem import TO_CLIENT, TO_SERVER
from sim_bridge.vehicle_face import VehicleFace

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"
KEYS = ("rx_datagrams", "rx_packets", "rx_bad", "rx_unknown", "rx_rejected", "rx_stale", "rx_foreign")


def during_mission(n: int) -> dict:
    fz = {TO_SERVER: Fuzzer(seed=21, sysid=1, comp=191), TO_CLIENT: Fuzzer(seed=22, sysid=1, comp=1)}

    def fuzz(px):
        while px.client is None:
            time.sleep(0.001)
        for k in range(n):
            for d in (TO_SERVER, TO_CLIENT):
                px.inject(d, fz[d].next()[1])
            if k % 4 == 0:
                time.sleep(0.0004)  # ≈ 10 k datagrams/s each way: a hostile rate the socket buffers hold

    ms = replace(load_mission(PAPER), duration_s=200.0)
    t0 = time.perf_counter()
    r = run_mission_udp(ms, proxy={}, during=fuzz)
    wall = time.perf_counter() - t0
    m = compute_metrics(r)
    return {"wall_s": wall, "completed": r.completed, "collisions": len(r.collisions),
            "failsafes": sum("failsafe:" in e for _, e in r.events),
            "criteria_passed": all(ok for _, ok, _ in evaluate(m, r)),
            "injected": r.link["companion"]["proxy"]["injected"],
            "companion": {k: r.link["companion"][k] for k in KEYS},
            "sim_bridge": {k: r.link["simulator"]["link"][k] for k in KEYS},
            "kinds": fz[TO_SERVER].counts}  # fmt: skip


def direct(n: int) -> dict:
    face = VehicleFace(("127.0.0.1", 9))
    ep = UdpEndpoint(1, 191, bind=("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fz = Fuzzer(seed=23)
    t0 = time.perf_counter()
    for k in range(n):
        data = fz.next()[1]
        tx.sendto(data, ("127.0.0.1", face.ep.port))
        tx.sendto(data, ("127.0.0.1", ep.port))
        # one at a time: each datagram is read before the next is sent (no kernel drops)
        while ep.stats.rx_datagrams <= k:
            ep.recv(0.05)
        while face.ep.stats.rx_datagrams <= k:
            face.poll()
    wall = time.perf_counter() - t0
    out = {"wall_s": wall, "gcs_face": {k: getattr(face.ep.stats, k) for k in KEYS},
           "listening_endpoint": {k: getattr(ep.stats, k) for k in KEYS}}  # fmt: skip
    face.close()
    ep.close()
    tx.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=100_000, help="datagrams per input (default 100000)")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    res = {"during_mission": during_mission(a.n), "direct": direct(a.n)}
    dm = res["during_mission"]
    print(f"fuzz: {a.n} datagrams per input")
    print(f"  mission (paper, 200 s, through a proxy): {dm['wall_s']:.1f} s wall, completed {dm['completed']}, "
          f"collisions {dm['collisions']}, failsafes {dm['failsafes']}, "
          f"criteria passed {dm['criteria_passed']}")  # fmt: skip
    print(f"  injected {dm['injected']}")
    for side in ("companion", "sim_bridge"):
        print(f"  {side:20s} " + ", ".join(f"{k} {v}" for k, v in dm[side].items()))
    for side in ("gcs_face", "listening_endpoint"):
        print(f"  {side:20s} " + ", ".join(f"{k} {v}" for k, v in res["direct"][side].items()))
    print(f"  kinds sent: {dm['kinds']}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
