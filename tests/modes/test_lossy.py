"""Delay compensation over a lossy, jittery link (issue #5, line 3): the predictor, the
slot grid and the playout buffer on their own, then both programs in real time through
the loopback proxy."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import CpuPressure

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.estimation.predictor import DelayCompensator, EstimatorGains  # noqa: E402
from companion.mission.udp_runner import run_mission_udp  # noqa: E402
from quadmodel.dynamics import PlantState, QuadrotorPlant  # noqa: E402
from quadmodel.schema import load_mission  # noqa: E402
from quadmodel.state import VehicleState  # noqa: E402
from sim_bridge.netem import TO_CLIENT  # noqa: E402
from sim_bridge.server import FINAL_REPEATS, PlayoutBuffer  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"
sys.path.insert(0, str(ROOT / "bench"))
import bench_lossy  # noqa: E402

I = 4000  # µs: the paper mission's control interval (250 Hz, 4 physics steps)
NO_LEARNING = EstimatorGains(min_height_m=math.inf)


def _vehicle(**kw):
    return replace(load_mission(PAPER).vehicle, **kw)


def _state(ps: PlantState, t_us: int) -> VehicleState:
    x = ps.x
    return VehicleState(t_us * 1e-6, tuple(x[0:3]), tuple(x[3:6]), tuple(x[6:10]), tuple(x[10:13]))


def _hover_commands(P, n: int, rho=(1.0, 1.0, 1.0, 1.0)) -> list[list[float]]:
    """Near-hover thrusts (no net torque for this ρ) with a different wobble per motor."""
    h = P.m * P.g / 4.0
    return [[h / rho[i] * (1.0 + 0.05 * math.sin(0.3 * k * (i + 1) + i)) for i in range(4)] for k in range(n)]


# --- the predictor ----------------------------------------------------------------------


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_prediction_is_the_plant_integrated_over_the_scheduled_commands(tau):
    """From a measured state, the prediction to t + D is the plant stepped (4 physics steps
    per interval) through the command in force at each interval — the newest stamped at or
    before it, so a missing stamp holds the one before — with the motors' lag carried over
    from the previous state."""
    P = _vehicle(motor_tau=tau)
    comp = DelayCompensator(P, I, 0.048, substeps=4, estimator=NO_LEARNING)
    cmds = _hover_commands(P, 30)
    stamps = [k * I for k in range(30) if k not in (7, 8, 15)]  # three intervals without their own command
    for k in range(30):
        if k * I in stamps:
            comp.record(k * I, cmds[k])
    plant = QuadrotorPlant(P)

    def in_force(k: int) -> list[float]:
        return cmds[max(j for j in range(k + 1) if j * I in stamps)]

    truth = PlantState([0.0, 0.0, 5.0, 0.1, -0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 4, False)
    states = {}
    for k in range(30):
        states[k] = truth
        for _ in range(4):
            truth = plant.step(truth, in_force(k), 0.001)
    states[30] = truth
    # the first state (t = 0, motors still at rest), then one at 3 I: its motors follow the schedule
    comp.predict(_state(states[0], 0), 0, 0)
    got = comp.predict(_state(states[3], 3 * I), 3 * I, 15 * I)
    want = states[3]
    want = PlantState(list(want.x), list(want.f), False)
    for k in range(3, 15):
        for _ in range(4):
            want = plant.step(want, in_force(k), 0.001)
    assert got.x == want.x and got.f == want.f
    assert got.x == states[15].x  # and that is where the plant went
    if tau > 0.0:
        assert got.f != in_force(14)  # the lag is really in play


def test_one_command_per_slot_lost_states_fill_the_gap_and_old_ones_produce_none():
    P = _vehicle()
    comp = DelayCompensator(P, I, 0.020, substeps=4, estimator=NO_LEARNING)  # D = 5 intervals
    ps = PlantState.at_rest((0.0, 0.0, 0.0))
    made: list[int] = []

    def control(s: VehicleState, t_us: int) -> list[float]:
        assert abs(s.t - t_us * 1e-6) < 1e-12  # the controller is told the slot's time
        made.append(t_us)
        return [1.0, 1.0, 1.0, 1.0]

    assert comp.compensate(_state(ps, 0), 0, control) == [k * I for k in range(6)]  # 0 … D at the start
    assert comp.compensate(_state(ps, I), I, control) == [6 * I]
    assert comp.compensate(_state(ps, 4 * I), 4 * I, control) == [7 * I, 8 * I, 9 * I]  # two states lost
    assert comp.compensate(_state(ps, 3 * I), 3 * I, control) == []  # reordered: older than the last
    assert made == [k * I for k in range(10)] and comp.stamps == made
    assert comp.stats.gap_slots == 5 + 2 and comp.stats.stale_states == 1
    # after an outage that outran the schedule, the intervals already past are skipped
    assert comp.compensate(_state(ps, 20 * I), 20 * I, control)[0] == 20 * I
    assert comp.stats.skipped_slots == 10
    # a failsafe command stamped off the grid: the next slots come after it, on the grid
    comp.record(25 * I + 1234, [0.5] * 4)
    assert comp.compensate(_state(ps, 22 * I), 22 * I, control) == [26 * I, 27 * I]


def _fly_open_loop(comp, P, rho_at, n: int, every: int = 3):
    """A plant flown open loop on wobbling near-hover commands; the compensator sees every
    `every`-th state and knows only the commands it sent. Returns its ρ after each state."""
    plant = QuadrotorPlant(P)
    cmds = _hover_commands(P, n, (0.7, 0.5, 0.8, 0.5))
    ps = PlantState([0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 4, False)
    seen = []
    for k in range(n):
        comp.record(k * I, cmds[k])
        if k % every == 0:
            comp.predict(_state(ps, k * I), k * I, k * I)
            seen.append((k, list(comp.rho)))
        for _ in range(4):
            ps = plant.step(ps, cmds[k], 0.001, rho_at(k))
    return seen


def _error(rho, want) -> float:
    return max(abs(a - b) for a, b in zip(rho, want))


@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_effectiveness_is_learned_from_measured_states_and_the_schedule(tau):
    """A faulty plant (ρ = 0.7, 0.5, 0.8, 0.5): from every third state and the commands it
    sent, the compensator recovers ρ (also through the motors' lag)."""
    P = _vehicle(motor_tau=tau)
    comp = DelayCompensator(P, I, 0.048, substeps=4)
    rho = (0.7, 0.5, 0.8, 0.5)
    seen = _fly_open_loop(comp, P, lambda k: rho, 150)
    assert comp.estimator.updates >= 45
    assert _error(seen[-1][1], rho) < 0.01, seen[-1]


def test_a_step_in_effectiveness_is_followed_within_a_few_states():
    """Healthy, then the fault at interval 60: within 4 observed states (16 ms) the
    estimate is there; forgetting alone (τ = 0.1 s) would take ~20 times longer."""
    P = _vehicle()
    fault = (0.7, 0.5, 0.8, 0.5)

    def rho_at(k):
        return (1.0, 1.0, 1.0, 1.0) if k < 60 else fault

    for gains, fast in ((EstimatorGains(), True), (EstimatorGains(jump_frac=1e9), False)):
        comp = DelayCompensator(P, I, 0.048, substeps=4, estimator=gains)
        seen = _fly_open_loop(comp, P, rho_at, 120)
        assert _error(dict(seen)[57], (1.0, 1.0, 1.0, 1.0)) < 1e-3
        after = [r for k, r in seen if 60 + 4 * 3 <= k]
        assert (_error(after[0], fault) < 0.02) == fast, after[0]
        assert (comp.estimator.steps >= 1) == fast


# --- the playout buffer -----------------------------------------------------------------


def _cmd(us: int, u: float = 0.3):
    return mavlink.MAVLink_hil_actuator_controls_message(us, [u] * 4 + [0.0] * 12, 128, 1)


def test_playout_applies_the_newest_due_command_and_holds_between():
    pb = PlayoutBuffer()
    for us in (3 * I, I, 2 * I):  # out of order, all ahead of the simulator
        assert pb.offer(_cmd(us), 0) is None
    assert pb.due(0) is None  # nothing due yet: motors off
    assert pb.due(I).time_usec == I
    assert pb.due(I + I // 2).time_usec == I  # between slots: the one in force is kept
    # late: both due at once; the newer wins, the older is never applied
    assert pb.due(2 * I + I).time_usec == 3 * I
    st = pb.stats
    assert (st.buffered, st.applied, st.superseded, st.late) == (3, 2, 1, 0)
    assert st.held == 2  # at 0 and at 1.5 I no command had its own slot


def test_playout_rejects_and_counts_stale_and_wild_stamps():
    pb = PlayoutBuffer()
    pb.offer(_cmd(2 * I), 0)
    assert pb.due(2 * I).time_usec == 2 * I
    assert pb.offer(_cmd(I), 2 * I) == "stale"  # older than the one in force, never seen
    assert pb.offer(_cmd(2 * I), 2 * I) is None  # a repeat of the one in force
    assert pb.offer(_cmd(2 * I + 10_000_000), 2 * I) == "ahead"  # 10 s ahead is no sane peer's
    pb.offer(_cmd(5 * I, 0.9), 2 * I)
    pb.offer(_cmd(4 * I, 0.8), 2 * I)
    assert pb.due(5 * I).controls[0] == pytest.approx(0.9)  # 4 I came in the same interval: the newer wins
    assert pb.offer(_cmd(4 * I), 5 * I) is None  # a repeat of a superseded one: a duplicate
    assert pb.offer(_cmd(3 * I), 5 * I) == "stale"
    assert pb.due(6 * I).time_usec == 5 * I  # nothing newer came: held
    pb.offer(_cmd(7 * I), 8 * I)  # came after its time: applied late, still the newest
    assert pb.due(8 * I).time_usec == 7 * I
    st = pb.stats
    assert (st.stale, st.duplicates, st.superseded, st.late) == (2, 2, 1, 1)


# --- the whole loop ---------------------------------------------------------------------


def test_paper_mission_through_seeded_loss_and_delay_in_process():
    """Issue #5.3's scenario without sockets or a wall clock (deterministic): the paper
    mission, 10 % of states and of command datagrams lost, each delayed 0–20 ms, commands
    played out at their stamps. Compensated with a 48 ms budget it flies the mission (99 of
    seeds 1–100; `bench/bench_lossy.py --in-process`); with a budget of 0, i.e. the raw
    delay, the vehicle comes down (final |z1| 37 m for this seed)."""
    z1, collisions, held = bench_lossy.fly_in_process(PAPER, 0.048, 0.10, 5, seed=1)
    assert collisions == 0 and z1 < 0.5, (z1, collisions)
    assert 0 < held < 50  # a few intervals lost every copy of their command, no more


# --- both programs in real time through the proxy ---------------------------------------


def test_compensated_takeoff_through_loss_and_jitter():
    """3 s of the paper mission in real time, 10 % loss and 0–20 ms jitter each way: with a
    48 ms budget nearly every interval has its own command, and the climb is the lockstep
    one (the raw link tips the vehicle over within a second)."""
    ms = replace(load_mission(PAPER), duration_s=3.0)
    ref = run_mission_udp(ms)
    r = run_mission_udp(ms, speed=1.0, latency_budget_s=0.048,
                        proxy={"loss": 0.10, "jitter_s": (0.0, 0.020), "seed": 3})  # fmt: skip
    assert r.completed and not r.collisions
    sim, comp = r.link["simulator"], r.link["companion"]
    pl = sim["playout"]
    assert sim["intervals"] == 750 and pl["applied"] > 0.9 * 750  # a host stall may cost a few
    assert comp["compensation"]["slots"] >= 750 and comp["compensation"]["gap_slots"] > 20  # states were lost
    assert comp["proxy"]["dropped"][TO_CLIENT] > 20
    z, z_ref = r.log["p"][:, 2], ref.log["p"][:, 2]
    assert len(z) == len(z_ref) == 751  # one row per interval, joined to the truth by time
    assert abs(z[-1] - z_ref[-1]) < 0.3 and z[-1] > 7.0


def test_the_last_batch_is_repeated_in_real_time():
    """Nothing answers the simulator's last batch, so a lost one went unnoticed and the
    companion waited out its state timeout (a "stall"): the proxy drops everything for
    15 ms from the 125th datagram to the companion on (two batches before the last; three when
    the first batch was resent while the companion started, which shifts the count by one —
    with 125 that case dropped only the companion's last answer, 1 run in 5), so the last batch
    is lost either way, and the companion still completes."""
    ms = replace(load_mission(PAPER), duration_s=0.5)
    r = run_mission_udp(ms, speed=1.0, proxy={"outage_after": 124, "outage_s": 0.015})
    assert FINAL_REPEATS * 0.01 > 0.015
    assert r.completed and r.link["companion"]["proxy"]["dropped"][TO_CLIENT] >= 1


def test_compensated_link_loss_enters_and_leaves_failsafe():
    """The 0.5 s link-timeout failsafe with a latency budget, in hover: states stop for
    0.6 s (commands still get through). The failsafe's commands are stamped after the
    schedule, so the playout buffer applies them at once (late, by its count) instead of
    refusing them, and flight resumes on the slot grid when state returns. (After a longer
    real-time outage the vehicle has drifted and recovers badly, with or without a
    budget: the failsafe holds the attitude it had, not a level one.)"""
    ms = replace(load_mission(PAPER), duration_s=4.5)
    with CpuPressure() as psi:
        outage = {"outage_after": 750, "outage_s": 0.6, "outage_directions": (TO_CLIENT,)}
        r = run_mission_udp(ms, speed=1.0, latency_budget_s=0.048, proxy=outage)
    texts = [text for _, text in r.events]
    assert any(t.startswith("failsafe: no state") for t in texts)
    assert any(t.startswith("failsafe cleared") for t in texts)
    # the failsafe's phases (level, then down) run on the wall clock: where the machine's CPUs were
    # not the programs' to have (PSI or the hypervisor's steal over 5 %), a flight that did not
    # recover is the machine's, and the test says so (as the real-time deadline test does)
    z = float(r.log["p"][-1, 2])
    if (r.collisions or abs(z - 9.0) >= 0.5) and psi.contended(0.05):
        pytest.skip(f"the machine's CPUs were contended ({psi.describe()}): final height {z:.2f} m, "
                    f"{len(r.collisions)} collision(s)")  # fmt: skip
    assert r.completed and not r.collisions
    sim, comp = r.link["simulator"], r.link["companion"]["compensation"]
    assert sim["playout"]["late"] >= 3  # the failsafe's commands (every 20 ms), each due when it came
    assert sim["playout"]["stale"] == 0 and not sim["link"]["rejected_by"]
    assert comp["skipped_slots"] > 100  # the outage outran the schedule
    assert abs(r.log["p"][-1, 2] - 9.0) < 0.5  # hovering at h_d again


# --- the options, refused where they cannot work ---------------------------------------


@pytest.mark.parametrize(("argv", "says"), [
    (["sim_bridge.cli", "serve", str(PAPER), "--playout", "--no-gcs"], "add --speed"),
    (["companion.cli", "run", str(PAPER), "--latency-budget", "0.6"], "below 0.5 s"),
    (["companion.cli", "run", str(PAPER), "--latency-budget", "0.3", "--link-timeout", "0.2"], "--link-timeout"),
    (["companion.cli", "run", str(PAPER), "--latency-budget", "0.05", "--mode", "offboard"], "direct mode"),
], ids=["playout without real time", "budget too long", "budget past the link timeout", "budget offboard"])  # fmt: skip
def test_refusals(argv, says):
    r = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ": error:" in ln]
    assert len(errors) == 1 and says in errors[0], r.stderr
