"""A family of moving worlds: the scene-flow model's defaults are chosen on some and reported on others.

`moving_scene(layout, seed, sensor)` builds a DynamicWorld from one of three layouts, with traffic drawn
from the seed:
- "street": the dynamic demo's street (tibki.sim.traffic's buildings, lights and bins);
- "crossing": tibki.sim.town's two streets crossing at the origin (parked cars of class box, trees,
  clutter), where cars also turn right round the corner and stop at the crossing and start again;
- "parking": an open lot behind a low wall, two rows of parked cars of class car that stand still
  throughout (a moving class that does not move), one or two leaving their places slowly.

The traffic (MOVER_KINDS): cars that drive through (3–15 m/s), stop for 1–2 s and start again, pull
out of a parking place, turn (their yaw follows the path); pedestrians that cross the road, walk
along a building front 0.4 m from it, or walk slowly (0.5–0.8 m/s). A "moving" sensor drives the
right lane (the parking lot's aisle) at 2–8 m/s (1–3 m/s in the lot), a "standing" one stays at the
kerb. Every mover keeps 1.5 m from the sensor and 0.1 m from the static scene and from the other
movers at every scan time (a drawn mover that does not is drawn again, at most 40 times).

`scene_family()` lists the family the study (benchmarks/study_dynamic.py) runs: every layout with a
moving and a standing sensor, each with dense (32 × 1024) and sparse (16 × 512) beams.
"""
import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import TibkiError
from .moving import CAR, PEDESTRIAN, DynamicWorld, Mover, Waypoints
from .town import town
from .traffic import CAR_SIZE, PEDESTRIAN_SIZE, SIDEWALK, _buildings, _car, _pedestrian
from .world import BOX, POLE, WALL, Primitive, World, _ground

LAYOUTS = ("street", "crossing", "parking")
SENSORS = ("moving", "standing")
MOVER_KINDS = ("through", "stop_start", "leave", "turn", "cross", "along_wall", "slow")
SCENE_SCANS, SCENE_PERIOD = 20, 0.2  # the study's scans: 4 s of traffic
CAR_Z, WALKER_Z = 0.2 + CAR_SIZE[2] / 2, PEDESTRIAN_SIZE[2] / 2
SENSOR_CLEARANCE, SOLID_CLEARANCE, DRAWS = 1.5, 0.1, 40
TURN_RADIUS, TURN_STEPS = 3.0, 8  # a right turn on a 3 m arc, as 8 straight pieces


@dataclass(frozen=True)
class SceneSpec:
    """One world of the family and the LiDAR that scans it."""

    layout: str
    seed: int
    sensor: str
    beams: int
    azimuths: int

    @property
    def name(self) -> str:
        """A short label: layout:seed sensor beams×azimuths."""
        return f"{self.layout}:{self.seed} {self.sensor} {self.beams}x{self.azimuths}"


def scene_family(seeds) -> list:
    """SceneSpecs of every layout × sensor × (dense, sparse) beams for each seed."""
    return [SceneSpec(layout, seed, sensor, beams, azimuths) for seed in seeds for layout in LAYOUTS
            for sensor in SENSORS for beams, azimuths in ((32, 1024), (16, 512))]


def moving_scene(layout: str, seed: int = 0, sensor: str = "moving", scans: int = SCENE_SCANS,
                 scan_period: float = SCENE_PERIOD) -> DynamicWorld:
    """The world of `layout` with traffic drawn from `seed` (see the module's docstring), for
    `scans` scans every `scan_period` seconds."""
    if layout not in LAYOUTS or sensor not in SENSORS:
        raise TibkiError(f"moving_scene: layout must be one of {LAYOUTS} and sensor one of {SENSORS}; "
                         f"got {layout!r}, {sensor!r}")
    rng = np.random.default_rng([seed, LAYOUTS.index(layout), SENSORS.index(sensor)])
    duration = scans * scan_period
    static, sensor_path, kinds = _LAYOUTS[layout](rng, sensor, duration)
    times = np.arange(scans + 1) * scan_period
    sensor_at = np.array([sensor_path.at(t) + (0.0, 0.0, 1.7) for t in times])
    movers = []
    for kind in kinds:
        for _ in range(DRAWS):
            mover = _MOVERS[kind](rng, layout, duration)
            if _clear(mover, movers, static, sensor_at, times):
                movers.append(mover)
                break
    name = f"{layout}-{sensor}"
    return DynamicWorld(static, movers, sensor_path, scan_period, name=name, seed=seed)


