"""Replay benchmark (issue #4 target: ≥ 80 % of pymavlink's raw read rate).

One run: the real ArduCopter tlog read raw by pymavlink (mavutil, every message decoded,
nothing else done), then `companion replay`'s whole pipeline on the same file (framing,
CRC checks, vehicle detection, the state path, passive estimator). Messages per second
counted over the same valid messages, medians over repeats.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from pymavlink import mavutil
from targets import text

from companion.replay.session import replay

LOG = (
    Path(__file__).resolve().parent.parent / "tests" / "data" / "logs" / "ardupilot_copter_real_cmac_2015_dronekit.tlog"
)


def raw_read(path: Path) -> int:
    m = mavutil.mavlink_connection(str(path))
    n = 0
    while (msg := m.recv_msg()) is not None:
        n += msg.get_type() != "BAD_DATA"
    m.close()
    return n


def measure(log: Path = LOG, repeats: int = 5) -> tuple[list[float], list[float], int, int]:
    """(pymavlink raw msg/s, replay msg/s) per repeat, and the valid messages each counted."""
    raw, rep = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        n_raw = raw_read(log)
        raw.append(n_raw / (time.perf_counter() - t))
        t = time.perf_counter()
        r = replay(log)
        n = r.log.valid_messages
        rep.append(n / (time.perf_counter() - t))
    return raw, rep, n_raw, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=LOG)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    raw, rep, n_raw, n = measure(a.log, a.repeats)
    mr, mp = statistics.median(raw), statistics.median(rep)
    print(f"{a.log.name}: {n_raw} valid messages (pymavlink), {n} (replay)")
    print(f"  pymavlink raw read   {mr:10.0f} msg/s (median of {a.repeats})")
    print(f"  companion replay     {mp:10.0f} msg/s (median of {a.repeats}; whole pipeline)")
    print(f"  ratio {mp / mr:.2f} (target {text('replay_vs_pymavlink')})")
    if a.json:
        Path(a.json).write_text(json.dumps({"raw_msgs_per_s": mr, "replay_msgs_per_s": mp, "ratio": mp / mr}) + "\n")


if __name__ == "__main__":
    main()
