"""Peak memory of the two programs as a user runs them (issue 6 target: ≤ 120 MB each;
companion computers are small).

`sim-bridge serve MISSION --port 0` and `companion run MISSION --connect udp:127.0.0.1:PORT`
start as their installed console scripts, on loopback UDP in lockstep, each with a ground
station address (a socket of this process that nobody reads), and fly the whole mission.
Each one's peak resident set size is its ru_maxrss from os.wait4. MB here are 10⁶ bytes.

Linux carries the high-water mark of a process's memory before exec over into its
ru_maxrss, and a child starts as a copy of its parent: a child of a large process reports
at least the parent's RSS. So this script is the parent, kept small (standard library
only), and `measure_isolated` runs it as a process of its own; its own VmHWM is reported
as the floor under which no figure can fall.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

PAPER = Path(__file__).resolve().parent.parent / "configs" / "missions" / "paper.toml"
# ten minutes of flight: both programs keep a row per control interval in memory, so their
# peak grows with the flight's length (≈ 0.55 and 0.36 MB per simulated second here)
LONG = PAPER.parent / "fault-free-10min.toml"


def _program(name: str, module: str) -> list[str]:
    """The console script beside this interpreter (what a user types), else `python -m`."""
    script = Path(sys.executable).parent / name
    return [str(script)] if script.exists() else [sys.executable, "-m", module]


def _reap(proc: subprocess.Popen) -> tuple[int, float]:
    """Wait for proc; (exit code, peak RSS in MB)."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss * 1024 / 1e6  # ru_maxrss is in KiB on Linux


def measure_once(mission: Path = PAPER, timeout_s: float = 300.0) -> dict[str, float]:
    """One lockstep flight of `mission`; {"companion_mb", "sim_bridge_mb"}."""
    with tempfile.TemporaryDirectory(prefix="bench-rss-") as tmp, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:  # fmt: skip
        gcs.bind(("127.0.0.1", 0))
        gcs_url = f"udp:127.0.0.1:{gcs.getsockname()[1]}"
        err_sb, err_c = Path(tmp) / "sim-bridge.err", Path(tmp) / "companion.err"
        with open(err_sb, "w") as fe:
            sb = subprocess.Popen(
                [*_program("sim-bridge", "sim_bridge.cli"), "serve", str(mission), "--port", "0", "--gcs", gcs_url,
                 "--truth-log", str(Path(tmp) / "truth.npz")],
                stdout=subprocess.PIPE, stderr=fe, text=True,
            )  # fmt: skip
        procs = [sb]
        # a hung peer must not hang the bench: kill both after timeout_s
        watchdog = threading.Timer(timeout_s, lambda: [p.kill() for p in procs if p.returncode is None])
        watchdog.start()
        try:
            line = sb.stdout.readline() if sb.stdout else ""
            if "lockstep on udp" not in line:
                sb.kill()
                _reap(sb)
                raise RuntimeError(f"sim-bridge did not start: {(err_sb.read_text() or line).strip()}")
            port = int(line.rsplit(" ", 1)[1])
            with open(err_c, "w") as fe:
                c = subprocess.Popen(
                    [*_program("companion", "companion.cli"), "run", str(mission), "--connect",
                     f"udp:127.0.0.1:{port}", "--gcs", gcs_url, "--tlog", str(Path(tmp) / "session.tlog"), "--quiet"],
                    stdout=subprocess.DEVNULL, stderr=fe,
                )  # fmt: skip
            procs.append(c)
            rc_c, mb_c = _reap(c)
            if rc_c != 0:  # sim-bridge would wait for its peer until --peer-timeout
                sb.kill()
            rc_sb, mb_sb = _reap(sb)
        finally:
            watchdog.cancel()
            for p in procs:
                if p.returncode is None:
                    p.kill()
                    _reap(p)
            if sb.stdout:
                sb.stdout.close()
        if rc_c != 0 or rc_sb != 0:
            raise RuntimeError(f"companion exited {rc_c}, sim-bridge {rc_sb}: "
                               f"{(err_c.read_text() + err_sb.read_text()).strip()[-400:]}")  # fmt: skip
    return {"companion_mb": mb_c, "sim_bridge_mb": mb_sb}


def own_peak_mb() -> float:
    """This process's VmHWM (MB): the floor under every figure it measures."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024 / 1e6
    return float("nan")


def measure(mission: Path = PAPER, repeats: int = 3, progress=None, timeout_s: float = 300.0) -> dict[str, list[float]]:
    """In this process: {"companion_mb": [...], "sim_bridge_mb": [...], "floor_mb": [...]} per run."""
    runs: dict[str, list[float]] = {"companion_mb": [], "sim_bridge_mb": [], "floor_mb": []}
    for i in range(repeats):
        if progress:
            progress(f"peak RSS run {i + 1}/{repeats}")
        runs["floor_mb"].append(own_peak_mb())
        for k, v in measure_once(mission, timeout_s).items():
            runs[k].append(v)
    return runs


def measure_isolated(mission: Path = PAPER, repeats: int = 3, timeout_s: float = 300.0) -> dict[str, list[float]]:
    """`measure` in a fresh small process (this script), so that the caller's size does not count."""
    with tempfile.TemporaryDirectory(prefix="bench-rss-") as tmp:
        out = Path(tmp) / "rss.json"
        cmd = [sys.executable, __file__, "--mission", str(mission), "--repeats", str(repeats), "--json", str(out),
               "--timeout", repr(timeout_s)]  # fmt: skip
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if r.returncode != 0:
            raise RuntimeError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}")
        return json.loads(out.read_text())["runs"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", type=Path, default=PAPER)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds a flight may take before both are killed")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    try:
        runs = measure(a.mission, a.repeats, lambda s: print(f"  {s}", file=sys.stderr), a.timeout)
    except RuntimeError as e:
        print(f"bench_rss.py: error: {' '.join(str(e).split())[-300:]}", file=sys.stderr)
        sys.exit(1)
    med = {k: statistics.median(v) for k, v in runs.items()}
    for k, label in (("companion_mb", "companion run (direct)"), ("sim_bridge_mb", "sim-bridge serve")):
        print(f"{label:24s} peak RSS {med[k]:6.1f} MB (median of {a.repeats}; max {max(runs[k]):.1f}), target ≤ 120")
    print(f"{'(floor: this process)':24s}          {med['floor_mb']:6.1f} MB")
    if a.json:
        Path(a.json).write_text(json.dumps({"median": med, "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
