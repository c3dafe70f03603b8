"""A street with traffic: the dynamic demo's world.

A straight street along x, 13 m between the kerbs, buildings behind 2 m sidewalks, street lights,
a few bins; the sensor drives along the right lane (y = −3) at 4 m/s from x = −14. Around it,
over the first four seconds: a car overtakes in the middle lane, one comes the other way, a car
parked at the far kerb pulls away (it leaves the place it stood in empty: the classic trail of a
static map), two pedestrians cross and two walk the sidewalks. No two solids overlap in those four
seconds (pedestrians stand on the ground), and none comes within 1 m of the sensor.
"""
import math

import numpy as np

from .moving import CAR, PEDESTRIAN, DynamicWorld, Mover, Waypoints, straight
from .world import BOX, POLE, WALL, Primitive, World, _ground

CAR_SIZE = (4.2, 1.8, 1.4)          # length, width, height (m); the body floats 0.2 m above the road
PEDESTRIAN_SIZE = (0.3, 0.3, 1.75)  # radius, radius, height
KERB, SIDEWALK = 6.5, 8.5           # |y| of the kerbs and of the building fronts
SENSOR_LANE, SENSOR_SPEED, SENSOR_START = -3.0, 4.0, -14.0


def _car(yaw: float = 0.0) -> Primitive:
    return Primitive("box", (0.0, 0.0, 0.2 + CAR_SIZE[2] / 2), CAR_SIZE, CAR, yaw=yaw)


def _pedestrian() -> Primitive:
    return Primitive("cylinder", (0.0, 0.0, PEDESTRIAN_SIZE[2] / 2), PEDESTRIAN_SIZE, PEDESTRIAN)


def _buildings(rng, half: float) -> list:
    """Blocks of wall on both sides, fronts at |y| = SIDEWALK, with gaps between them."""
    out = []
    for sign in (-1, 1):
        x = -half
        while x < half - 1.0:
            length = min(rng.uniform(5.0, 9.0), half - x)
            depth, height = rng.uniform(2.0, 4.0), rng.uniform(4.0, 8.0)
            out.append(Primitive("box", (x + length / 2, sign * (SIDEWALK + depth / 2), height / 2),
                                 (length, depth, height), WALL))
            x += length + rng.uniform(1.0, 2.5)
    return out


def street(seed: int = 0, half: float = 20.0, scan_period: float = 0.1) -> DynamicWorld:
    """The street and its traffic (see the module's docstring), scanned every scan_period seconds;
    the seed varies the buildings and street lights."""
    rng = np.random.default_rng(seed)
    prims = [_ground(half)] + _buildings(rng, half)
    for sign in (-1, 1):
        for x in np.arange(-half + 3.0, half - 2.0, 8.0) + rng.uniform(-0.5, 0.5):  # clear of the crossings
            prims.append(Primitive("cylinder", (x, sign * 7.0, 2.5), (0.12, 0.12, 5.0), POLE))
    for x, y in ((-11.0, -8.0), (6.0, -8.0), (-6.5, 8.0), (13.0, 8.0)):  # bins by the building fronts
        prims.append(Primitive("box", (x, y, 0.5), (0.8, 0.6, 1.0), BOX, yaw=rng.uniform(0, math.pi)))
    car_z, walker_z = 0.2 + CAR_SIZE[2] / 2, PEDESTRIAN_SIZE[2] / 2
    movers = [
        Mover(_car(), straight((-22.0, 0.0, car_z), (10.0, 0.0, 0.0))),                 # overtakes the sensor
        Mover(_car(math.pi), straight((16.0, 3.0, car_z), (-8.0, 0.0, 0.0))),           # oncoming
        Mover(_car(math.pi), Waypoints((0.0, 0.4, 1.4, 4.0),                            # parked, pulls away
                                       ((4.0, 5.6, car_z), (4.0, 5.6, car_z), (1.0, 5.6, car_z),
                                        (-12.0, 5.6, car_z)))),
        Mover(_pedestrian(), straight((10.0, -8.0, walker_z), (0.0, 1.4, 0.0))),        # crosses
        Mover(_pedestrian(), straight((6.0, 8.0, walker_z), (0.0, -1.2, 0.0))),        # crosses the other way
        Mover(_pedestrian(), straight((-4.0, 7.6, walker_z), (1.5, 0.0, 0.0))),         # walks the far sidewalk
        Mover(_pedestrian(), straight((2.0, -7.6, walker_z), (-1.3, 0.0, 0.0))),        # comes towards the sensor
    ]
    sensor = straight((SENSOR_START, SENSOR_LANE, 0.0), (SENSOR_SPEED, 0.0, 0.0))
    return DynamicWorld(World(prims, half, "street", seed), movers, sensor, scan_period, name="street", seed=seed)


DYNAMIC_WORLDS = {"street": street}
