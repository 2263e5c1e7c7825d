"""A stock PX4 SITL as a child process: where it is, what it needs from the mission's
vehicle, and how it is started and stopped. No MAVLink here (see flight.py).

PX4's SITL binary dispatches on its own name: rcS calls `px4-param`, `px4-commander`, …,
which must be links to `px4` on the PATH. A copied tree may have lost those links
(they arrive as 3-byte files holding "px4"), so PX4 is always started from a private
runtime tree: a copy of the binary, real links for every command, and the tree's etc/.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from companion.autopilot.process import stop_group
from quadmodel.vehicle import VehicleParams, effectiveness_matrix, full_scale_thrust, thrust_to_command

MODELS = {"none_iris": 10016, "sihsim_quadx": 10040}
ENV_DIR = "PX4_SITL_DIR"


class Px4NotFound(Exception):
    """No PX4 SITL build where we looked; the message says where."""


def locate(explicit: str | None) -> Path:
    """DIR, else $PX4_SITL_DIR, else ../shared/sitl/px4 beside the repository or the
    working directory."""
    here = Path(__file__).resolve().parents[2]
    tried: list[str] = []
    cands: list[Path] = []
    if explicit:
        cands.append(Path(explicit))
    elif os.environ.get(ENV_DIR):
        cands.append(Path(os.environ[ENV_DIR]))
    else:
        cands += [here.parent / "shared" / "sitl" / "px4", Path.cwd().parent / "shared" / "sitl" / "px4"]
    for c in cands:
        tried.append(str(c))
        if (c / "bin" / "px4").is_file() and (c / "etc" / "init.d-posix" / "rcS").is_file():
            return c.resolve()
    how = "--px4 DIR" if explicit else f"--px4 DIR or ${ENV_DIR}"
    raise Px4NotFound(f"no PX4 SITL build (bin/px4 and etc/init.d-posix/rcS) in {', '.join(tried)}; give {how}")


def runtime_tree(src: Path, into: Path) -> Path:
    """bin/ with the px4 binary and a real link per px4-* command, etc/ linked to src's."""
    b = into / "bin"
    b.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src / "bin" / "px4", b / "px4")
    for f in (src / "bin").iterdir():
        if not f.name.startswith("px4-"):
            continue
        dst = b / f.name
        if dst.exists() or dst.is_symlink():
            continue
        if f.is_symlink() or f.stat().st_size <= 8:  # a link, or what is left of one
            dst.symlink_to("px4")
        else:
            shutil.copy2(f, dst)  # px4-alias.sh and friends
    etc = into / "etc"
    if not etc.exists():
        etc.symlink_to(src / "etc")
    return into


def hover_command(p: VehicleParams) -> float:
    """The normalized motor command that holds the vehicle's weight: PX4's MPC_THR_HOVER."""
    return thrust_to_command(p.m * p.g / len(p.rotors), full_scale_thrust(p), p.thrust_curve_k)


def vehicle_params(p: VehicleParams) -> dict[str, float]:
    """PX4 parameters that make its controllers fit the mission's vehicle: rotor geometry
    and yaw moments for the control allocator (same order as the mission's rotor table),
    the hover thrust, and the thrust curve."""
    out: dict[str, float] = {"CA_ROTOR_COUNT": float(len(p.rotors)), "THR_MDL_FAC": p.thrust_curve_k,
                             "MPC_THR_HOVER": round(hover_command(p), 4)}  # fmt: skip
    for i, r in enumerate(p.rotors):
        out[f"CA_ROTOR{i}_PX"] = r.x_frd_m
        out[f"CA_ROTOR{i}_PY"] = r.y_frd_m
        out[f"CA_ROTOR{i}_KM"] = p.c if r.spin == "ccw" else -p.c  # PX4: KM > 0 for a CCW rotor
    assert len(effectiveness_matrix(p)[0]) == len(p.rotors)
    return out


class SihCannotFly(Exception):
    """The mission's vehicle is not one PX4's SIH can simulate; the message says why."""


