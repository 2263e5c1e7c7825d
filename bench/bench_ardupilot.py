"""The ArduPilot JSON lockstep mission's speed and where its time goes: `companion mission run
configs/missions/paper-ardupilot.toml --autopilot ardupilot` (ArduCopter SITL, an -O0 build, on
sim-bridge's JSON physics, the companion in GUIDED), its real-time factor over the mission
phase (from metrics.json), and the CPU seconds each of the three processes spent over the
whole run, per second of vehicle time flown.

    python bench/bench_ardupilot.py [--instance N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "configs" / "missions" / "paper-ardupilot.toml"
INSTANCE = 6
SAMPLE_S = 0.25


def _role(p: psutil.Process) -> str | None:
    try:
        cmd = " ".join(p.cmdline())
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return None
    if "sim_bridge" in cmd or "sim-bridge" in cmd:
        return "sim-bridge"
    if "arducopter" in cmd.lower():
        return "arducopter"
    return None


def lockstep_mission(instance: int = INSTANCE) -> dict:
    """Fly the mission once; sample every descendant's CPU times until it exits (the last
    sample of each process stands for its total)."""
    with tempfile.TemporaryDirectory(prefix="bench-ardupilot-") as tmp:
        out = Path(tmp) / "run"
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "mission", "run", str(MISSION),
                                 "--autopilot", "ardupilot", "--instance", str(instance), "--out", str(out),
                                 "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        me = psutil.Process(proc.pid)
        last: dict[int, tuple[str, float]] = {}
        while proc.poll() is None:
            try:
                c = me.cpu_times()
                last[me.pid] = ("companion", c.user + c.system)
                for ch in me.children(recursive=True):
                    role = _role(ch)
                    if role is not None:
                        cc = ch.cpu_times()
                        last[ch.pid] = (role, cc.user + cc.system)
            except psutil.NoSuchProcess:
                pass
            time.sleep(SAMPLE_S)
        wall = time.monotonic() - t0
        m = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    cpu: dict[str, float] = {}
    for role, s in last.values():
        cpu[role] = cpu.get(role, 0.0) + s
    vehicle_s = m.get("mission_real_time_factor", 0.0) * m.get("mission_wall_s", 0.0)
    return {"rc": proc.returncode, "rtf": m.get("mission_real_time_factor"), "wall_s": round(wall, 2),
            "mission_wall_s": m.get("mission_wall_s"), "cpu_s": {k: round(v, 2) for k, v in cpu.items()},
            "cpu_share_of_run": {k: round(v / wall, 3) for k, v in cpu.items()},
            "passed": m.get("passed"), "min_surface_clearance_m": m.get("min_surface_clearance_m"),
            "mission_vehicle_s": round(vehicle_s, 2)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_ardupilot.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--instance", type=int, default=INSTANCE, help=f"ArduCopter instance (default {INSTANCE})")
    a = ap.parse_args(argv)
    r = lockstep_mission(a.instance)
    print(f"ArduCopter JSON + sim-bridge + companion, lockstep paper-ardupilot mission: {r['rtf']}× real time "
          f"over the mission, run {r['wall_s']} s wall")  # fmt: skip
    share = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_share_of_run"].items())
    print(f"CPU per wall second over the whole run: {share}")
    print(json.dumps(r, indent=1))
    return 0 if r["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
