"""Our simulator and controller against rotorpy on one hover-and-circle task.

The task (the same for both, in world ENU, z up, yaw held at 0):
- the vehicle starts at rest in hover at (R, 0, H) = (2, 0, 1) m, motors at hover thrust;
- it holds that point for 2 s;
- then it flies the circle of radius R = 2 m about (0, 0, H) counter-clockwise, its speed
  ramped linearly from 0 to V = 1 m/s over the first 1 s and held at V after that, so the
  velocity reference is continuous;
- the flight lasts DURATION_S = 15 s in all: 2 s of hover, then 13 s on the circle, which
  covers 12.5 m of its 4π ≈ 12.57 m (almost one lap).

The vehicle is the paper's quadrotor (configs/vehicles/paper-quad.toml: 0.55 kg, J, 0.11 m
arms, PX4 Quadrotor X) in both, with a first-order motor lag of 5 ms (rotorpy's own
default: it always models rotor-speed dynamics) and no drag (rotorpy's drag coefficients
and our linear drag K both zero), unsaturated. Control and physics run at the same rate,
100 Hz or 1 kHz, one control update per physics step:
- **rotorpy**: its `Multirotor` (aero model on, as by default, with the coefficients zero;
  `solve_ivp` RK45 over each step, as by default) flown by its `SE3Control` (rotorpy's
  gains) on this trajectory, in a minimal loop `controller.update → vehicle.step`. The
  same flight through rotorpy's `simulate()` (what `Environment.run` calls: it also runs
  its IMU, motion-capture and estimator models each step) is timed too. This is rotorpy as
  a user runs it.
- **rotorpy, RK4**: the same `Multirotor` dynamics (its `_s_dot_fn`: rotor speeds, wrench,
  rigid body), aero off (its coefficients are zero here anyway), advanced by one classical
  RK4 step per control period, the integration ours does, with `step()`'s own clipping,
  quaternion renormalisation and ground handling, by the same `SE3Control`. The like-for-like
  row: the same integration work per step, so the ratio measures the code, not the solver.
- **ours**: `quadmodel.dynamics.QuadrotorPlant` (one RK4 step per control period) flown
  by the companion's whole `Controller` (APF reference with no obstacles, position loop,
  adaptive backstepping FTC, allocation, wrench estimator) with the shipped realistic gains
  (configs/gains/realistic.toml: the ideal set's k4·dt would exceed 1 at 100 Hz).

Real-time factor = simulated seconds / wall seconds of the loop (median over repeats).
Tracking error |p − p_ref| (RMS and max over the flight) shows that each really flies it: a
speed ratio counts only where every flight's error is within ERROR_BOUND_M (`passes`).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from targets import met

from companion.control.controller import Controller
from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.frames import frd_to_flu
from quadmodel.params import ControllerConfig
from quadmodel.schema import load_mission
from quadmodel.state import TargetState, VehicleState
from quadmodel.vehicle import VehicleParams

ROOT = Path(__file__).resolve().parent.parent
VEHICLE_MISSION = ROOT / "configs" / "missions" / "paper.toml"  # the paper quad
GAINS_MISSION = ROOT / "configs" / "missions" / "hover-cruise-fault.toml"  # the realistic gains

HEIGHT_M = 1.0
RADIUS_M = 2.0
SPEED_MPS = 1.0
HOVER_S = 2.0
RAMP_S = 1.0
DURATION_S = 15.0
MOTOR_TAU_S = 0.005
RATES_HZ = (100.0, 1000.0)
# a flight counts as flying the task when its tracking error stays within these (measured:
# ours 1–3 cm RMS, rotorpy's SE3Control 1–6 cm; a diverged or lagging flight is metres off)
ERROR_BOUND_M = {"rms": 0.10, "max": 0.25}

Vec3 = tuple[float, float, float]


def reference(t: float) -> tuple[Vec3, Vec3, Vec3]:
    """The task's position, velocity and acceleration at time t (pure)."""
    if t < HOVER_S:
        return (RADIUS_M, 0.0, HEIGHT_M), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    s = t - HOVER_S
    if s < RAMP_S:
        speed, tang_acc, arc = SPEED_MPS * s / RAMP_S, SPEED_MPS / RAMP_S, 0.5 * SPEED_MPS * s * s / RAMP_S
    else:
        speed, tang_acc, arc = SPEED_MPS, 0.0, SPEED_MPS * (s - 0.5 * RAMP_S)
    th = arc / RADIUS_M
    c, sn = math.cos(th), math.sin(th)
    cen = speed * speed / RADIUS_M
    return (
        (RADIUS_M * c, RADIUS_M * sn, HEIGHT_M),
        (-speed * sn, speed * c, 0.0),
        (-tang_acc * sn - cen * c, tang_acc * c - cen * sn, 0.0),
    )


