"""KITTI odometry and SemanticKITTI sequences.

A sequence folder holds velodyne/NNNNNN.bin (float32 x y z intensity), calib.txt (its `Tr`
row maps LiDAR to camera 0) and poses.txt (camera-0 poses, 3×4 rows; also found at
../../poses/NN.txt). The LiDAR pose in the first LiDAR frame is Tr⁻¹ · P · Tr.
SemanticKITTI adds labels/NNNNNN.label (uint32; the lower 16 bits are the class) or a
predictions/ folder of the same form, mapped to training ids by the label-map YAML's
`learning_map`. Points whose training id is 0 (unlabelled) are left out of semantic scans.

Scene flow, in D-BKI's layout (its semantickitti_util.h: get_one_scan and kitti2pclflow): the
label folder (D-BKI's `input_label_prefix`, `predictions/`) holds NNNNNN.bin next to each
NNNNNN.label, float32 vx vy vz for each point of velodyne/NNNNNN.bin, in the same order, in the
LiDAR frame, in metres per scan interval. It is read when the label folder holds such .bin files
(or when flow=True; flow=False leaves it unread), and then every scan must have its flow file,
with exactly 3 float32 per point of its scan. The scans stay in the LiDAR frame with their pose,
and so does the flow: the map rotates points and flow with the pose's rotation. (D-BKI itself moves
its clouds with pcl::transformPointCloud, which transforms x y z only and leaves vx vy vz in the
LiDAR frame; its code uses only the speed |v|, and its propagation step, where the direction would
matter, never runs.)
"""
from pathlib import Path

import numpy as np
import yaml

from ..core.errors import ScanError
from .pcd import natural_key
from .poses import read_kitti_poses
from .scan import Scan, ScanReader


def read_calib_tr(path) -> np.ndarray:
    """4×4 LiDAR-to-camera transform from the `Tr:` row of a KITTI calib.txt."""
    path = Path(path)
    try:
        for line in path.read_text().splitlines():
            if line.startswith("Tr:"):
                values = np.array(line.split()[1:], dtype=np.float64)
                if values.shape != (12,):
                    raise ScanError(f"calib file '{path}': Tr needs 12 numbers, got {values.size}")
                tr = np.eye(4)
                tr[:3, :4] = values.reshape(3, 4)
                return tr
    except OSError as exc:
        raise ScanError(f"cannot read calib file '{path}': {exc.strerror or exc}") from None
    raise ScanError(f"calib file '{path}' has no Tr row")


