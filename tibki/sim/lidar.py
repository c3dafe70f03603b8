"""A spinning LiDAR cast against a World's exact surfaces (World.raycast, a Taichi kernel).

Beams × azimuth steps over a vertical field of view, maximum range, Gaussian range noise,
random dropouts, and per-point class labels with an optional confusion rate (a noisy
segmentation network). Scans come out as the readers' Scan records (world-frame points).
"""
from dataclasses import dataclass

import numpy as np

from ..core.errors import TibkiError
from ..readers.scan import Scan
from .synthetic import lidar_directions
from .moving import DynamicWorld
from .world import NUM_CLASSES


@dataclass
class Lidar:
    """Sensor model.

    beams: rows; azimuths: steps per revolution; fov_up / fov_down: elevation limits
    (degrees); max_range: returns farther are lost (m); range_noise: σ of Gaussian range
    noise (m); dropout: probability that a beam returns nothing; label_confusion: probability
    that a hit's label is replaced by another surface class; report_no_return: give beams
    without a return to the map as free space up to max_range (Scan.free_beams).
    """

    beams: int = 32
    azimuths: int = 1024
    fov_up: float = 15.0
    fov_down: float = -25.0
    max_range: float = 30.0
    range_noise: float = 0.02
    dropout: float = 0.0
    label_confusion: float = 0.0
    report_no_return: bool = False

    def __post_init__(self):
        if self.beams < 1 or self.azimuths < 1:
            raise TibkiError(f"lidar needs beams ≥ 1 and azimuths ≥ 1, got {self.beams}, {self.azimuths}")
        if not self.fov_down <= self.fov_up or self.max_range <= 0 or self.range_noise < 0:
            raise TibkiError(f"lidar fov_down ≤ fov_up, max_range > 0, range_noise ≥ 0 needed; got "
                             f"{self.fov_down}, {self.fov_up}, {self.max_range}, {self.range_noise}")
        for name in ("dropout", "label_confusion"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise TibkiError(f"lidar {name} must lie in [0, 1], got {getattr(self, name)}")

    def directions(self) -> np.ndarray:
        """(beams·azimuths, 3) unit directions in the sensor frame."""
        return lidar_directions(self.beams, self.azimuths, self.fov_up, self.fov_down)


def simulate_scan(world, lidar: Lidar, pose, rng=None, index: int = 0) -> Scan:
    """One scan from the 4×4 sensor-to-world pose: world-frame hits, their labels, and (when the
    lidar reports them) the ends of beams without a return.

    A DynamicWorld is cast as it is at the scan's time (index · scan_period), and each point gets
    its exact scene flow in Scan.flow: the displacement of its surface point until the next scan
    (metres per scan interval, 0 on the static scene). A static World's scans have no flow.
    """
    rng = rng if rng is not None else np.random.default_rng(index)
    pose = np.asarray(pose, np.float64)
    directions = lidar.directions() @ pose[:3, :3].T
    origin = pose[:3, 3]
    moving = isinstance(world, DynamicWorld)
    time = world.scan_time(index) if moving else 0.1 * index
    scene = world.at(time) if moving else world
    distance, which = scene.cast(origin, directions)
    labels = np.zeros(len(which), np.int32)
    labels[which >= 0] = scene.labels[which[which >= 0]]
    if lidar.range_noise > 0:
        distance = distance + rng.normal(0.0, lidar.range_noise, len(distance))
    returned = np.isfinite(distance) & (distance > 0) & (distance < lidar.max_range)
    if lidar.dropout > 0:
        returned &= rng.uniform(size=len(distance)) >= lidar.dropout
    labels = labels[returned]
    if lidar.label_confusion > 0:
        classes = world.num_classes if moving else NUM_CLASSES
        confused = rng.uniform(size=len(labels)) < lidar.label_confusion
        shift = rng.integers(1, classes - 1, int(confused.sum()))  # another surface class 1 … K−1
        labels[confused] = (labels[confused] - 1 + shift) % (classes - 1) + 1
    points = origin + directions[returned] * distance[returned, None]
    free_beams = None
    if lidar.report_no_return:
        free_beams = (origin + directions[~returned] * lidar.max_range).astype(np.float32)
    flow = None
    if moving:
        flow = world.flow_of(which[returned], time, world.scan_time(index + 1), points).astype(np.float32)
    return Scan(points=points.astype(np.float32), pose=pose, labels=labels.astype(np.int64), timestamp=time,
                world_frame=True, source=f"{world.name}:{world.seed} scan {index}", free_beams=free_beams, flow=flow)


def simulate(world, lidar: Lidar, poses, seed: int = 0) -> list:
    """Scans from every pose of a trajectory (scan i at pose i, and for a DynamicWorld at its
    time i · scan_period); reproducible from the seed."""
    rng = np.random.default_rng(seed)
    return [simulate_scan(world, lidar, pose, rng, i) for i, pose in enumerate(poses)]
