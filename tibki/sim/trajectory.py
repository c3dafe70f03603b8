"""Sensor trajectories through a World: a drive around its centre, and station keeping."""
import math

import numpy as np


def pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4×4 sensor-to-world pose at (x, y, z) heading `yaw` (rad), level."""
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [x, y, z]
    return pose


def loop_trajectory(world, scans: int, fraction: float = 1.0, height: float = 1.7) -> list:
    """`scans` poses evenly along `fraction` of the circle of radius 0.45·half_size that the
    procedural worlds keep clear, heading along the circle."""
    radius = 0.45 * world.half_size
    angles = np.linspace(0.0, 2 * math.pi * fraction, scans, endpoint=fraction < 1.0)
    return [pose_matrix(radius * math.cos(a), radius * math.sin(a), height, a + math.pi / 2) for a in angles]


def station_poses(world, scans: int, height: float = 1.7) -> list:
    """The same pose `scans` times (station keeping: one area observed again and again)."""
    return [pose_matrix(0.45 * world.half_size, 0.0, height, math.pi / 2)] * scans
