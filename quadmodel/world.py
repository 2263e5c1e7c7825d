"""World: cylinder obstacles and collision events against the collision cylinder
(radius r_c, height z_o), SPEC §4."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadmodel.xmath import both

# The cylinder tests and the reach shortcut, branch-free: World runs them on floats, the batch
# simulator (sim_bridge/batch.py) on arrays over scenarios (quadmodel/arraymode.py's copy).
Cylinder = tuple[float, float, float, float]  # (x, y, z_o, r_c²)


@dataclass(frozen=True)
class Obstacle:
    """Vertical cylinder: centre (x, y) m, height z_o m, safety radius r_p, collision radius r_c."""

    x: float
    y: float
    z_o: float
    r_p: float
    r_c: float


def cylinder(ob: Obstacle) -> Cylinder:
    """The collision cylinder as the tests take it: centre, top, r_c²."""
    return (ob.x, ob.y, ob.z_o, ob.r_c * ob.r_c)


def inside(cyl: Cylinder, x: float, y: float, z: float) -> bool:
    """Whether (x, y, z) is inside the collision cylinder (below its top, within r_c)."""
    ox, oy, zo, rc2 = cyl
    dx, dy = x - ox, y - oy
    return both(z < zo, dx * dx + dy * dy < rc2)


def within(cyl: Cylinder, x: float, y: float, z: float, margin_m: float) -> bool:
    """Whether (x, y, z) is within margin_m of the collision cylinder (or inside it)."""
    ox, oy, zo, rc2 = cyl
    r = math.sqrt(rc2) + margin_m
    dx, dy = x - ox, y - oy
    return both(z < zo + margin_m, dx * dx + dy * dy < r * r)


def reach_m(vx: float, vy: float, vz: float, n: int, dt: float) -> float:
    """How far n steps of dt can carry the vehicle, generously (twice at the current speed,
    plus 0.1 m): beyond it from every cylinder, an interval needs no collision test."""
    return 2.0 * math.sqrt(vx * vx + vy * vy + vz * vz) * n * dt + 0.1


@dataclass(frozen=True)
class Collision:
    t: float
    obstacle: int  # index in the world's obstacle list
    position: tuple[float, float, float]


@dataclass
class World:
    obstacles: tuple[Obstacle, ...] = ()
    collisions: list[Collision] = field(default_factory=list)
    _inside: set[int] = field(default_factory=set, repr=False)

    def __post_init__(self) -> None:
        self._cyl = [cylinder(ob) for ob in self.obstacles]
        self._top = max((ob.z_o for ob in self.obstacles), default=-1.0)

    def near(self, p: list[float] | tuple[float, ...], margin_m: float) -> bool:
        """Whether p is within margin_m of a collision cylinder (or inside one)."""
        x, y, z = p[0], p[1], p[2]
        for cyl in self._cyl:
            if within(cyl, x, y, z, margin_m):
                return True
        return bool(self._inside)

    def may_enter(self, x: list[float], n: int, dt: float) -> bool:
        """Whether n steps of dt from the plant state x can reach a collision cylinder (reach_m)."""
        return self.near(x, reach_m(x[3], x[4], x[5], n, dt))

    def check(self, t: float, p: list[float] | tuple[float, ...]) -> bool:
        """Record a collision event on each entry into a collision cylinder; True if inside any."""
        x, y, z = p[0], p[1], p[2]
        if z >= self._top and not self._inside:
            return False
        any_inside = False
        for i, cyl in enumerate(self._cyl):
            if inside(cyl, x, y, z):
                any_inside = True
                if i not in self._inside:
                    self._inside.add(i)
                    self.collisions.append(Collision(t, i, (x, y, z)))
            else:
                self._inside.discard(i)
        return any_inside
