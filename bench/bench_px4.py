"""PX4 in the loop, measured beside PX4's own simulator in the same run.

- PX4 SIH (`sihsim_quadx`, PX4's C++ simulator inside PX4) at its fastest: started with
  PX4_SIM_SPEED_FACTOR=F; its speed is the advance of time_boot_ms over wall time, read
  from its onboard MAVLink stream over a fixed wall window after boot.
- The PX4 lockstep mission: `companion mission run configs/missions/paper-px4.toml
  --autopilot px4` (PX4 + sim-bridge + companion); its real-time factor is the mission
  phase's vehicle time over its wall time.
- Where the time goes: CPU seconds of each process over the mission phase (PX4,
  sim-bridge, the companion), from /proc through psutil.

    python bench/bench_px4.py [--sih-speed F] [--sih-seconds S]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import psutil  # noqa: E402

from companion.autopilot import flight as flight_mod  # noqa: E402
from companion.autopilot import px4 as px4_sitl  # noqa: E402
from companion.autopilot.orchestrate import AutopilotOptions, Px4Session, truth_metrics  # noqa: E402
from mavio.link import UdpEndpoint  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "configs" / "missions" / "paper-px4.toml"


# the PX4 instance these benchmarks use (SIH's MAVLink on 14540 + 9, sim-bridge's TCP on 4560 + 9):
# one instance at a time, so SIH and the lockstep mission run back to back, never together
INSTANCE = 9


def sih_speed(speed_factor: float = 40.0, seconds: float = 15.0, instance: int = INSTANCE,
              warmup_s: float = 5.0) -> dict:  # fmt: skip
    """PX4 SIH's speed: vehicle seconds per wall second over `seconds` after its first state."""
    src = px4_sitl.locate(None)
    with tempfile.TemporaryDirectory(prefix="bench-sih-") as tmp:
        ep = UdpEndpoint(1, 191, bind=("127.0.0.1", 14540 + instance))
        px4 = px4_sitl.start(src, "sihsim_quadx", instance, Path(tmp) / "w", dict(px4_sitl.COMPANION_PARAMS),
                             speed=speed_factor)  # fmt: skip
        try:
            clock = flight_mod.VehicleClock()
            deadline = time.monotonic() + 60.0
            while clock.s < 0.0 and time.monotonic() < deadline:
                for m in ep.recv(0.2):
                    clock.see(m)
            if clock.s < 0.0:
                raise RuntimeError("PX4 SIH sent nothing with a time_boot_ms within 60 s")
            warm = time.monotonic() + warmup_s  # past its start-up scripts
            while time.monotonic() < warm:
                for m in ep.recv(0.05):
                    clock.see(m)
            w0, v0 = time.monotonic(), clock.s
            while time.monotonic() - w0 < seconds:
                for m in ep.recv(0.05):
                    clock.see(m)
            w1, v1 = time.monotonic(), clock.s
            cpu = psutil.Process(px4.proc.pid).cpu_times()
        finally:
            px4.stop()
            ep.close()
    return {"speed_factor": speed_factor, "rtf": (v1 - v0) / (w1 - w0), "wall_s": w1 - w0,
            "px4_cpu_s": cpu.user + cpu.system}  # fmt: skip


def lockstep_mission(instance: int = INSTANCE, speed: float | None = None) -> dict:
    """The paper-px4 mission in lockstep (paced to the companion through sim-bridge's control
    port, no fixed ceiling); real-time factor and CPU per process over the mission phase."""
    ms = load_mission(MISSION)
    with tempfile.TemporaryDirectory(prefix="bench-px4-") as tmp:
        opt = AutopilotOptions(out_dir=Path(tmp), instance=instance, quiet=True, speed=speed)
        with Px4Session(str(MISSION), ms, opt, log=lambda s: None) as ses:
            fl = ses.flight
            fl.connect()
            fl.ready()
            fl.arm_and_take_off()
            fl.enter_offboard()
            procs = {"px4": psutil.Process(ses.px4.proc.pid), "sim-bridge": psutil.Process(ses.sb.pid),
                     "companion": psutil.Process()}  # fmt: skip

            def cpu() -> dict[str, float]:
                return {k: (lambda c: c.user + c.system)(p.cpu_times()) for k, p in procs.items()}

            c0, w0, v0 = cpu(), time.monotonic(), fl.clock.s
            fl.fly(ms.duration_s)
            c1, w1, v1 = cpu(), time.monotonic(), fl.clock.s
            fl.land()
        m = truth_metrics(ms, ses.truth_path, fl.rec)
    wall = w1 - w0
    share = {k: (c1[k] - c0[k]) / wall for k in c0}
    return {"rtf": (v1 - v0) / wall, "wall_s": wall, "vehicle_s": v1 - v0, "cpu_per_wall": share,
            "cpu_ms_per_vehicle_s": {k: 1e3 * (c1[k] - c0[k]) / (v1 - v0) for k in c0},
            "passed_metrics": {k: m[k] for k in ("collided", "min_surface_clearance_m", "final_tracking_error_m")}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_px4.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--sih-speed", type=float, default=40.0, help="PX4_SIM_SPEED_FACTOR for SIH (default 40)")
    ap.add_argument("--sih-seconds", type=float, default=15.0, help="wall seconds SIH is timed over (15)")
    a = ap.parse_args(argv)
    sih = sih_speed(a.sih_speed, a.sih_seconds)
    print(f"PX4 SIH ×{a.sih_speed:g}: {sih['rtf']:.1f}× real time", flush=True)
    ls = lockstep_mission()
    print(f"PX4 + sim-bridge + companion, lockstep paper-px4 mission: {ls['rtf']:.2f}× real time "
          f"(ratio to SIH {ls['rtf'] / sih['rtf']:.2f})")  # fmt: skip
    print("CPU per wall second over the mission: " +
          ", ".join(f"{k} {v:.2f}" for k, v in ls["cpu_per_wall"].items()))  # fmt: skip
    print(json.dumps({"sih": sih, "lockstep": ls}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
