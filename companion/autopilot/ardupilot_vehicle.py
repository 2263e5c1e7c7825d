"""What a stock ArduCopter needs to fly the mission's vehicle on sim-bridge's JSON
physics backend (sim_bridge.ardupilot_json): parameters from the vehicle, and the
reason when it cannot fly it. No processes or MAVLink here.

The thrust chain. ArduCopter's throttle and mixer work in thrust fractions T ∈ [0, 1]
(1: a motor's full thrust); AP_Motors turns T into an actuator value
a = SPIN_MIN + (SPIN_MAX − SPIN_MIN)·x with (1 − EXPO)·x + EXPO·x² = T (MOT_THST_EXPO,
scaled by the battery voltage where MOT_BAT_VOLT_MAX > 0), and PWM = PWM_MIN + a·(PWM_MAX −
PWM_MIN). sim-bridge reads u = (PWM − 1000)/1000 and the plant gives f = f_full·(k u² +
(1 − k) u). With PWM 1000..2000, SPIN_MIN 0, SPIN_MAX 1, EXPO = k and no voltage scaling
the two chains are the same curve: f = f_full · T exactly, so MOT_THST_HOVER (a thrust
fraction) is m g / (n f_full).

Sensors. SIM_JSON takes only the state (IMU, position, velocity, attitude) from the
simulator; ArduPilot's SITL then simulates GPS, barometer and compass from it with its
own SIM_* models (copter.parm's defaults), so the EKF and pre-arm need nothing more.
"""

from __future__ import annotations

from quadmodel.vehicle import VehicleParams, full_scale_thrust

# AP_Motors' MOT_THST_HOVER bounds (AP_MOTORS_THST_HOVER_MIN/MAX): outside, ArduCopter clamps it
HOVER_RANGE = (0.125, 0.6875)


class UnflyableVehicle(ValueError):
    """The mission's vehicle is one ArduCopter cannot fly on the JSON backend (a usage error)."""


def hover_thrust(p: VehicleParams) -> float:
    """The thrust fraction per motor that holds the vehicle's weight: ArduCopter's MOT_THST_HOVER."""
    return p.m * p.g / (len(p.rotors) * full_scale_thrust(p))


def why_not(p: VehicleParams) -> str | None:
    """Why ArduCopter cannot fly this vehicle, or None."""
    from sim_bridge.ardupilot_json import motor_channels

    try:
        motor_channels(p)
    except ValueError as e:
        return str(e)
    if not 0.0 <= p.thrust_curve_k <= 1.0:
        return f"thrust curve k = {p.thrust_curve_k:g} is outside MOT_THST_EXPO's [0, 1]"
    hover = hover_thrust(p)
    lo, hi = HOVER_RANGE
    if not lo <= hover <= hi:
        tw = 1.0 / hover
        return (f"hover thrust {hover:.3f} of full (thrust/weight {tw:.1f}) is outside ArduCopter's "
                f"MOT_THST_HOVER range [{lo:g}, {hi:g}]")  # fmt: skip
    return None


def vehicle_params(p: VehicleParams) -> dict[str, float]:
    """ArduCopter parameters for the mission's vehicle on the JSON backend; raises
    UnflyableVehicle with the reason where it cannot fly it."""
    why = why_not(p)
    if why is not None:
        raise UnflyableVehicle(why)
    return {
        "FRAME_CLASS": 1.0,  # quad
        "FRAME_TYPE": 1.0,  # X (motor i on channel i: sim_bridge.ardupilot_json.motor_channels)
        "MOT_PWM_TYPE": 0.0,  # normal PWM
        "MOT_PWM_MIN": 1000.0,
        "MOT_PWM_MAX": 2000.0,
        # the plant has no dead band: actuator 0 is zero thrust, so the thrust curve maps 1:1 (module doc)
        "MOT_SPIN_ARM": 0.0,
        "MOT_SPIN_MIN": 0.0,
        "MOT_SPIN_MAX": 1.0,
        "MOT_THST_EXPO": p.thrust_curve_k,
        "MOT_THST_HOVER": round(hover_thrust(p), 4),
        "MOT_HOVER_LEARN": 0.0,  # the hover thrust is known exactly: keep it
        # the plant's thrust does not depend on a battery: no voltage compensation
        "MOT_BAT_VOLT_MAX": 0.0,
        "MOT_BAT_VOLT_MIN": 0.0,
    }


def write_parm(params: dict[str, float], path) -> None:
    """A .parm file (NAME VALUE per line) for `--defaults copter.parm,THIS`."""
    with open(path, "w") as f:
        for k, v in params.items():
            f.write(f"{k} {v:.9g}\n")


def main(argv: list[str] | None = None) -> int:
    """`python -m companion.autopilot.ardupilot_vehicle MISSION.toml [OUT.parm]`: the vehicle's
    ArduCopter parameters as a .parm file (stdout without OUT); exit 2 with one line where
    the mission is bad or ArduCopter cannot fly its vehicle."""
    import sys

    from quadmodel.schema import ConfigError, load_mission

    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (1, 2):
        print("usage: python -m companion.autopilot.ardupilot_vehicle MISSION.toml [OUT.parm]", file=sys.stderr)
        return 2
    try:
        params = vehicle_params(load_mission(args[0]).vehicle)
    except (ConfigError, UnflyableVehicle) as e:
        print(f"ardupilot_vehicle: error: {args[0]}: {e}" if isinstance(e, UnflyableVehicle) else
              f"ardupilot_vehicle: error: {e}", file=sys.stderr)  # fmt: skip
        return 2
    if len(args) == 2:
        write_parm(params, args[1])
    else:
        for k, v in params.items():
            print(f"{k} {v:.9g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
