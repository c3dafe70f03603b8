"""Pose files: KITTI (3×4 rows) and TUM (timestamp tx ty tz qx qy qz qw)."""
from pathlib import Path

import numpy as np

from ..core.errors import ScanError


def quaternion_matrix(qw, qx, qy, qz) -> np.ndarray:
    """3×3 rotation of a (normalised) quaternion."""
    norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) or 1.0
    qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
    return np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                     [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                     [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])


def matrix_quaternion(rotation) -> tuple:
    """(qw, qx, qy, qz) of a 3×3 rotation, qw ≥ 0 (inverse of quaternion_matrix)."""
    m = np.asarray(rotation, np.float64)
    # the eigenvector of the largest eigenvalue of Bar-Itzhack's symmetric matrix: stable for every rotation
    k = np.array([[m[0, 0] - m[1, 1] - m[2, 2], m[1, 0] + m[0, 1], m[2, 0] + m[0, 2], m[2, 1] - m[1, 2]],
                  [m[1, 0] + m[0, 1], m[1, 1] - m[0, 0] - m[2, 2], m[2, 1] + m[1, 2], m[0, 2] - m[2, 0]],
                  [m[2, 0] + m[0, 2], m[2, 1] + m[1, 2], m[2, 2] - m[0, 0] - m[1, 1], m[1, 0] - m[0, 1]],
                  [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], m[0, 0] + m[1, 1] + m[2, 2]]]) / 3
    qx, qy, qz, qw = np.linalg.eigh(k)[1][:, -1]
    sign = 1.0 if qw >= 0 else -1.0
    return sign * qw, sign * qx, sign * qy, sign * qz


def _rows(path: Path, width: tuple) -> np.ndarray:
    try:
        rows = np.loadtxt(path, ndmin=2, comments="#")
    except (OSError, ValueError) as exc:
        raise ScanError(f"cannot read pose file '{path}': {exc}") from None
    if rows.shape[1] not in width:
        raise ScanError(f"pose file '{path}' has {rows.shape[1]} columns per row; expected {width}")
    if not np.all(np.isfinite(rows)):
        raise ScanError(f"pose file '{path}' holds non-finite values")
    return rows


def read_kitti_poses(path) -> np.ndarray:
    """(N, 4, 4) poses from a KITTI file of 12 numbers (a 3×4 matrix) per row."""
    rows = _rows(Path(path), (12,))
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def read_tum_poses(path):
    """(N, 4, 4) poses and (N,) timestamps from a TUM file (t tx ty tz qx qy qz qw)."""
    rows = _rows(Path(path), (8,))
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for pose, (_, tx, ty, tz, qx, qy, qz, qw) in zip(poses, rows):
        pose[:3, :3] = quaternion_matrix(qw, qx, qy, qz)
        pose[:3, 3] = [tx, ty, tz]
    return poses, rows[:, 0]


def read_poses(path):
    """KITTI or TUM poses, told apart by the number of columns: (poses, timestamps or None)."""
    rows = _rows(Path(path), (8, 12))
    if rows.shape[1] == 12:
        return read_kitti_poses(path), None
    return read_tum_poses(path)
