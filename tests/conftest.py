"""Shared test helpers."""

from __future__ import annotations

import os
import socket
import sys
from contextlib import contextmanager
from pathlib import Path

# The test folders mirror the packages (tests/quadmodel/, tests/mavio/, tests/sim_bridge/, …) and
# pytest puts tests/ on sys.path: without the checkout itself ahead of it (pytest started from
# another directory, the packages installed editable), `import quadmodel` would find the test
# folder as a namespace package instead of the real one.
ROOT = Path(__file__).resolve().parents[1]
if sys.path[:1] != [str(ROOT)]:
    sys.path.insert(0, str(ROOT))


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port nobody holds right now (UDP by default)."""
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@contextmanager
def px4_like_client(mission: Path, *serve_args: str):
    """sim-bridge serving `mission` over TCP on a free port (`serve --tcp`, and serve_args),
    and a socket connected to it that has said hello as PX4 does (HEARTBEAT first): yields
    (the sim-bridge process, the socket, a pymavlink MAVLink 2 encoder/parser). The process
    is killed if it is still running at the end."""
    import subprocess

    from pymavlink.dialects.v20 import common as mavlink

    port = free_port(socket.SOCK_STREAM)
    # the port is 4560 + instance: pick the instance that lands on a free port
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "serve", str(mission), "--tcp", "--instance", str(port - 4560),
         *serve_args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert f"lockstep on tcp {port}" in proc.stdout.readline()
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            mav.robust_parsing = True
            sock.sendall(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(mav))  # fmt: skip
            yield proc, sock, mav
    finally:
        if proc.poll() is None:
            proc.kill()


@contextmanager
def mission_variant(base: Path, old: str, new: str, name: str):
    """A copy of a mission file with one text replaced, beside the original (so its
    includes resolve), removed afterwards."""
    text = base.read_text()
    assert old in text, f"{old!r} not in {base}"
    path = base.parent / f"_test_{name}_{os.getpid()}.toml"  # the pid: xdist workers may write the same name at once
    path.write_text(text.replace(old, new))
    try:
        yield path
    finally:
        path.unlink()


# --- markers and the parallel run (`make test` runs pytest-xdist, `-n 2`) ------------------

# tests whose assertions bound wall-clock rates or durations: `make test` runs them alone,
# after the parallel part, so that the suite's own second worker does not starve them
REALTIME = (
    "tests/modes/test_link.py::test_real_time_mode_at_speed_1_keeps_its_deadlines",
    "tests/modes/test_lossy.py::test_compensated_takeoff_through_loss_and_jitter",
    "tests/modes/test_lossy.py::test_the_last_batch_is_repeated_in_real_time",
    "tests/modes/test_lossy.py::test_compensated_link_loss_enters_and_leaves_failsafe",
    "tests/modes/test_hardening.py::test_a_killed_mission_keeps_its_tlog_and_summary",
    # the fuzzer is paced in wall time against a lockstep flight: with the CPUs contended its flood
    # fills the socket buffers, real batches are lost, the 0.5 s failsafe flies and the run differs
    "tests/modes/test_hardening.py::test_fuzzed_datagrams_during_a_mission_change_nothing",
    # states must come strictly later: a batch repeated after sim-bridge's 0.2 s resend is not
    "tests/sim_bridge/test_px4_sitl_handshake.py::",
    # paced by the wall clock (real time at ×0.25) around a 0.2 s stall of sim-bridge
    "tests/sim_bridge/test_real_time_catch_up.py::",
    "tests/modes/test_offboard.py::",
    "tests/sim_bridge/test_control_port.py::",
    "tests/replay/test_replay_realworld.py::test_decoding_every_message_is_at_least_twice_pymavlinks_rate",
)


# Long scenarios (each a mission or more, 7–25 s on 2 cores) run by `make test-slow`, which CI runs
# after `make sitl`, so that `make test` stays within 4 minutes; each has a quicker sibling there.
SLOW = (
    "tests/modes/test_offboard.py::test_px4_offboard_sequence_on_the_vehicles_clock",  # 17 s, wall clock
    "tests/modes/test_hardening.py::test_fuzzed_datagrams_during_a_mission_change_nothing",  # 25 s, wall clock
    "tests/cli/test_cli.py::test_mission_run_passes_writes_json_and_plots",  # `make demo` flies it too
    "tests/cli/test_cli.py::test_compare_prints_the_four_variants_and_the_no_ftc_ratio",  # `make demo` too
    "tests/sim_bridge/test_batch.py::test_a_batch_with_motor_lag_and_sensor_noise_flies_like_single_runs",
    "tests/project/test_bench.py::test_rotorpy_bench_runs_both_rotorpy_rows_once",
    "tests/modes/test_hardening.py::test_spoofed_actuators_from_a_foreign_address_are_ignored",
    "tests/modes/test_hardening.py::test_one_second_outage_enters_and_leaves_failsafe_without_collision",
    "tests/campaign/test_campaign.py::test_dask_local_cluster_same_rows_and_lost_worker",
    "tests/replay/test_replay.py::test_report_of_a_run_directory",
    "tests/replay/test_replay.py::test_planner_replay_reports_clearance_and_collisions",
    "tests/sim_bridge/test_hil_sensors.py::test_the_batch_plant_touches_down_bit_for_bit_like_the_single_one",
    "tests/autopilot/test_guided.py::test_guided_sequence_waits_for_the_estimate_and_the_take_off",
    "tests/autopilot/test_guided.py::test_legacy_firmware_gets_request_data_stream",
    "tests/autopilot/test_guided.py::test_attitude_setpoints_set_thrust_as_thrust_first",
    "tests/replay/test_replay.py::test_a_changed_controller_is_caught_by_the_rerun",
    "tests/replay/test_replay.py::test_counts_equal_pymavlinks_own_read_of_the_file",
    "tests/sim_bridge/test_batch.py::test_batch_timings_are_labelled_the_batchs",
    "tests/modes/test_offboard.py::test_telemetry_loss_stops_the_setpoint_stream_and_says_so",  # wall clock
    "tests/modes/test_lossy.py::test_compensated_takeoff_through_loss_and_jitter",  # wall clock
    "tests/replay/test_replay_realworld.py::test_decoding_every_message_is_at_least_twice_pymavlinks_rate",  # 45-75 s
)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a long scenario, run by `make test-slow` and `make test-all`")
    config.addinivalue_line("markers", "realtime: asserts wall-clock rates or deadlines; run without a parallel worker")


def pytest_collection_modifyitems(config, items):
    """Mark the real-time tests, and keep the tests that share a module-scoped fixture on
    one xdist worker (`--dist loadgroup`), so that an expensive fixture (a mission flown
    once for several tests) is not flown again on the other worker."""
    import pytest

    for item in items:
        if item.nodeid.startswith(REALTIME):
            item.add_marker(pytest.mark.realtime)
        if item.nodeid.startswith(SLOW):
            item.add_marker(pytest.mark.slow)
        info = getattr(item, "_fixtureinfo", None)
        module = item.nodeid.split("::")[0]
        shared = sorted(name for name, defs in (info.name2fixturedefs.items() if info else ())
                        if defs and defs[-1].scope != "function" and defs[-1].baseid == module)  # fmt: skip
        if shared and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}.{shared[0]}"))


class CpuPressure:
    """How much of a stretch of wall time this machine's CPUs were not its tasks' to have:
    the share some task waited for a CPU (Linux pressure stall information,
    /proc/pressure/cpu "some"), and the share of CPU time the hypervisor took for other
    machines (steal, /proc/stat), which PSI does not see; None where the kernel gives
    neither. A real-time deadline missed while the machine was that contended is the
    machine's, not the code's: a test then says so instead of failing."""

    PATH = Path("/proc/pressure/cpu")
    STAT = Path("/proc/stat")

    def __init__(self) -> None:
        self.share: float | None = None  # PSI "some": waiting for a CPU, per wall second
        self.steal: float | None = None  # CPU time taken by the hypervisor, per CPU time

    @classmethod
    def _total_us(cls) -> int | None:
        try:
            line = cls.PATH.read_text().splitlines()[0]
        except (OSError, IndexError):
            return None
        return int(line.rsplit("total=", 1)[1])

    @classmethod
    def _cpu_ticks(cls) -> tuple[int, int] | None:
        """(steal, all) jiffies over every CPU: user nice system idle iowait irq softirq steal."""
        try:
            v = [int(x) for x in cls.STAT.read_text().splitlines()[0].split()[1:9]]
        except (OSError, IndexError, ValueError):
            return None
        return (v[7], sum(v)) if len(v) == 8 else None

    def __enter__(self) -> CpuPressure:
        import time

        self._t0, self._p0, self._s0 = time.monotonic(), self._total_us(), self._cpu_ticks()
        return self

    def __exit__(self, *exc) -> None:
        import time

        p1, s1, wall = self._total_us(), self._cpu_ticks(), time.monotonic() - self._t0
        if self._p0 is not None and p1 is not None and wall > 0:
            self.share = (p1 - self._p0) * 1e-6 / wall
        if self._s0 is not None and s1 is not None and s1[1] > self._s0[1]:
            self.steal = (s1[0] - self._s0[0]) / (s1[1] - self._s0[1])

    def contended(self, limit: float = 0.05) -> bool:
        return any(x is not None and x > limit for x in (self.share, self.steal))

    def describe(self) -> str:
        parts = [f"tasks waited for a CPU through {self.share:.0%} of the run"] if self.share is not None else []
        if self.steal is not None:
            parts.append(f"the hypervisor took {self.steal:.0%} of the CPU time")
        return "; ".join(parts) or "no PSI or /proc/stat"