def task_vehicle() -> VehicleParams:
    """The paper quad with the task's motor lag and no drag (see the module docstring)."""
    v = load_mission(VEHICLE_MISSION).vehicle
    return replace(v, motor_tau=MOTOR_TAU_S, K=(0.0, 0.0, 0.0), f_max=math.inf)


def task_controller(rate_hz: float) -> ControllerConfig:
    c = load_mission(GAINS_MISSION).controller
    return replace(c, ftc_rate_hz=rate_hz, apf_rate_hz=rate_hz)


@dataclass
class Flight:
    sim: str
    rate_hz: float
    duration_s: float
    wall_s: float
    rms_err_m: float
    max_err_m: float

    @property
    def rtf(self) -> float:
        return self.duration_s / self.wall_s


def _errors(errs: list[float]) -> tuple[float, float]:
    return math.sqrt(sum(e * e for e in errs) / len(errs)), max(errs)


def fly_ours(rate_hz: float, duration_s: float = DURATION_S) -> Flight:
    """Our plant and the companion's Controller, one RK4 step per control update."""
    P = task_vehicle()
    ctrl = Controller(P, task_controller(rate_hz), ())
    plant = QuadrotorPlant(P)
    p0, _, _ = reference(0.0)
    hover = P.m * P.g / 4.0
    s = PlantState([*p0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [hover] * 4, landed=False)
    ctrl.ftc.f_applied = [hover] * 4  # the nominal motor model starts where the motors are
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    errs = []
    perf = time.perf_counter
    t0 = perf()
    for k in range(n):
        t = k * dt
        x = s.x
        pr, vr, ar = reference(t)
        errs.append(math.dist(x[0:3], pr))
        st = VehicleState(t, (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12]))
        f = ctrl.update(st, TargetState(pr, vr, ar)).f
        s = plant.step(s, f, dt)
    wall = perf() - t0
    return Flight("ours", rate_hz, duration_s, wall, *_errors(errs))


def rotorpy_params(P: VehicleParams) -> dict:
    """rotorpy's parameter dict for our vehicle (FLU rotor positions, spin as torque sign)."""
    import numpy as np
    from rotorpy.vehicles.hummingbird_params import quad_params as hb

    k_eta = hb["k_eta"]  # any value: only ω² k_eta = f matters; the hummingbird's keeps ω in its range
    pos = {f"r{i + 1}": np.array(frd_to_flu((r.x_frd_m, r.y_frd_m, 0.0))) for i, r in enumerate(P.rotors)}
    return {
        "mass": P.m, "Ixx": P.Jx, "Iyy": P.Jy, "Izz": P.Jz, "Ixy": 0.0, "Iyz": 0.0, "Ixz": 0.0,
        "num_rotors": 4, "rotor_radius": hb["rotor_radius"], "rotor_pos": pos,
        # rotorpy's yaw moment is dir·k_m ω² about +z; a CCW rotor (seen from above) yaws the body CW
        "rotor_directions": np.array([-1.0 if r.spin == "ccw" else 1.0 for r in P.rotors]),
        "rI": np.zeros(3),
        "c_Dx": 0.0, "c_Dy": 0.0, "c_Dz": 0.0,
        "k_eta": k_eta, "k_m": P.c * k_eta, "k_d": 0.0, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
        "tau_m": P.motor_tau, "rotor_speed_min": 0.0, "rotor_speed_max": hb["rotor_speed_max"],
        "motor_noise_std": 0.0,
        "k_w": hb["k_w"], "k_v": hb["k_v"], "kp_att": hb["kp_att"], "kd_att": hb["kd_att"],
    }  # fmt: skip


class _RotorpyTrajectory:
    """The task as a rotorpy trajectory (flat outputs; SE3Control reads x, ẋ, ẍ, yaw, yaw rate)."""

    def __init__(self) -> None:
        import numpy as np

        self.np = np
        self.zero = np.zeros(3)

    def update(self, t: float) -> dict:
        np = self.np
        p, v, a = reference(float(t))
        return {"x": np.array(p), "x_dot": np.array(v), "x_ddot": np.array(a), "x_dddot": self.zero,
                "x_ddddot": self.zero, "yaw": 0.0, "yaw_dot": 0.0, "yaw_ddot": 0.0}  # fmt: skip


