"""`sim-bridge` command line: describe a mission, or serve it over the PX4 simulator
MAVLink API. Exit codes: 0 done, 2 usage/config/link error, 128 + N stopped by signal N."""

from __future__ import annotations

import argparse
import math
import sys

from mavio import signals
from quadmodel.schema import ConfigError, load_mission
from quadmodel.vehicle import effectiveness_matrix


def _udp_url(text: str) -> tuple[str, int]:
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in ("udp", "udpout") or not parts[2].isdigit():
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT, got {text!r}")
    return parts[1], int(parts[2])


def _sys_comp(text: str) -> tuple[int, int]:
    parts = text.split(":")
    if len(parts) != 2 or not all(x.isdigit() and 0 <= int(x) <= 255 for x in parts):
        raise argparse.ArgumentTypeError(f"expected SYS:COMP (0-255 each), got {text!r}")
    return int(parts[0]), int(parts[1])


def cmd_describe(a: argparse.Namespace) -> int:
    ms = load_mission(a.mission)
    v = ms.vehicle
    print(f"{ms.source}: {ms.name}")
    print(f"  vehicle: m {v.m:g} kg, l {v.l:g} m, J {v.J}, f_max {v.f_max:g} N, motor τ {v.motor_tau:g} s")
    print("  effectiveness L (rows lift, roll, pitch, yaw; columns motors 1..4):")
    for name, row in zip(("lift", "roll", "pitch", "yaw"), effectiveness_matrix(v)):
        print(f"    {name:5s} " + " ".join(f"{x:+9.5f}" for x in row))
    from sim_bridge.ardupilot_json import motor_channels

    try:
        ch = motor_channels(v)
        chans = " ".join(str(c + 1) for c in ch)
        print(f"  ArduCopter quad X (--ardupilot-json): motors 1..4 on output channels {chans}")
    except ValueError as e:
        print(f"  ArduCopter quad X (--ardupilot-json): cannot map: {e}")
    for i, o in enumerate(ms.obstacles, 1):
        print(f"  obstacle {i}: centre ({o.x:g}, {o.y:g}) height {o.z_o:g} m, r_p {o.r_p:g} m, r_c {o.r_c:g} m")
    for w in ms.faults.windows:
        print(f"  fault: ρ = {list(w.rho)} for {w.start_s:g} ≤ t < {w.end_s:g} s")
    for d in ms.disturbances.windows:
        print(
            f"  disturbance {d.kind}: {list(d.amplitude)}·sin({d.omega_rad_s:g} t)"
            f" for {d.start_s:g} ≤ t < {d.end_s:g} s"
        )
    return 0


def cmd_serve(a: argparse.Namespace) -> int:
    from dataclasses import replace

    from sim_bridge.server import LockstepServer, PeerTimeout

    ms = load_mission(a.mission)
    if a.seed is not None:
        ms = replace(ms, seed=a.seed)
    if a.duration is not None:
        ms = replace(ms, duration_s=a.duration)
    if a.speed is not None and not (a.speed > 0.0 and math.isfinite(a.speed)):
        print(f"sim-bridge: error: --speed {a.speed:g}: a positive factor", file=sys.stderr)
        return 2
    if a.playout and a.speed is None:
        print("sim-bridge: error: --playout holds commands to their stamped time in real-time mode; add --speed",
              file=sys.stderr)  # fmt: skip
        return 2
    if a.max_speed is not None and not (a.max_speed > 0.0 and math.isfinite(a.max_speed)):
        print(f"sim-bridge: error: --max-speed {a.max_speed:g}: a positive factor", file=sys.stderr)
        return 2
    if a.peer_timeout <= 0.0:
        print(f"sim-bridge: error: --peer-timeout {a.peer_timeout:g}: a positive number of seconds", file=sys.stderr)
        return 2
    key = None
    if a.signing_key:
        from mavio.link import SigningError, load_signing_key

        try:
            key = load_signing_key(a.signing_key)
        except SigningError as e:
            print(f"sim-bridge: error: {e}", file=sys.stderr)
            return 2
    if a.ardupilot_json:
        return _serve_ardupilot_json(a, ms)
    port = 4560 + a.instance if a.tcp else a.port
    try:
        srv = LockstepServer(ms, port, host=a.host, peer_timeout_s=a.peer_timeout, gcs=a.gcs, tcp=a.tcp,
                             log=lambda s: print(s, file=sys.stderr, flush=True),
                             speed=a.speed, allow=a.allow, signing_key=key, playout=a.playout,
                             free_run=a.tcp, control=a.control)  # fmt: skip
    except OSError as e:
        print(f"sim-bridge: error: {'tcp' if a.tcp else 'udp'} {a.host}:{port}: {e.strerror}", file=sys.stderr)
        return 2
    srv.max_speed = a.max_speed
    print(f"sim-bridge: lockstep on {srv.transport} {srv.link.port}", flush=True)
    try:
        summary = srv.run(a.truth_log)
    except (PeerTimeout, ConnectionError) as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    how = "done" if summary["completed"] else "stopped by a signal"
    print(f"sim-bridge: {how}, {summary['sim_time_s']:.1f} s simulated in {summary['wall_time_s']:.2f} s "
          f"({summary['mode']}, {summary['deadline_misses']} of {summary['intervals']} deadlines missed"
          + (f", {summary['caught_up_intervals']} caught up" if srv.speed is not None else "") + ")",
          flush=True)  # fmt: skip
    return 0 if summary["completed"] else signals.exit_code()