# SIH's quadrotor (src/modules/sih): rotor i at (±L_PITCH, ±L_ROLL) in PX4's X order, thrust
# T_MAX·u_i (linear in the command), a first-order lag T_TAU, yaw moment ±Q_MAX·u_i, drag −KDV·v,
# angular damping −KDW·ω
SIH_X_SIGNS = ((1, 1, "ccw"), (-1, -1, "ccw"), (1, -1, "cw"), (-1, 1, "cw"))


def sih_params(p: VehicleParams) -> dict[str, float]:
    """SIH parameters that make PX4's own physics the mission's vehicle (mass, inertia, rotor
    arm, thrust and yaw moment per motor, motor lag, drag), so the live estimate's model of
    the vehicle holds there too. SIH has one rotor layout (X) and a linear thrust law."""
    if not math.isfinite(p.f_max):
        raise SihCannotFly("motors without a thrust limit (f_max = inf): SIH needs [vehicle] f_max")
    if p.thrust_curve_k != 0.0:
        raise SihCannotFly(f"thrust_curve_k = {p.thrust_curve_k:g}: SIH's thrust is linear in the command (k = 0)")
    if len(p.rotors) != 4:
        raise SihCannotFly(f"{len(p.rotors)} rotors: SIH simulates a quadrotor X")
    ax, ay = abs(p.rotors[0].x_frd_m), abs(p.rotors[0].y_frd_m)
    for r, (sx, sy, spin) in zip(p.rotors, SIH_X_SIGNS, strict=True):
        if not (math.isclose(r.x_frd_m, sx * ax, abs_tol=1e-6) and math.isclose(r.y_frd_m, sy * ay, abs_tol=1e-6)
                and r.spin == spin):  # fmt: skip
            raise SihCannotFly("the rotor table is not PX4's quadrotor X order with equal arms, which is SIH's "
                               "only layout")  # fmt: skip
    return {
        "SIH_MASS": p.m, "SIH_IXX": p.Jx, "SIH_IYY": p.Jy, "SIH_IZZ": p.Jz,
        "SIH_IXY": 0.0, "SIH_IXZ": 0.0, "SIH_IYZ": 0.0,
        "SIH_T_MAX": p.f_max, "SIH_Q_MAX": p.c * p.f_max,
        "SIH_L_ROLL": ay, "SIH_L_PITCH": ax,
        "SIH_KDV": sum(p.K) / 3.0,
        # SIH's angular damper (default 0.025 N·m·s/rad): the mission's vehicle has none, and with it a
        # yaw turn needs a torque the estimate's model cannot explain (ρ̂ 0.71 on the CCW pair was seen)
        "SIH_KDW": 0.0,
        "SIH_T_TAU": max(p.motor_tau, 0.005),  # SIH divides by it: a lag-free vehicle gets 5 ms
        **rate_gain_params(p, SIH_DEFAULT_TUNING),
    }  # fmt: skip


@dataclass(frozen=True)
class RateTuning:
    """The vehicle a PX4 airframe's rate-controller gains were tuned on, as its angular
    acceleration per unit of normalized torque setpoint (rad/s²). PX4's allocator normalizes
    the roll/pitch columns of its mix (ControlAllocationPseudoInverse, normalize_rpy), so a
    full roll setpoint differs each rotor's command by ±1/√2 whatever the geometry: the loop
    gain is set by the airframe's motors and inertia, not by CA_ROTOR*."""

    roll_pitch: float
    yaw: float


def _quad_x_authority(t_max: float, arm_m: float, q_max: float, j_xy: float, j_z: float) -> RateTuning:
    """Angular acceleration per unit torque setpoint of a quadrotor X: roll/pitch 4·T_max·L/(√2·J),
    yaw 4·Q_max/J_z (the yaw column is normalized by its largest entry)."""
    return RateTuning(4.0 * t_max * arm_m / (math.sqrt(2.0) * j_xy), 4.0 * q_max / j_z)


# SIH's default quadrotor (SIH_* parameter defaults: T_MAX 5 N, L 0.2 m, Q_MAX 0.1 N·m, IXX 0.025,
# IZZ 0.03 kg·m²), on which sihsim_quadx's rate gains are tuned
SIH_DEFAULT_TUNING = _quad_x_authority(5.0, 0.2, 0.1, 0.025, 0.03)


