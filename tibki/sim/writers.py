"""Write simulated (or any) scans as datasets the readers take: a PCD folder or a KITTI sequence."""
from pathlib import Path

import numpy as np

from ..io.fileio import atomic_write
from ..readers.poses import matrix_quaternion
from ..core.scan_input import apply_pose


def write_pcd(path, points, viewpoint, labels=None, encoding=None, flow=None) -> None:
    """One PCD file with x y z (then float32 vx vy vz with flow, and a uint32 label field with labels:
    D-BKI's point layout) and a VIEWPOINT (tx ty tz qw qx qy qz)."""
    from pypcd4 import Encoding, PointCloud

    columns, fields = [*np.asarray(points, np.float32).T], ["x", "y", "z"]
    if flow is not None:
        columns += [*np.asarray(flow, np.float32).T]
        fields += ["vx", "vy", "vz"]
    types = [np.float32] * len(fields)
    if labels is not None:
        columns.append(np.asarray(labels, np.uint32))
        fields.append("label")
        types.append(np.uint32)
    cloud = PointCloud.from_points(columns, fields, types)
    cloud.metadata.viewpoint = tuple(float(v) for v in viewpoint)
    atomic_write(path, lambda handle: cloud.save(handle, encoding=encoding or Encoding.BINARY))


def viewpoint_of(pose) -> tuple:
    """PCD VIEWPOINT (tx ty tz qw qx qy qz) of a 4×4 pose."""
    return (*np.asarray(pose, np.float64)[:3, 3], *matrix_quaternion(np.asarray(pose)[:3, :3]))


def write_pcd_folder(scans, folder) -> Path:
    """scan_1.pcd, scan_2.pcd … in the original BGKOctoMap layout: world-frame points, the pose
    as VIEWPOINT, labels (when the scans have them) as a `label` field, scene flow (when they have
    it, rotated into the world with the points) as fields vx vy vz, as D-BKI's data has them."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, scan in enumerate(scans, 1):
        points = scan.points if scan.world_frame else _to_world(scan.points, scan.pose)
        flow = scan.flow
        if flow is not None and not scan.world_frame:
            flow = np.asarray(flow, np.float64) @ np.asarray(scan.pose, np.float64)[:3, :3].T
        write_pcd(folder / f"scan_{i}.pcd", points, viewpoint_of(scan.pose), scan.labels, flow=flow)
    return folder


def write_kitti_sequence(folder, scans_sensor, lidar_poses, tr=None, labels=None) -> Path:
    """velodyne/NNNNNN.bin, calib.txt (Tr) and poses.txt (camera-0 poses) of a KITTI sequence,
    plus labels/NNNNNN.label when labels are given."""
    folder = Path(folder)
    tr = np.eye(4) if tr is None else np.asarray(tr, np.float64)
    (folder / "velodyne").mkdir(parents=True, exist_ok=True)
    for i, points in enumerate(scans_sensor):
        data = np.column_stack([points, np.ones(len(points))]).astype(np.float32)
        atomic_write(folder / "velodyne" / f"{i:06d}.bin", lambda handle: handle.write(data.tobytes()))
        if labels is not None:
            (folder / "labels").mkdir(exist_ok=True)
            raw = (np.asarray(labels[i]).astype(np.uint32) | np.uint32(7 << 16)).tobytes()  # instance id in the upper bits
            atomic_write(folder / "labels" / f"{i:06d}.label", lambda handle: handle.write(raw))
    camera = tr @ np.asarray(lidar_poses) @ np.linalg.inv(tr)
    poses_text = "\n".join(" ".join(f"{v:.12g}" for v in row) for row in camera[:, :3, :4].reshape(len(camera), 12))
    atomic_write(folder / "poses.txt", lambda handle: handle.write((poses_text + "\n").encode()))
    calib = "P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(f"{v:.12g}" for v in tr[:3, :4].reshape(-1)) + "\n"
    atomic_write(folder / "calib.txt", lambda handle: handle.write(calib.encode()))
    return folder


def write_kitti(scans, folder) -> Path:
    """Scan records as a KITTI sequence (sensor-frame points, identity Tr)."""
    sensor = [_to_sensor(s.points, s.pose) if s.world_frame else s.points for s in scans]
    labels = [s.labels for s in scans] if all(s.labels is not None for s in scans) else None
    return write_kitti_sequence(folder, sensor, np.stack([s.pose for s in scans]), labels=labels)


def _to_sensor(points, pose) -> np.ndarray:
    return apply_pose(np.asarray(points), np.linalg.inv(pose), 3)[0]


def _to_world(points, pose) -> np.ndarray:
    return apply_pose(np.asarray(points), pose, 3)[0]