def _serve_ardupilot_json(a: argparse.Namespace, ms) -> int:
    """ArduCopter's JSON physics backend on UDP 9002 + 10·instance (sim_bridge.ardupilot_json)."""
    from sim_bridge.ardupilot_json import ArduPilotJsonServer, json_port
    from sim_bridge.server import PeerTimeout

    if a.tcp or a.playout:
        print("sim-bridge: error: --ardupilot-json is its own transport (no --tcp, no --playout)", file=sys.stderr)
        return 2
    try:
        srv = ArduPilotJsonServer(ms, a.instance, host=a.host, speed=a.speed, control=a.control,
                                  peer_timeout_s=a.peer_timeout,
                                  log=lambda s: print(s, file=sys.stderr, flush=True))  # fmt: skip
    except ValueError as e:  # a vehicle the quad-X motor map cannot place
        print(f"sim-bridge: error: {ms.source}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"sim-bridge: error: udp {a.host}:{json_port(a.instance)}: {e.strerror}", file=sys.stderr)
        return 2
    print(f"sim-bridge: ArduPilot JSON on udp {srv.port}", flush=True)
    try:
        s = srv.run(a.truth_log)
    except PeerTimeout as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    j = s["json"]
    how = "done" if s["completed"] else ("stopped: " + s["ended"] if s["ended"] else "stopped by a signal")
    print(f"sim-bridge: {how}, {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.2f} s "
          f"(×{s['rtf'] or 0:.2f}, {j['frames']} frames, {j['resends']} resends, {j['jumps']} jumps, "
          f"{j['resets']} resets, {sum(j['bad'].values())} bad datagrams)", flush=True)  # fmt: skip
    if s["completed"]:
        return 0
    return 2 if s["ended"] else signals.exit_code()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sim-bridge", description="Quadrotor truth model with motor faults (SPEC §4).")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    d = sub.add_parser("describe", help="print the vehicle, mixing matrix, world and fault schedule of a mission")
    d.add_argument("mission", metavar="MISSION.toml")
    d.set_defaults(func=cmd_describe)
    sv = sub.add_parser(
        "serve",
        help="serve a mission over the PX4 simulator MAVLink API (UDP, lockstep)",
        description="Simulate MISSION.toml in lockstep: wait for a peer on the UDP port, then advance one "
        "control interval per HIL_ACTUATOR_CONTROLS and answer with HIL_SENSOR, HIL_GPS, LOCAL_POSITION_NED, "
        "ATTITUDE_QUATERNION and HIL_STATE_QUATERNION stamped with simulated time.",
    )
    sv.add_argument("mission", metavar="MISSION.toml")
    sv.add_argument("--port", type=int, default=14560, help="UDP port to listen on (0: any free port; default 14560)")
    sv.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    sv.add_argument("--tcp", action="store_true", help="listen on TCP 4560 + instance for PX4 SITL instead of UDP")
    sv.add_argument("--instance", type=int, default=0,
                    help="autopilot instance: PX4 on TCP port 4560 + N, ArduPilot JSON on UDP 9002 + 10·N")  # fmt: skip
    sv.add_argument("--ardupilot-json", action="store_true",
                    help="serve ArduCopter's JSON physics backend (arducopter --model JSON) on UDP 9002 + 10·instance "
                    "instead of the PX4 simulator API; with --speed, lockstep held to FACTOR × wall clock")  # fmt: skip
    sv.add_argument("--speed", type=float, metavar="FACTOR",
                    help="real-time mode at FACTOR × wall clock (no lockstep: late commands are missed deadlines, "
                    "the last ones are kept; held up behind the wall clock, it catches up answer by "
                    "answer)")  # fmt: skip
    sv.add_argument("--playout", action="store_true",
                    help="real-time mode: a command's time_usec is the simulated time to apply it at; hold each "
                    "until then and apply the newest one due (a jitter buffer, for a companion run with "
                    "--latency-budget; without it time_usec is the time of the state answered, as PX4 "
                    "sends)")  # fmt: skip
    sv.add_argument("--truth-log", metavar="PATH", help="write the truth log (.npz) when the mission ends")
    sv.add_argument("--seed", type=int, help="override the mission's noise seed")
    sv.add_argument("--duration", type=float, help="override the mission's duration (s)")
    sv.add_argument("--gcs", type=_udp_url, default=("127.0.0.1", 14550), metavar="udp:HOST:PORT",
                    help="where the vehicle telemetry goes (default udp:127.0.0.1:14550)")  # fmt: skip
    sv.add_argument("--max-speed", type=float, metavar="FACTOR",
                    help="lockstep no faster than FACTOR × wall clock (for clients outside the lockstep, e.g. an "
                    "OFFBOARD companion of a PX4 SITL)")  # fmt: skip
    sv.add_argument("--control", type=_udp_url, metavar="udp:HOST:PORT",
                    help="listen here for the mission's start (COMMAND_LONG MAV_CMD_USER_1, param1 = simulated ms "
                    "of mission t = 0): faults and disturbances are then timed from it (an autopilot boots and "
                    "takes off first)")  # fmt: skip
    sv.add_argument("--no-gcs", dest="gcs", action="store_const", const=None, help="send no vehicle telemetry")
    sv.add_argument("--peer-timeout", type=float, default=10.0, help="seconds to wait for the companion (10)")
    sv.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing on the simulator link: a 0600 key file (64 hex digits or a "
                    "passphrase); unsigned, wrongly signed and replayed packets are dropped")  # fmt: skip
    sv.add_argument("--allow", type=_sys_comp, action="append", metavar="SYS:COMP",
                    help="accept actuator commands only from this system:component (repeatable; default: "
                    "whoever first sends a valid message)")  # fmt: skip
    sv.set_defaults(func=cmd_serve)
    signals.install()
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