# ---------------------------------------------------------------- layouts: (static world, sensor path, mover kinds)

def _street(rng, sensor: str, duration: float):
    half = 20.0
    prims = [_ground(half)] + _buildings(rng, half)
    for sign in (-1, 1):
        for x in np.arange(-half + 3.0, half - 2.0, 8.0) + rng.uniform(-0.5, 0.5):
            prims.append(Primitive("cylinder", (x, sign * 7.0, 2.5), (0.12, 0.12, 5.0), POLE))
    path = _sensor_path(rng, sensor, duration, lane=-3.0, speeds=(2.0, 8.0), stand=(-6.0, -5.5))
    kinds = ["through", "through", "stop_start", "leave", "cross", "along_wall", "slow"]
    return World(prims, half, "street", int(rng.integers(1 << 30))), path, kinds


def _crossing(rng, sensor: str, duration: float):
    static = town(int(rng.integers(1 << 30)), half=26.0, clutter=60)  # a few bins and bollards
    path = _sensor_path(rng, sensor, duration, lane=-3.0, speeds=(2.0, 8.0), stand=(-9.0, -5.0))
    kinds = ["through", "turn", "turn", "stop_start", "cross", "cross", "along_wall", "slow"]
    return static, path, kinds


PARKING_ROWS = (5.0, -5.0)  # y of the rows' centres; the aisle between them holds the sensor
PARKING_PLACES = np.arange(-13.5, 14.0, 2.7)  # x of the places


def _parking(rng, sensor: str, duration: float):
    half = 18.0
    prims = [_ground(half)]
    for sign in (-1, 1):  # a low wall round the lot
        prims.append(Primitive("box", (0.0, sign * (half - 0.2), 0.6), (2 * half, 0.4, 1.2), WALL))
        prims.append(Primitive("box", (sign * (half - 0.2), 0.0, 0.6), (0.4, 2 * half, 1.2), WALL))
    for y in PARKING_ROWS:
        for x in PARKING_PLACES:
            if rng.uniform() < 0.7:  # parked cars of class car that never move
                prims.append(Primitive("box", (x, y, CAR_Z), (CAR_SIZE[1], CAR_SIZE[0], CAR_SIZE[2]), CAR))
    for x in rng.uniform(-half + 2.0, half - 2.0, 4):
        prims.append(Primitive("box", (x, float(rng.choice([-1, 1])) * (half - 1.0), 0.5), (0.8, 0.6, 1.0), BOX))
    path = _sensor_path(rng, sensor, duration, lane=-1.3, speeds=(1.0, 3.0), stand=(-12.0, -1.3))
    kinds = ["leave", "leave", "through", "slow", "slow", "cross"]
    return World(prims, half, "parking", int(rng.integers(1 << 30))), path, kinds


def _sensor_path(rng, sensor: str, duration: float, lane: float, speeds, stand) -> Waypoints:
    """Along +x on y = lane at a drawn speed, centred on the site over the drive; or standing."""
    if sensor == "standing":
        return Waypoints((0.0,), ((stand[0], stand[1], 0.0),))  # heading +x
    speed = rng.uniform(*speeds)
    start = -0.5 * speed * duration - 4.0
    return Waypoints((0.0, duration), ((start, lane, 0.0), (start + speed * duration, lane, 0.0)))


# ---------------------------------------------------------------- movers: each drawn so that it is in view during the drive

def _through(rng, layout: str, duration: float) -> Mover:
    if layout == "parking":  # along the far side of the aisle
        lane, speed = 1.3, rng.uniform(2.0, 5.0)
    else:
        lane, speed = float(rng.choice([0.0, 3.0])), rng.uniform(3.0, 15.0)
    direction = 1.0 if lane == 0.0 else -1.0
    meet = rng.uniform(-8.0, 8.0)  # where it is halfway through the drive
    start = meet - direction * speed * duration / 2
    yaw = 0.0 if direction > 0 else math.pi
    return Mover(_car(yaw), Waypoints((0.0, duration), ((start, lane, CAR_Z),
                                                        (start + direction * speed * duration, lane, CAR_Z))))