def read_label_map(path) -> np.ndarray:
    """Lookup table raw class → training id from a SemanticKITTI label-map YAML (learning_map)."""
    path = Path(path)
    try:
        mapping = yaml.safe_load(path.read_text())["learning_map"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ScanError(f"label map '{path}' has no readable learning_map: {exc}") from None
    table = np.zeros(max(int(k) for k in mapping) + 1, np.int64)
    for raw, train in mapping.items():
        table[int(raw)] = int(train)
    return table


def read_flow_bin(path, count: int, scan_path) -> np.ndarray:
    """(count, 3) float32 vx vy vz of a flow file (D-BKI's predictions/NNNNNN.bin) for the `count`
    points of the scan at scan_path; a missing file, or one whose size is not 3 float32 per point, is
    an error naming the file and both counts."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size != count * 12:
            raise ScanError(f"flow file '{path}' holds {size / 12:g} flow vectors ({size} bytes) where scan "
                            f"'{scan_path}' has {count} points: it needs 3 float32 (vx vy vz) per point")
        return np.fromfile(path, dtype=np.float32).reshape(count, 3)
    except FileNotFoundError:
        raise ScanError(f"flow file '{path}' is missing: the folder holds flow files (D-BKI's layout), so "
                        f"every scan needs one") from None
    except OSError as exc:
        raise ScanError(f"cannot read flow file '{path}': {exc.strerror or exc}") from None


def read_velodyne_bin(path) -> np.ndarray:
    """(N, 3) float32 x y z of a KITTI velodyne .bin (float32 x y z intensity per point); a size
    that is not whole points (16 bytes each) is an error naming the file."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size % 16:
            raise ScanError(f"KITTI scan '{path}' is truncated or not a KITTI scan: {size} bytes is not a whole "
                            f"number of 16-byte points (float32 x y z intensity)")
        raw = np.fromfile(path, dtype=np.float32)
    except OSError as exc:
        raise ScanError(f"cannot read KITTI scan '{path}': {exc.strerror or exc}") from None
    return raw.reshape(-1, 4)[:, :3]


def default_label_folder(folder) -> str:
    """The label folder of a SemanticKITTI sequence when none is named: labels/, or predictions/ where
    only that exists (D-BKI's layout, with its flow files)."""
    folder = Path(folder)
    return "predictions" if (folder / "predictions").is_dir() and not (folder / "labels").is_dir() else "labels"


class KittiSequence(ScanReader):
    """Scans of one KITTI odometry sequence, in the LiDAR frame with their LiDAR poses.

    labels: None (occupancy), "labels" or "predictions" (SemanticKITTI) with label_map YAML.
    flow: scene flow from the label folder's NNNNNN.bin files (D-BKI's layout): None reads it when
    that folder holds .bin files, True requires them, False leaves them unread.
    unposed: poses.txt and calib.txt are not read, each scan is at the identity (for odometry to place).
    """

    def __init__(self, folder, labels: str = None, label_map=None, flow: bool = None, unposed: bool = False):
        self.folder = Path(folder)
        scans = self.folder / "velodyne"
        if not scans.is_dir():
            raise ScanError(f"KITTI sequence '{self.folder}' has no velodyne/ folder")
        self.files = sorted(scans.glob("*.bin"), key=natural_key)
        if not self.files:
            raise ScanError(f"KITTI folder '{scans}' holds no .bin scans")
        if unposed:
            self.poses = np.tile(np.eye(4), (len(self.files), 1, 1))
        else:
            self.poses = self._lidar_poses()
        self.labels = labels
        self.label_table = None
        if labels is not None:
            if label_map is None:
                raise ScanError("SemanticKITTI labels need a label-map YAML (learning_map)")
            self.label_table = read_label_map(label_map)
            if not (self.folder / labels).is_dir():
                raise ScanError(f"SemanticKITTI sequence '{self.folder}' has no {labels}/ folder")
        self.has_flow = self._flow_files(flow)

    def _lidar_poses(self) -> np.ndarray:
        """The LiDAR poses: poses.txt's camera poses through calib.txt's Tr."""
        poses_path = self.folder / "poses.txt"
        if not poses_path.is_file():
            poses_path = self.folder.parent.parent / "poses" / f"{self.folder.name}.txt"
        if not poses_path.is_file():
            raise ScanError(f"KITTI sequence '{self.folder}' has no poses.txt (nor ../../poses/{self.folder.name}.txt); "
                            f"give it, or place the scans by odometry (--odometry kiss-icp)")
        camera_poses = read_kitti_poses(poses_path)
        if len(camera_poses) < len(self.files):
            raise ScanError(f"'{poses_path}' has {len(camera_poses)} poses for {len(self.files)} scans")
        if not (self.folder / "calib.txt").is_file():
            raise ScanError(f"KITTI sequence '{self.folder}' has no calib.txt: its Tr row (LiDAR to camera) turns "
                            f"the camera poses of {poses_path.name} into LiDAR poses. Give the sequence's calib.txt, "
                            f"or read velodyne/ as a folder of scans with LiDAR poses (--format points --poses FILE)")
        tr = read_calib_tr(self.folder / "calib.txt")
        return np.linalg.inv(tr) @ camera_poses @ tr

    def _flow_files(self, flow) -> bool:
        """Whether scans read flow files: as `flow` says, or (None) when the label folder holds .bin files."""
        if flow is False:
            return False
        if self.labels is None:
            if flow:
                raise ScanError(f"KITTI sequence '{self.folder}': flow files are read from the label folder "
                                f"(predictions/NNNNNN.bin, D-BKI's layout); name it (labels='predictions')")
            return False
        found = next((self.folder / self.labels).glob("*.bin"), None) is not None
        if flow and not found:
            raise ScanError(f"SemanticKITTI folder '{self.folder / self.labels}' holds no flow files "
                            f"(NNNNNN.bin, 3 float32 vx vy vz per point)")
        return found

    def origins(self, indices):
        """The sensor positions of those scans, from poses.txt."""
        return self.poses[np.asarray(indices, dtype=np.int64), :3, 3].astype(np.float64)

    def __getitem__(self, index: int) -> Scan:
        path = self.files[index]
        points = read_velodyne_bin(path)
        labels = flow = None
        if self.has_flow:
            flow = read_flow_bin(self.folder / self.labels / (path.stem + ".bin"), len(points), path)
        if self.labels is not None:
            label_path = self.folder / self.labels / (path.stem + ".label")
            values = np.fromfile(label_path, dtype=np.uint32) if label_path.is_file() else None
            if values is None or len(values) != len(points):
                raise ScanError(f"label file '{label_path}' is missing or does not have {len(points)} labels")
            classes = (values & 0xFFFF).astype(np.int64)
            if classes.max(initial=0) >= len(self.label_table):
                raise ScanError(f"label file '{label_path}' has class {classes.max()} beyond the label map")
            labels = self.label_table[classes]
            keep = labels > 0
            points, labels = points[keep], labels[keep]
            flow = flow[keep] if flow is not None else None
        return Scan(points=np.ascontiguousarray(points), pose=self.poses[index], labels=labels,
                    timestamp=float(index), world_frame=False, source=str(path), flow=flow)
