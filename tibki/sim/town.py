"""A town to test odometry on: what scan registration needs to track, as a real drive gives it.

Two streets cross at the origin (along x and along y, 13 m between the kerbs); blocks of buildings of
varied length, depth and height stand behind 2 m sidewalks, their fronts set back by up to 1.5 m, with
gaps between them; street lights and trees line the kerbs, cars are parked along them. The drive
(`town_drive`) follows the right lane of the x street at a car's speed, turns left at the crossing on
a 6 m arc and goes on up the y street, one scan every `period` seconds: about 0.7 m and at most 6.7°
between scans at the defaults, the motion between frames of a 10 Hz LiDAR in a town (KITTI's
sequences move 0.5–1.3 m a frame). The simulated procedural worlds of world.py (a yard, a hall, a
forest) are driven around in a tight circle, which ICP tracks poorly; this one is for odometry.
"""
import dataclasses
import math

import numpy as np

from .trajectory import pose_matrix
from .world import BOX, POLE, SPHERE, WALL, Primitive, World, _ground

KERB, FRONT = 6.5, 8.5  # |coordinate| of the kerbs and of the building fronts (before set-backs)
LANE = 3.0  # the drive keeps 3 m right of the street's centre line
TURN_RADIUS = 6.0
CAR_SIZE = (4.2, 1.8, 1.4)
ACCELERATION_S = 2.0  # the drive starts at rest and reaches its speed in 2 s


def _frontage(rng, axis: int, side: float, start: float, stop: float) -> list:
    """Buildings along one side of a street (axis 0: the x street, 1: the y street) between start and
    stop (|coordinate| along the street), fronts at |other coordinate| FRONT + a set-back of 0–1.5 m."""
    out, along = [], start
    while along < stop - 1.0:
        length = min(rng.uniform(4.0, 10.0), stop - along)
        depth, height = rng.uniform(3.0, 8.0), rng.uniform(3.5, 12.0)
        front = FRONT + rng.uniform(0.0, 1.5)
        centre, size = [0.0, 0.0, height / 2], [0.0, 0.0, height]
        centre[axis], size[axis] = along + length / 2, length
        centre[1 - axis], size[1 - axis] = math.copysign(front + depth / 2, side), depth
        out.append(Primitive("box", tuple(centre), tuple(size), WALL, yaw=rng.uniform(-0.12, 0.12)))
        along += length + rng.uniform(0.8, 3.0)
    return out


def _kerb_side(rng, axis: int, start: float, stop: float) -> list:
    """Street lights, trees and parked cars along both kerbs of one street, clear of the crossing."""
    out = []
    for side in (-1.0, 1.0):
        for sign in (-1.0, 1.0):
            along = start + rng.uniform(0.0, 4.0)
            while along < stop - 2.0:
                centre = [0.0, 0.0]
                centre[axis] = sign * along
                kind = rng.choice(["light", "tree", "car", "car", "nothing"])
                if kind == "light":
                    centre[1 - axis] = side * (KERB + 0.5)
                    out.append(Primitive("cylinder", (*centre, 3.0), (0.12, 0.12, 6.0), POLE))
                elif kind == "tree":
                    centre[1 - axis] = side * (KERB + 1.2)
                    trunk = rng.uniform(0.12, 0.3)
                    crown = rng.uniform(1.0, 1.8)
                    out.append(Primitive("cylinder", (*centre, 1.75), (trunk, trunk, 3.5), POLE))
                    out.append(Primitive("sphere", (*centre, 3.5 + 0.7 * crown), (crown,) * 3, SPHERE))
                elif kind == "car":
                    centre[1 - axis] = side * (KERB - 1.0)
                    size = [0.0, 0.0, CAR_SIZE[2]]
                    size[axis], size[1 - axis] = CAR_SIZE[0], CAR_SIZE[1]
                    out.append(Primitive("box", (*centre, 0.2 + CAR_SIZE[2] / 2), tuple(size), BOX))
                along += rng.uniform(5.0, 9.0)
    return out