def rate_gain_params(p: VehicleParams, tuned_on: RateTuning) -> dict[str, float]:
    """MC_ROLLRATE_K, MC_PITCHRATE_K and MC_YAWRATE_K (PX4's global rate-loop gains) that give the
    mission's vehicle the rate loop the airframe was tuned for: the ratio of the authorities, never
    above 1 (a vehicle with less authority keeps the airframe's gains). The paper's quadrotor has
    ≈4× the roll authority of SIH's default vehicle per unit setpoint. Measured on SIH the effect
    was small: the position-level wobble (0.2–1 Hz) and EKF2's velocity error stayed."""
    arms = [math.hypot(r.x_frd_m, r.y_frd_m) / math.sqrt(2.0) for r in p.rotors]
    own = _quad_x_authority(p.f_max, sum(arms) / len(arms), p.c * p.f_max, max(p.Jx, p.Jy), p.Jz)
    k = min(tuned_on.roll_pitch / own.roll_pitch, 1.0), min(tuned_on.yaw / own.yaw, 1.0)
    return {"MC_ROLLRATE_K": round(k[0], 4), "MC_PITCHRATE_K": round(k[0], 4), "MC_YAWRATE_K": round(k[1], 4)}


# Flown by a companion with no RC and no ground station: those failsafes would fire at once.
COMPANION_PARAMS: dict[str, float] = {
    "COM_RC_IN_MODE": 4,  # no RC
    "NAV_RCL_ACT": 0,  # no RC-loss action
    "NAV_DLL_ACT": 0,  # no GCS-link-loss action
    "COM_DISARM_PRFLT": 30,  # disarm after 30 s armed on the ground without take-off (default 10)
    "COM_OF_LOSS_T": 1.0,  # offboard-loss failsafe after 1 s of vehicle time without setpoints
    "COM_OBL_RC_ACT": 5,  # … then land (position mode needs RC)
    "MIS_TAKEOFF_ALT": 2.5,
    # height from the barometer alone: GPS altitude wanders by tenths of a metre within a minute
    # (sim-bridge's u-blox model: σ 0.4 m) and, fused, pulled the estimate 0.4–0.5 m off the truth
    "EKF2_GPS_CTRL": 5,  # GPS horizontal position and 3D velocity, not its altitude
    # the APF reference climbs a trap at up to ≈ 6 m/s; PX4 clips its velocity setpoint at this
    # (default 3 m/s), the vehicle then falls behind, breaks the reference's leash and the climb
    # restarts from below: let PX4 fly the climb the planner asks for
    "MPC_Z_VEL_MAX_UP": 6.0,
}


@dataclass
class Px4Process:
    """A running PX4 SITL; `stop()` ends it (SIGINT first, as PX4 expects)."""

    proc: subprocess.Popen
    workdir: Path
    stdout_path: Path
    instance: int
    _tmp: tempfile.TemporaryDirectory | None = None
    lines: list[str] = field(default_factory=list)

    def output(self) -> str:
        try:
            return self.stdout_path.read_text(errors="replace")
        except OSError:
            return ""

    def ulog_path(self) -> Path | None:
        m = re.findall(r"Opened full log file: (\S+\.ulg)", self.output())
        return (self.workdir / m[-1]).resolve() if m else None

    def messages(self, pattern: str = r"(WARN|ERROR) ") -> list[str]:
        """PX4's own warnings and errors, minus the ones this trimmed build always prints."""
        noise = ("not found", "wrong type", "param 65535 invalid", "LED: open", "UXRCE", "GYRO_FFT",
                 "FlightTaskTransition")  # fmt: skip
        rx = re.compile(pattern)
        return [ln.strip() for ln in self.output().splitlines() if rx.search(ln) and not any(n in ln for n in noise)]

    def stop(self, timeout_s: float = 10.0) -> int | None:
        stop_group(self.proc, (signal.SIGINT, signal.SIGTERM, signal.SIGKILL), timeout_s)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return self.proc.returncode