def _rotorpy_setup(aero: bool = True):
    import numpy as np
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.multirotor import Multirotor

    qp = rotorpy_params(task_vehicle())
    w_hover = math.sqrt(qp["mass"] * 9.81 / 4.0 / qp["k_eta"])
    x0 = {"x": np.array(reference(0.0)[0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, w_hover)}  # fmt: skip
    return Multirotor(qp, initial_state=x0, aero=aero), SE3Control(qp), _RotorpyTrajectory(), x0


def fly_rotorpy(rate_hz: float, duration_s: float = DURATION_S) -> Flight:
    """rotorpy's Multirotor and SE3Control in the minimal loop controller.update → vehicle.step."""
    import copy

    vehicle, ctrl, traj, x0 = _rotorpy_setup()
    state = copy.deepcopy(x0)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    errs = []
    perf = time.perf_counter
    t0 = perf()
    for k in range(n):
        t = k * dt
        flat = traj.update(t)
        errs.append(math.dist(state["x"].tolist(), flat["x"].tolist()))
        control = ctrl.update(t, state, flat)
        state = vehicle.step(state, control, dt)
    wall = perf() - t0
    return Flight("rotorpy", rate_hz, duration_s, wall, *_errors(errs))


def _rk4_step(vehicle, state: dict, control: dict, dt: float) -> dict:
    """rotorpy's Multirotor.step with its solve_ivp replaced by one RK4 step of the same
    derivative (`_s_dot_fn`); clipping, renormalisation and the ground as in step()."""
    import numpy as np

    cmd = np.clip(vehicle.get_cmd_motor_speeds(state, control), vehicle.rotor_speed_min, vehicle.rotor_speed_max)
    f = vehicle._s_dot_fn
    s = vehicle._pack_state(state)
    k1 = f(0.0, s, cmd)
    k2 = f(0.5 * dt, s + 0.5 * dt * k1, cmd)
    k3 = f(0.5 * dt, s + 0.5 * dt * k2, cmd)
    k4 = f(dt, s + dt * k3, cmd)
    out = vehicle._unpack_state(s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
    out["q"] = out["q"] / np.linalg.norm(out["q"])
    if getattr(vehicle, "_enable_ground", False) and vehicle._on_ground(out):
        out = vehicle._handle_vehicle_on_ground(out)
    out["rotor_speeds"] = np.clip(out["rotor_speeds"], vehicle.rotor_speed_min, vehicle.rotor_speed_max)
    return out


def fly_rotorpy_rk4(rate_hz: float, duration_s: float = DURATION_S) -> Flight:
    """rotorpy's dynamics (aero off) and SE3Control, one fixed RK4 step per control period."""
    import copy

    vehicle, ctrl, traj, x0 = _rotorpy_setup(aero=False)
    state = copy.deepcopy(x0)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    errs = []
    perf = time.perf_counter
    t0 = perf()
    for k in range(n):
        t = k * dt
        flat = traj.update(t)
        errs.append(math.dist(state["x"].tolist(), flat["x"].tolist()))
        control = ctrl.update(t, state, flat)
        state = _rk4_step(vehicle, state, control, dt)
    wall = perf() - t0
    return Flight("rotorpy-rk4", rate_hz, duration_s, wall, *_errors(errs))


def fly_rotorpy_simulate(rate_hz: float, duration_s: float = DURATION_S) -> Flight:
    """The same flight through rotorpy's simulate() (IMU, motion capture, estimator each step)."""
    import numpy as np
    from rotorpy.estimators.nullestimator import NullEstimator
    from rotorpy.sensors.external_mocap import MotionCapture
    from rotorpy.sensors.imu import Imu
    from rotorpy.simulate import simulate
    from rotorpy.wind.default_winds import NoWind
    from rotorpy.world import World

    vehicle, ctrl, traj, x0 = _rotorpy_setup()
    np.random.seed(0)  # rotorpy's sensors draw from numpy's global generator
    world = World.empty((-10.0, 10.0, -10.0, 10.0, -10.0, 10.0))
    imu = Imu(p_BS=np.zeros(3), R_BS=np.eye(3), sampling_rate=rate_hz)
    mocap = MotionCapture(sampling_rate=rate_hz, with_artifacts=False)
    dt = 1.0 / rate_hz
    t0 = time.perf_counter()
    out = simulate(world, x0, vehicle, ctrl, traj, NoWind(), imu, mocap, NullEstimator(), duration_s - 0.5 * dt,
                   dt, 0.25, use_mocap=False, terminate=False)  # fmt: skip
    wall = time.perf_counter() - t0
    t, x = out[0], out[1]["x"]
    errs = [math.dist(x[i].tolist(), reference(float(t[i]))[0]) for i in range(len(t))]
    return Flight("rotorpy-simulate", rate_hz, float(t[-1] + dt), wall, *_errors(errs))


FLYERS = {"ours": fly_ours, "rotorpy": fly_rotorpy, "rotorpy-rk4": fly_rotorpy_rk4,
          "rotorpy-simulate": fly_rotorpy_simulate}  # fmt: skip


def flies_the_task(d: dict) -> bool:
    """Within ERROR_BOUND_M: the flight really flew the hover and the circle."""
    return d["rms_err_m"] <= ERROR_BOUND_M["rms"] and d["max_err_m"] <= ERROR_BOUND_M["max"]


def measure(rates=RATES_HZ, duration_s: float = DURATION_S, repeats: int = 3, sims=tuple(FLYERS),
            progress=None) -> dict:  # fmt: skip
    """{rate: {sim: {rtf (median), rtfs, rms_err_m, max_err_m}, "ratio": ours/rotorpy}}."""
    out: dict = {}
    for rate in rates:
        row: dict = {}
        for sim in sims:
            reps = 1 if sim == "rotorpy-simulate" else repeats
            flights = []
            for i in range(reps):
                if progress:
                    progress(f"{sim} at {rate:g} Hz, run {i + 1}/{reps}")
                flights.append(FLYERS[sim](rate, duration_s))
            rtfs = [f.rtf for f in flights]
            row[sim] = {"rtf": statistics.median(rtfs), "rtfs": rtfs, "rms_err_m": flights[-1].rms_err_m,
                        "max_err_m": flights[-1].max_err_m}  # fmt: skip
        for other in ("rotorpy", "rotorpy-rk4"):
            if "ours" in row and other in row:
                key = "ratio" if other == "rotorpy" else "ratio_rk4"
                row[key] = row["ours"]["rtf"] / row[other]["rtf"]
                # a speed-up counts only where both flights fly the task
                row[f"passes{key.removeprefix('ratio')}"] = (met("rotorpy_ratio", row[key])
                                                              and flies_the_task(row["ours"])
                                                              and flies_the_task(row[other]))  # fmt: skip
        out[f"{rate:g}"] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=list(RATES_HZ), metavar="HZ")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated seconds (hover 2 s, then circle)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-simulate", action="store_true", help="skip the rotorpy simulate() timing")
    ap.add_argument("--quick", action="store_true",
                    help="one 3 s run of each loop at 100 Hz: the code runs, the figures are rough")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    if a.quick:
        a.rates, a.duration, a.repeats, a.no_simulate = [100.0], 3.0, 1, True
    if a.duration <= HOVER_S or a.repeats < 1 or any(r <= 0 for r in a.rates):
        print("bench_rotorpy: error: --duration must exceed 2 s, --repeats and --rates be positive", file=sys.stderr)
        sys.exit(2)
    sims = ("ours", "rotorpy", "rotorpy-rk4") if a.no_simulate else tuple(FLYERS)
    res = measure(a.rates, a.duration, a.repeats, sims, progress=lambda s: print(f"  {s}", file=sys.stderr))
    print(f"hover-and-circle, {a.duration:g} s simulated, RTF median of {a.repeats}")
    print(f"{'rate':>7s}  {'simulator':18s} {'RTF':>8s} {'RMS err':>9s} {'max err':>9s}")
    for rate, row in res.items():
        for sim in sims:
            r = row[sim]
            print(f"{rate:>5s}Hz  {sim:18s} {r['rtf']:7.2f}× {r['rms_err_m']:8.3f}m {r['max_err_m']:8.3f}m")
        for key, other in (("ratio", "rotorpy"), ("ratio_rk4", "rotorpy-rk4")):
            verdict = "PASS" if row[f"passes{key.removeprefix('ratio')}"] else "FAIL"
            print(f"{'':7s}  ours / {other:11s} {row[key]:7.1f}  {verdict} (faster, both within "
                  f"{ERROR_BOUND_M['rms']:g} m RMS / {ERROR_BOUND_M['max']:g} m max)")  # fmt: skip
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
