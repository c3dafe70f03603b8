"""Folders of PCD files as the original BGKOctoMap data uses them.

Points are in the world frame; the sensor pose is the VIEWPOINT header (tx ty tz qw qx qy qz).
An optional per-point field `label` becomes the scan's labels. Read with pypcd4 (ascii,
binary and binary_compressed).
"""
import re
from pathlib import Path

import numpy as np

from ..errors import ScanError
from .poses import quaternion_matrix
from .scan import Scan, ScanReader


def natural_key(path: Path):
    """Sort key that puts scan_2 before scan_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def quaternion_pose(viewpoint) -> np.ndarray:
    """4×4 pose from a PCD VIEWPOINT (tx ty tz qw qx qy qz)."""
    tx, ty, tz, qw, qx, qy, qz = (float(v) for v in viewpoint)
    pose = np.eye(4)
    pose[:3, :3] = quaternion_matrix(qw, qx, qy, qz)
    pose[:3, 3] = [tx, ty, tz]
    return pose


class PcdFolder(ScanReader):
    """The *.pcd files of a folder in natural order (scan_2 before scan_10), as Scans."""

    def __init__(self, folder):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ScanError(f"PCD folder '{self.folder}' does not exist")
        self.files = sorted(self.folder.glob("*.pcd"), key=natural_key)
        if not self.files:
            raise ScanError(f"PCD folder '{self.folder}' holds no .pcd files")

    def __getitem__(self, index: int) -> Scan:
        return self.read(self.files[index])

    @staticmethod
    def read(path) -> Scan:
        """One PCD file as a world-frame Scan; a bad file raises ScanError naming it."""
        from pypcd4 import PointCloud

        path = Path(path)
        try:
            cloud = PointCloud.from_path(path)
            fields = list(cloud.fields)
            data = cloud.numpy()
        except Exception as exc:  # pypcd4 raises many types for corrupt files
            raise ScanError(f"cannot read PCD file '{path}': {exc}") from None
        if len(data) != cloud.metadata.points:  # pypcd4 reads a cut file whose rest is whole points
            raise ScanError(f"PCD file '{path}' holds {len(data)} points where its header says "
                            f"{cloud.metadata.points}: the file is truncated")
        missing = [f for f in "xyz" if f not in fields]
        if missing:
            raise ScanError(f"PCD file '{path}' lacks field(s) {missing}; it has {fields}")
        points = data[:, [fields.index(f) for f in "xyz"]].astype(np.float32)
        labels = data[:, fields.index("label")].astype(np.int64) if "label" in fields else None
        return Scan(points=points, pose=quaternion_pose(cloud.metadata.viewpoint), labels=labels,
                    world_frame=True, source=str(path))