def _stop_start(rng, layout: str, duration: float) -> Mover:
    """Drives −x on y = 3, stands 1–2 s (at a crossing, a light), drives on at the same speed."""
    speed, stop = rng.uniform(2.0, 8.0), rng.uniform(-4.0, 10.0)
    arrive = rng.uniform(0.2, 0.4) * duration
    wait = rng.uniform(1.0, 2.0)
    before, after = stop + speed * arrive, stop - speed * max(duration - arrive - wait, 0.1)
    times = (0.0, arrive, arrive + wait, max(duration, arrive + wait + 0.1))
    positions = ((before, 3.0, CAR_Z), (stop, 3.0, CAR_Z), (stop, 3.0, CAR_Z), (after, 3.0, CAR_Z))
    return Mover(_car(math.pi), Waypoints(times, positions))


def _leave(rng, layout: str, duration: float) -> Mover:
    """A parked car that pulls out after a while: out of the lot's row into the aisle, or off the kerb."""
    leave = rng.uniform(0.1, 0.5) * duration
    if layout == "parking":
        x, row = float(rng.choice(PARKING_PLACES)), float(rng.choice(PARKING_ROWS))
        aisle = 1.3  # the far half of the aisle (the sensor keeps to the near one)
        speed = rng.uniform(0.5, 2.0)
        out_s = abs(row - aisle) / speed
        direction = float(rng.choice([-1.0, 1.0]))
        times = (0.0, leave, leave + out_s, leave + out_s + duration)
        positions = ((x, row, CAR_Z), (x, row, CAR_Z), (x, aisle, CAR_Z),
                     (x + direction * rng.uniform(1.0, 4.0) * duration, aisle, CAR_Z))
        return Mover(Primitive("box", (0.0, 0.0, CAR_Z), (CAR_SIZE[1], CAR_SIZE[0], CAR_SIZE[2]), CAR), Waypoints(
            times, positions))
    x, speed = rng.uniform(-6.0, 10.0), rng.uniform(2.0, 6.0)
    times = (0.0, leave, leave + 1.0, leave + 1.0 + duration)
    positions = ((x, 5.6, CAR_Z), (x, 5.6, CAR_Z), (x - 0.5 * speed, 3.0, CAR_Z), (x - speed * duration, 3.0, CAR_Z))
    return Mover(_car(math.pi), Waypoints(times, positions))


def _turn(rng, layout: str, duration: float) -> Mover:
    """Turns right round the crossing's corner on a 3 m arc, from −x on y = 3 to +y on x = 3, or from
    −y on x = −3 to −x on y = 3; its yaw follows the path."""
    speed = rng.uniform(3.0, 6.0)
    if rng.uniform() < 0.5:
        start_at, heading, centre = np.array([3.0 + TURN_RADIUS, 3.0]), math.pi, np.array([3.0 + TURN_RADIUS, 6.0])
    else:
        start_at, heading, centre = np.array([-3.0, 3.0 + TURN_RADIUS]), -math.pi / 2, np.array([-6.0, 6.0])
    reach_turn = rng.uniform(0.1, 0.6) * duration  # when it reaches the arc
    run_in = speed * reach_turn
    direction = np.array([math.cos(heading), math.sin(heading)])
    points = [start_at - direction * run_in]
    times = [0.0]
    start_angle = math.atan2(*(start_at - centre)[::-1])
    for step in range(TURN_STEPS + 1):  # clockwise (a right turn) through 90°
        angle = start_angle - step * (math.pi / 2) / TURN_STEPS
        points.append(centre + TURN_RADIUS * np.array([math.cos(angle), math.sin(angle)]))
        times.append(reach_turn + step * (math.pi / 2 * TURN_RADIUS / TURN_STEPS) / speed)
    out_heading = heading - math.pi / 2
    points.append(points[-1] + speed * duration * np.array([math.cos(out_heading), math.sin(out_heading)]))
    times.append(times[-1] + duration)
    return Mover(_car(), Waypoints(tuple(times), tuple((x, y, CAR_Z) for x, y in points)), turns=True)


