"""Replay's reading speed against pymavlink on the same work: both decode every message.

For a tlog: pymavlink's mavutil reader (frames, checks and decodes every message) against
this companion's TlogFile (frames and checks every record, then decodes every one of them:
the fast codec where it has one, pymavlink's decoder otherwise), and the whole `replay`
pipeline for context. For a ULog: pyulog.ULog against read_ulog (which is built on pyulog:
the ratio says what the state path adds). For a DataFlash .bin: pymavlink's DFReader reading
every record against read_dataflash (built on DFReader). Messages per second over the same
valid messages, medians over repeats. Not a unit test: timings on a shared machine vary.

    .venv/bin/python bench/bench_replay_decode.py [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
import time
from pathlib import Path

from pymavlink import DFReader, mavutil

from companion.logs.tlog_reader import TlogFile
from companion.replay.session import replay

LOGS = Path(__file__).resolve().parent.parent / "tests" / "data" / "logs"
TLOGS = [LOGS / "ardupilot_copter_real_cmac_2015_dronekit.tlog", LOGS / "px4_sitl_offboard_session_motor3.tlog"]
ULOG = LOGS / "px4_quad_sitl_takeoff_pyulog_events.ulg"
BIN = LOGS / "arducopter_sitl_guided_first_24s.bin"


def pymavlink_all(path: Path) -> int:
    m = mavutil.mavlink_connection(str(path))
    n = 0
    while (msg := m.recv_msg()) is not None:
        n += msg.get_type() != "BAD_DATA"
    m.close()
    return n


def companion_all(path: Path) -> int:
    log = TlogFile(path)
    n = 0
    for rec in log.scan.records:
        n += log.decode(rec) is not None
    return n


def pyulog_all(path: Path) -> int:
    import pyulog

    with contextlib.redirect_stdout(io.StringIO()):
        u = pyulog.ULog(str(path))
    return sum(len(d.data["timestamp"]) for d in u.data_list)


def ulog_reader(path: Path) -> int:
    from companion.logs.ulog_reader import read_ulog

    return read_ulog(path).valid_messages


def dfreader_all(path: Path) -> int:
    with contextlib.redirect_stdout(io.StringIO()):
        df = DFReader.DFReader_binary(str(path), zero_time_base=True)
    n = 0
    while df.recv_msg() is not None:
        n += 1
    return n


def dataflash_reader(path: Path) -> int:
    from companion.logs.dataflash_reader import read_dataflash

    return read_dataflash(path).valid_messages


def _rate(fn, path: Path, repeats: int) -> tuple[float, int]:
    rates, n = [], 0
    for _ in range(repeats):
        t = time.perf_counter()
        n = fn(path)
        rates.append(n / (time.perf_counter() - t))
    return statistics.median(rates), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    out: dict = {}
    for path in TLOGS:
        ref, n_ref = _rate(pymavlink_all, path, a.repeats)
        mine, n_mine = _rate(companion_all, path, a.repeats)
        whole, n_whole = _rate(lambda p: replay(p).log.valid_messages, path, a.repeats)
        out[path.name] = {"pymavlink_decode_all_msg_s": ref, "companion_decode_all_msg_s": mine,
                          "replay_pipeline_msg_s": whole, "messages": [n_ref, n_mine, n_whole],
                          "ratio_decode_all": mine / ref, "ratio_pipeline": whole / ref}  # fmt: skip
        print(f"{path.name}: pymavlink {n_ref} messages, companion {n_mine}")
        print(f"  pymavlink, decoding every message   {ref:10.0f} msg/s")
        print(f"  companion, decoding every message   {mine:10.0f} msg/s   ×{mine / ref:.2f}")
        print(f"  companion replay (whole pipeline)   {whole:10.0f} msg/s   ×{whole / ref:.2f}")
    for name, path, ref_fn, mine_fn in (("pyulog", ULOG, pyulog_all, ulog_reader),
                                        ("DFReader", BIN, dfreader_all, dataflash_reader)):  # fmt: skip
        ref, n_ref = _rate(ref_fn, path, a.repeats)
        mine, n_mine = _rate(mine_fn, path, a.repeats)
        out[path.name] = {f"{name}_msg_s": ref, "companion_reader_msg_s": mine, "messages": [n_ref, n_mine],
                          "ratio": mine / ref}  # fmt: skip
        print(f"{path.name}: {name} {n_ref} records, companion reader {n_mine}")
        print(f"  {name:<34} {ref:10.0f} msg/s")
        print(f"  companion reader (built on it)     {mine:10.0f} msg/s   ×{mine / ref:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
