"""A small analytic world and LiDAR for examples, tests and benchmarks (no data download).

The world is a box room (floor, ceiling, walls) holding axis-aligned boxes and spheres;
rays are cast exactly in numpy. Each surface carries a semantic class:
1 floor, 2 wall/ceiling, 3 box, 4 sphere.
"""
from dataclasses import dataclass, field

import numpy as np

FLOOR, WALL, BOX, SPHERE = 1, 2, 3, 4
NUM_CLASSES = 5  # free space + the four surface classes


@dataclass
class RoomWorld:
    """Room [−half_x, half_x] × [−half_y, half_y] × [0, height] with boxes and spheres inside."""

    half_x: float = 15.0
    half_y: float = 10.0
    height: float = 4.0
    boxes: list = field(default_factory=lambda: [((3.0, 2.0, 0.0), (4.5, 3.5, 2.5)),
                                                 ((-6.0, -4.0, 0.0), (-4.0, -1.0, 1.2)),
                                                 ((-2.0, 5.0, 0.0), (-1.5, 5.5, 4.0))])
    spheres: list = field(default_factory=lambda: [((6.0, -5.0, 1.0), 1.0), ((-8.0, 4.0, 2.0), 0.7)])

    def raycast(self, origin, directions):
        """Distance to the first surface along each unit direction, and that surface's class."""
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            lo = np.array([-self.half_x, -self.half_y, 0.0])
            hi = np.array([self.half_x, self.half_y, self.height])
            exits = np.where(d > 0, (hi - o) * inv, np.where(d < 0, (lo - o) * inv, np.inf))
            t = exits.min(axis=1)
            label = np.where(exits.argmin(axis=1) == 2, np.where(d[:, 2] < 0, FLOOR, WALL), WALL)
            for box_lo, box_hi in self.boxes:
                t1, t2 = (np.array(box_lo) - o) * inv, (np.array(box_hi) - o) * inv
                near = np.nanmax(np.minimum(t1, t2), axis=1)
                far = np.nanmin(np.maximum(t1, t2), axis=1)
                hit = (near <= far) & (near > 0) & (near < t)
                t, label = np.where(hit, near, t), np.where(hit, BOX, label)
            for center, radius in self.spheres:
                oc = o - np.array(center)
                b = d @ oc
                disc = b * b - (oc @ oc - radius * radius)
                near = -b - np.sqrt(np.maximum(disc, 0.0))
                hit = (disc > 0) & (near > 0) & (near < t)
                t, label = np.where(hit, near, t), np.where(hit, SPHERE, label)
        return t, label.astype(np.int32)


def lidar_directions(beams: int = 64, azimuths: int = 2048, fov_up: float = 15.0, fov_down: float = -25.0):
    """Unit directions of a spinning LiDAR: beams × azimuths, elevation in [fov_down, fov_up] degrees."""
    elevation = np.radians(np.linspace(fov_down, fov_up, beams))
    azimuth = np.linspace(0.0, 2 * np.pi, azimuths, endpoint=False)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)


def synthetic_scan(world: RoomWorld = None, origin=(0.0, 0.0, 1.5), beams: int = 64, azimuths: int = 2048,
                   max_range: float = 30.0, noise: float = 0.0, seed: int = 0):
    """World-frame hit points (N, 3) float32 and labels (N,) of one LiDAR scan from `origin`.

    Beams without a return within max_range are left out; noise is the σ of Gaussian range noise.
    """
    world = world or RoomWorld()
    directions = lidar_directions(beams, azimuths)
    distance, label = world.raycast(origin, directions)
    if noise > 0:
        distance = distance + np.random.default_rng(seed).normal(0.0, noise, len(distance))
    keep = np.isfinite(distance) & (distance > 0) & (distance < max_range)
    points = np.asarray(origin) + directions[keep] * distance[keep, None]
    return points.astype(np.float32), label[keep]


def drive(world: RoomWorld = None, scans: int = 5, beams: int = 16, azimuths: int = 360, seed: int = 0):
    """A short drive through the room: list of (points, labels, origin) with light range noise."""
    world = world or RoomWorld()
    xs = np.linspace(-0.6 * world.half_x, 0.6 * world.half_x, scans)
    out = []
    for i, x in enumerate(xs):
        origin = np.array([x, 0.3 * np.sin(i), 1.5])
        points, labels = synthetic_scan(world, origin, beams, azimuths, noise=0.02, seed=seed + i)
        out.append((points, labels, origin))
    return out