def _cross(rng, layout: str, duration: float) -> Mover:
    """A pedestrian crossing the road (the lot's aisle) at 1–1.6 m/s, starting within the first half."""
    x, speed, start = rng.uniform(-6.0, 12.0), rng.uniform(1.0, 1.6), rng.uniform(0.0, 0.5) * duration
    side = float(rng.choice([-1.0, 1.0]))
    edge = 7.5 if layout != "parking" else 2.6
    x = x if layout != "parking" else float(rng.choice(PARKING_PLACES)) + 1.35  # between two places
    y0 = side * edge
    return Mover(_pedestrian(), Waypoints((0.0, start, start + duration), (
        (x, y0, WALKER_Z), (x, y0, WALKER_Z), (x, y0 - side * speed * duration, WALKER_Z))))


def _along_wall(rng, layout: str, duration: float) -> Mover:
    """A pedestrian walking 0.4 m in front of the building fronts (0.5–1.5 m/s)."""
    side, speed, x = float(rng.choice([-1.0, 1.0])), rng.uniform(0.5, 1.5), rng.uniform(-8.0, 8.0)
    direction = float(rng.choice([-1.0, 1.0]))
    y = side * (SIDEWALK - 0.4 - PEDESTRIAN_SIZE[0])
    return Mover(_pedestrian(), Waypoints((0.0, duration), ((x, y, WALKER_Z), (x + direction * speed * duration, y,
                                                                               WALKER_Z))))


def _slow(rng, layout: str, duration: float) -> Mover:
    """A pedestrian strolling at 0.5–0.8 m/s (on a sidewalk; in the lot, in the aisle's far half)."""
    speed, x = rng.uniform(0.5, 0.8), rng.uniform(-8.0, 8.0)
    y = 2.5 if layout == "parking" else float(rng.choice([-1.0, 1.0])) * 7.4
    direction = float(rng.choice([-1.0, 1.0]))
    return Mover(_pedestrian(), Waypoints((0.0, duration), ((x, y, WALKER_Z),
                                                            (x + direction * speed * duration, y, WALKER_Z))))


_LAYOUTS = {"street": _street, "crossing": _crossing, "parking": _parking}
_MOVERS = {"through": _through, "stop_start": _stop_start, "leave": _leave, "turn": _turn, "cross": _cross,
           "along_wall": _along_wall, "slow": _slow}


def _probe_points(primitive: Primitive) -> np.ndarray:
    """The centre and four footprint corners of a solid at its centre's height (for the clearance checks)."""
    cx, cy, cz = primitive.center
    hx, hy = (primitive.size[0] / 2, primitive.size[1] / 2)
    c, s = math.cos(primitive.yaw), math.sin(primitive.yaw)
    corners = [(cx + c * dx - s * dy, cy + s * dx + c * dy, cz) for dx in (-hx, hx) for dy in (-hy, hy)]
    if primitive.kind == "cylinder":
        corners = [(cx + dx, cy + dy, cz) for dx, dy in ((hx, 0), (-hx, 0), (0, hy), (0, -hy))]
    return np.array([(cx, cy, cz), *corners])


def _clear(mover: Mover, others: list, static: World, sensor_at, times) -> bool:
    """True when at every time the mover keeps SENSOR_CLEARANCE from the sensor and SOLID_CLEARANCE from
    the static scene (the ground aside) and the other movers."""
    statics = [p for p in static.primitives if p.label != 1]  # not the ground it stands on
    for t, sensor in zip(times, sensor_at):
        solid = mover.at(t)
        if solid.sdf(sensor[None])[0] < SENSOR_CLEARANCE:
            return False
        probes = _probe_points(solid)
        near = [p for p in statics if _boxes_meet(p, solid, 1.0)]
        if any(min(np.min(p.sdf(probes)), np.min(solid.sdf(_probe_points(p)))) < SOLID_CLEARANCE for p in near):
            return False
        for other in others:
            placed = other.at(t)
            if np.min(placed.sdf(probes)) < SOLID_CLEARANCE or np.min(solid.sdf(_probe_points(placed))) < SOLID_CLEARANCE:
                return False
    return True


def _boxes_meet(a: Primitive, b: Primitive, margin: float) -> bool:
    lo_a, hi_a = a.bounding_box(margin)
    lo_b, hi_b = b.bounding_box(margin)
    return bool(np.all(np.asarray(lo_a) <= np.asarray(hi_b)) and np.all(np.asarray(lo_b) <= np.asarray(hi_a)))