def start(src: Path, model: str, instance: int, workdir: Path, params: dict[str, float],
          speed: float | None = None) -> Px4Process:  # fmt: skip
    """Start PX4 SITL MODEL as instance N with PARAMS set at start (PX4_PARAM_*)."""
    if model not in MODELS:
        raise ValueError(f"unknown PX4 model {model!r} ({', '.join(MODELS)})")
    tmp = tempfile.TemporaryDirectory(prefix="px4-runtime-")
    root = runtime_tree(src, Path(tmp.name))
    workdir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update({"PX4_SYS_AUTOSTART": str(MODELS[model]), "PX4_SIM_MODEL": model})
    if speed is not None and math.isfinite(speed):
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed:g}"
    for k, v in params.items():
        env[f"PX4_PARAM_{k}"] = f"{v:g}" if isinstance(v, float) else str(v)
    out = workdir / "px4.out"
    fh = out.open("w")
    proc = subprocess.Popen([str(root / "bin" / "px4"), "-d", "-i", str(instance), "-w", str(workdir),
                             str(root / "etc")], cwd=workdir, env=env, stdin=subprocess.DEVNULL, stdout=fh,
                            stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
    fh.close()
    return Px4Process(proc, workdir, out, instance, tmp)



def main(argv: list[str] | None = None) -> int:
    """`python -m companion.autopilot.px4 MODEL [--instance N] [--mission M.toml] [--speed F]`:
    PX4 SITL started by hand as the orchestration starts it (a private runtime tree, the
    parameters a companion-flown vehicle needs, the mission's vehicle if given), in the
    foreground until Ctrl-C; its output goes to WORKDIR/px4.out."""
    import argparse
    import sys
    import time

    ap = argparse.ArgumentParser(prog="python -m companion.autopilot.px4", description=main.__doc__)
    ap.add_argument("model", choices=sorted(MODELS), help="none_iris: on sim-bridge (TCP 4560+N); sihsim_quadx: SIH")
    ap.add_argument("--instance", type=int, default=0, help="0..9: offboard MAVLink to UDP 14540+N")
    ap.add_argument("--px4", metavar="DIR", help=f"the PX4 SITL build (default ${ENV_DIR}, else ../shared/sitl/px4)")
    ap.add_argument("--mission", metavar="M.toml", help="set the parameters of this mission's vehicle (and SIH's)")
    ap.add_argument("--speed", type=float, help="PX4_SIM_SPEED_FACTOR (SIH only; on sim-bridge its clock leads)")
    ap.add_argument("--workdir", default=None, help="parameters, logs (default: a new temporary directory)")
    a = ap.parse_args(argv)
    try:
        src = locate(a.px4)
    except Px4NotFound as e:
        print(f"px4: error: {e}", file=sys.stderr)
        return 2
    params: dict[str, float] = dict(COMPANION_PARAMS)
    if a.mission:
        from quadmodel.schema import ConfigError, load_mission

        try:
            P = load_mission(a.mission).vehicle
            params.update(vehicle_params(P))
            if a.model == "sihsim_quadx":
                params.update(sih_params(P))
        except (ConfigError, SihCannotFly) as e:
            print(f"px4: error: {a.mission}: {e}", file=sys.stderr)
            return 2
    def interrupted(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupted)  # stopped like PX4 itself: SIGINT or SIGTERM
    signal.signal(signal.SIGINT, interrupted)
    work = Path(a.workdir or tempfile.mkdtemp(prefix="px4-work-"))
    proc = start(src, a.model, a.instance, work, params, speed=a.speed)
    print(f"px4: {a.model} instance {a.instance} running (pid {proc.proc.pid}); offboard MAVLink to UDP "
          f"{14540 + a.instance}; output in {proc.stdout_path}; Ctrl-C stops it", file=sys.stderr)  # fmt: skip
    try:
        while proc.proc.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    rc = proc.stop()
    print(f"px4: stopped (exit {rc}); ULog {proc.ulog_path()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