def _clutter(rng, half: float, count: int = 400) -> list:
    """Small things at random places and angles off the carriageways (bins, bollards, bushes, signs,
    benches): the 3-D detail a real town has and a world of big boxes lacks, which keeps ICP from
    sliding along the facades."""
    out = []
    while len(out) < count:
        x, y = rng.uniform(-half + 1.0, half - 1.0, 2)
        if min(abs(x), abs(y)) < KERB + 0.3:  # not on a carriageway
            continue
        kind = rng.integers(3)
        if kind == 0:
            w, d, h = rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.0), rng.uniform(0.3, 2.5)
            out.append(Primitive("box", (x, y, h / 2), (w, d, h), BOX, yaw=rng.uniform(0, math.pi)))
        elif kind == 1:
            r, h = rng.uniform(0.05, 0.35), rng.uniform(0.5, 3.0)
            out.append(Primitive("cylinder", (x, y, h / 2), (r, r, h), POLE))
        else:
            r = rng.uniform(0.3, 1.0)
            out.append(Primitive("sphere", (x, y, rng.uniform(0.2, 1.2) * r), (r, r, r), SPHERE))
    return out


def town(seed: int = 0, half: float = 40.0, clutter: int = 400) -> World:
    """The town (see the module's docstring), reproducible from its seed; `half` is half its width (m),
    `clutter` the number of small things off the carriageways."""
    rng = np.random.default_rng(seed)
    prims = [_ground(half)]
    for axis in (0, 1):
        for side in (-1.0, 1.0):
            for sign in (-1.0, 1.0):  # each street has four frontages, one per corner block
                rows = _frontage(rng, axis, side, FRONT, half)
                if sign < 0:  # the same frontage mirrored to the other half of the street
                    rows = [_mirrored(p, axis) for p in rows]
                prims += rows
        prims += _kerb_side(rng, axis, FRONT + 1.0, half)
    prims += _clutter(rng, half, clutter)
    return World(prims, half, "town", seed)


def _mirrored(primitive: Primitive, axis: int) -> Primitive:
    """The primitive mirrored across the street crossing it (its coordinate along `axis` negated)."""
    centre = list(primitive.center)
    centre[axis] = -centre[axis]
    return dataclasses.replace(primitive, center=tuple(centre))


def _distances(total: float, speed: float, period: float, scans) -> np.ndarray:
    """Distance driven at each scan: from rest, ACCELERATION_S seconds of even acceleration up to `speed`,
    then at that speed, until `total` metres (or `scans` scans)."""
    ramp = 0.5 * speed * ACCELERATION_S  # metres driven while accelerating
    t = np.arange(int((ACCELERATION_S + max(total - ramp, 0.0) / speed) / period) + 1) * period
    s = np.where(t < ACCELERATION_S, 0.5 * speed / ACCELERATION_S * t ** 2, ramp + speed * (t - ACCELERATION_S))
    s = s[s <= total]
    return s if scans is None else s[:scans]


def town_drive(world: World, scans: int = None, speed: float = 7.0, period: float = 0.1,
               height: float = 1.7) -> list:
    """4×4 sensor-to-world poses of the drive (see the module's docstring) through a town of the world's
    size: from rest up to `speed` m/s in ACCELERATION_S seconds (as a recording starts: odometry's
    constant-velocity guess starts at rest too), a scan every `period` s, the whole drive unless `scans`
    is given (fewer)."""
    half = world.half_size
    straight = half - 8.0 - LANE  # from 8 m inside the town's edge to where the turn starts
    arc = math.pi / 2 * TURN_RADIUS
    total = 2 * straight + arc
    poses = []
    for s in _distances(total, speed, period, scans):
        if s <= straight:  # along +x on y = −LANE
            x, y, yaw = -LANE - straight + s, -LANE, 0.0
        elif s <= straight + arc:  # the left turn about (−LANE, +LANE)
            angle = (s - straight) / TURN_RADIUS
            x, y, yaw = -LANE + TURN_RADIUS * math.sin(angle), LANE - TURN_RADIUS * math.cos(angle), angle
        else:  # along +y on x = +LANE
            x, y, yaw = LANE, LANE + s - straight - arc, math.pi / 2
        poses.append(pose_matrix(x, y, height, yaw))
    return poses
