"""The simulator's state machine, without I/O: truth model, world, faults, disturbances
and sensors stepped one control interval at a time in lockstep. The in-process runner
and the MAVLink server drive the same engine, so they produce the same runs."""

from __future__ import annotations

from dataclasses import dataclass, field

from quadmodel.dynamics import PlantState, QuadrotorPlant
from quadmodel.mission import Mission
from quadmodel.sensors import NoisySensor
from quadmodel.state import VehicleState
from quadmodel.world import World


@dataclass(slots=True)
class TruthRow:
    """What the simulator knows after one interval, for logs and metrics."""

    k: int
    t: float
    x: list[float]  # rigid-body state (ENU/FLU)
    f: list[float]  # applied motor thrusts after lag (N)
    rho: tuple[float, float, float, float]
    plant_saturated: bool

    def __init__(self, k: int, t: float, x: list[float], f: list[float], rho: tuple[float, float, float, float],
                 plant_saturated: bool) -> None:  # fmt: skip
        self.k = k
        self.t = t
        self.x = x
        self.f = f
        self.rho = rho
        self.plant_saturated = plant_saturated


@dataclass
class SimEngine:
    mission: Mission
    interval_steps: int  # physics steps per control interval
    plant: QuadrotorPlant = field(init=False)
    world: World = field(init=False)
    sensor: NoisySensor = field(init=False)
    state: PlantState = field(init=False)
    k: int = 0  # control intervals done
    impacts: list[tuple[float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        ms = self.mission
        self.plant = QuadrotorPlant(ms.vehicle)
        self.world = World(ms.obstacles)
        self.dt_phys = 1.0 / ms.physics_rate_hz
        self.interval_us = int(round(self.interval_steps * 1e6 / ms.physics_rate_hz))
        self.sensor = NoisySensor(ms.noise, ms.seed, self.interval_steps * self.dt_phys)
        self.state = PlantState.at_rest(ms.start)
        self.base_mission = ms
        self.epoch_s = 0.0

    @staticmethod
    def for_rate(mission: Mission, control_rate_hz: float) -> SimEngine:
        return SimEngine(mission, max(1, int(round(mission.physics_rate_hz / control_rate_hz))))

    @property
    def time_usec(self) -> int:
        return self.k * self.interval_us

    @property
    def t(self) -> float:
        return self.time_usec * 1e-6

    def truth(self) -> VehicleState:
        x = self.state.x
        return VehicleState(
            self.t, (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12])
        )

    def measured(self, truth: VehicleState | None = None) -> VehicleState:
        """The state the companion is told about now (truth plus seeded sensor noise).
        Draws noise: call once per interval."""
        return self.sensor.measure(self.truth() if truth is None else truth)

    def set_epoch(self, epoch_s: float) -> None:
        """Mission time t = 0 at simulated time epoch_s from now on (faults, disturbances)."""
        from dataclasses import replace

        from quadmodel.faults import shifted

        f, d = shifted(self.base_mission.faults, self.base_mission.disturbances, epoch_s)
        self.mission = replace(self.base_mission, faults=f, disturbances=d)
        self.epoch_s = epoch_s

    def step(self, thrusts: list[float]) -> TruthRow:
        """Hold the motor setpoints (N) for one control interval."""
        ms = self.mission
        rho = ms.faults.rho(self.t)
        n = self.interval_steps
        self.state, hits, sat = self.plant.advance(
            self.state, thrusts, self.dt_phys, n, self.k * n, ms.faults, ms.disturbances, self.world
        )
        self.impacts.extend(hits)
        self.k += 1
        return TruthRow(self.k, self.t, self.state.x, self.state.f, rho, sat)
