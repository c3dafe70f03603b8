"""Folders of PLY, NPY or KITTI .bin scans in the sensor frame, with a poses file (KITTI or TUM layout)."""
from pathlib import Path

import numpy as np

from ..core.errors import ScanError
from ..core.scan_input import file_coordinates
from ..io.open3d_support import import_open3d
from .kitti import read_velodyne_bin
from .pcd import natural_key
from .poses import read_poses
from .scan import Scan, ScanReader

SUFFIXES = (".ply", ".npy", ".bin")  # .bin: KITTI's velodyne scans, float32 x y z intensity


class PointFolder(ScanReader):
    """*.ply, *.npy (N×3 or N×4 with a label column) or KITTI *.bin scans in natural order, one pose each
    (sensor to world, the poses file's rows in order); `unposed`: no poses file, each scan at the
    identity (for odometry to place, tibki.odometry)."""

    def __init__(self, folder, poses=None, unposed: bool = False):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ScanError(f"scan folder '{self.folder}' does not exist")
        self.files = sorted((p for p in self.folder.iterdir() if p.suffix in SUFFIXES), key=natural_key)
        if not self.files:
            raise ScanError(f"scan folder '{self.folder}' holds no .ply, .npy or .bin scans")
        if unposed:
            self.poses, self.timestamps = np.tile(np.eye(4), (len(self.files), 1, 1)), None
            return
        poses_path = Path(poses) if poses else self.folder / "poses.txt"
        if not poses_path.is_file():
            raise ScanError(f"scan folder '{self.folder}' needs a poses file, and '{poses_path}' does not exist: give "
                            f"one with --poses FILE (a sensor-to-world pose per scan, KITTI 3 × 4 rows or TUM lines), or place the scans by odometry "
                            f"(--odometry kiss-icp)")
        self.poses, self.timestamps = read_poses(poses_path)
        self.has_timestamps = self.timestamps is not None  # a TUM pose file has them
        if len(self.poses) < len(self.files):
            raise ScanError(f"'{poses_path}' has {len(self.poses)} poses for {len(self.files)} scans")

    def __getitem__(self, index: int) -> Scan:
        path = self.files[index]
        labels = None
        try:
            if path.suffix == ".npy":
                data = np.load(path, allow_pickle=False)
                if data.ndim != 2 or data.shape[1] not in (3, 4):
                    raise ScanError(f"NPY scan '{path}' must be N×3 or N×4 (x y z [label]), got {data.shape}")
                points = file_coordinates(data[:, :3])
                labels = data[:, 3].astype(np.int64) if data.shape[1] == 4 else None
            elif path.suffix == ".bin":
                points = read_velodyne_bin(path).astype(np.float64)
            else:
                o3d = import_open3d("PLY scans")

                cloud = o3d.io.read_point_cloud(str(path))
                points = np.asarray(cloud.points, dtype=np.float64)  # open3d keeps float64
                if len(points) == 0:
                    raise ScanError(f"PLY scan '{path}' holds no points (or is not a readable PLY file)")
        except (OSError, ValueError) as exc:
            raise ScanError(f"cannot read scan '{path}': {exc}") from None
        timestamp = float(self.timestamps[index]) if self.timestamps is not None else float(index)
        return Scan(points=points, pose=self.poses[index], labels=labels, timestamp=timestamp,
                    world_frame=False, source=str(path))
