"""A drive placed by odometry: register scans in order, check the track, and read the scans with it.

`track_scans` registers every scan from the first to the last one fused (consecutive scans, whatever
--stride picks: odometry needs the frame rate) and checks each pose as it comes:
- overlap: the share of the scan's points (in voxels of the odometer's size) that fall into voxels the
  OVERLAP_WINDOW scans before it filled. A scan placed where it belongs shares most of what it sees with
  the scans just before (0.8–1.0 on the simulated town and on KITTI); one placed wrongly does not.
- jump: the change of the motion between two scans from the motion between the two before (what a
  constant-velocity guess misses): a vehicle's is centimetres at 10 Hz; metres, or tens of degrees,
  is a registration that jumped.
A scan that fails either stops the run with an error naming it, before any scan is fused: a smeared
map is worse than none.
"""
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.errors import TibkiError
from ..core.scan_input import apply_pose
from ..evaluation.compare import union_of
from ..kernels.keys import pack_keys
from ..readers.scan import WrappedReader
from .odometers import OdometrySettings, make_odometer

MIN_OVERLAP = 0.5  # below this share of a scan's voxels seen by the scans before it, odometry lost track
OVERLAP_WINDOW = 10  # scans before each one whose voxels the overlap counts
MAX_JUMP_M = 2.0  # change of the motion between scans, metres …
MAX_JUMP_DEG = 15.0  # … and degrees, beyond which a registration jumped
POSES_FILE = "poses.txt"


@dataclass
class OdometryTrack:
    """Sensor-to-world poses of scans first … first + len(poses) − 1, and how each was checked."""

    settings: OdometrySettings
    first: int
    poses: np.ndarray  # (n, 4, 4)
    overlap: list = field(default_factory=list)  # per scan after the first
    seconds: float = 0.0

    def pose_of(self, index: int) -> np.ndarray:
        """The pose of scan `index` (one of the tracked scans)."""
        return self.poses[index - self.first]

    @property
    def last(self) -> int:
        return self.first + len(self.poses) - 1

    def length_m(self) -> float:
        """The length of the path driven."""
        return float(np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1).sum())

    def summary(self) -> dict:
        """What a run's summary.json records of the odometry."""
        overlap = np.asarray(self.overlap)
        return {**self.settings.record(), "scans": [self.first, self.last], "poses_file": POSES_FILE,
                "path_m": round(self.length_m(), 3), "seconds": round(self.seconds, 3),
                "overlap_min": round(float(overlap.min()), 4) if overlap.size else None,
                "overlap_median": round(float(np.median(overlap)), 4) if overlap.size else None}

    def note(self) -> str:
        """One line for the run's notes."""
        values = self.summary()
        overlap = "" if values["overlap_min"] is None else f", overlap ≥ {values['overlap_min']:.2f}"
        return (f"note: odometry ({self.settings.method}, voxel {self.settings.voxel:g} m) placed scans "
                f"{self.first} … {self.last} in {self.seconds:.1f} s: path {values['path_m']:.1f} m{overlap}")

    def write(self, path) -> None:
        """The poses as a KITTI poses file (3 × 4 rows, one per scan from `first`), atomically."""
        from ..io.fileio import atomic_write

        text = "".join(" ".join(f"{v:.9g}" for v in pose[:3].reshape(-1)) + "\n" for pose in self.poses)
        atomic_write(path, lambda handle: handle.write(text.encode()))


def _voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """The distinct voxels (packed int64 keys) the points fall into."""
    cells = np.floor(points / voxel)
    cells = cells[np.all(np.abs(cells) < 1 << 20, axis=1)]  # (what pack_keys holds: ±2^20 voxels)
    return union_of([pack_keys(cells.astype(np.int64))])


def _jump(before: np.ndarray, step: np.ndarray):
    """(metres, degrees) by which a step differs from the step before it."""
    change = np.linalg.inv(before) @ step
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(change[:3, :3]) - 1) / 2))))
    return float(np.linalg.norm(change[:3, 3])), angle


def sensor_points(scan) -> np.ndarray:
    """A scan's points in its sensor frame (float64)."""
    points = np.asarray(scan.points, np.float64)
    if not scan.world_frame:
        return points
    return apply_pose(points, np.linalg.inv(np.asarray(scan.pose, np.float64)), 3)[0]


def track_scans(reader, first: int, last: int, settings: OdometrySettings, progress=None) -> OdometryTrack:
    """Register reader[first] … reader[last] in order (progress(done, total) after each); raises TibkiError
    naming the scan where the track fails its checks (module docstring)."""
    if reader.dim != 3:
        raise TibkiError(f"odometry registers 3-D scans; this dataset's scans are {reader.dim}-D")
    odometer = make_odometer(settings)
    started = time.perf_counter()
    poses, overlap, recent = [], [], []
    for index in range(first, last + 1):
        points = sensor_points(reader[index])
        points = points[np.all(np.isfinite(points), axis=1)]
        if len(points) == 0:
            raise TibkiError(f"odometry: scan {index} ({reader.source_of(index)}) holds no point to register")
        pose = odometer.register(points)
        world = points @ pose[:3, :3].T + pose[:3, 3]
        keys = _voxel_keys(world, settings.voxel)
        if recent:
            share = float(np.isin(keys, np.concatenate(recent)).mean())
            overlap.append(share)
            _check(index, reader, share, poses, pose)
        poses.append(pose)
        recent = (recent + [keys])[-OVERLAP_WINDOW:]
        if progress is not None:
            progress(index - first + 1, last - first + 1)
    return OdometryTrack(settings, first, np.asarray(poses), overlap, time.perf_counter() - started)


def _check(index: int, reader, share: float, poses: list, pose: np.ndarray) -> None:
    """Refuse a scan whose pose fails the overlap or jump check."""
    where = f"odometry lost track at scan {index} ({reader.source_of(index)})"
    advice = ("give poses (--poses FILE), try the other --odometry, a larger --odometry-voxel, or fuse the scans "
              "before it (--scans)")
    if share < MIN_OVERLAP:
        before = "the scan" if len(poses) == 1 else f"the {min(len(poses), OVERLAP_WINDOW)} scans"
        raise TibkiError(f"{where}: only {share:.0%} of its voxels were seen by {before} before it (a placed scan "
                         f"shares ≥ {MIN_OVERLAP:.0%}); {advice}")
    if len(poses) >= 2:
        before = np.linalg.inv(poses[-2]) @ poses[-1]
        metres, degrees = _jump(before, np.linalg.inv(poses[-1]) @ pose)
        if metres > MAX_JUMP_M or degrees > MAX_JUMP_DEG:
            raise TibkiError(f"{where}: its motion differs from the motion before it by {metres:.2f} m and "
                             f"{degrees:.1f}° (a vehicle's changes by centimetres between scans); {advice}")


def read_track(path, settings: OdometrySettings, first: int, count: int):
    """An OdometryTrack from a poses file an earlier run wrote (its overlap unknown), or None when the file
    does not hold `count` poses."""
    from ..readers.poses import read_kitti_poses

    path = Path(path)
    if not path.is_file():
        return None
    poses = read_kitti_poses(path)
    return OdometryTrack(settings, first, poses) if len(poses) == count else None


class PosedReader(WrappedReader):
    """A reader's scans with the odometry's poses: each scan in its sensor frame with its tracked pose."""

    def __init__(self, reader, track: OdometryTrack):
        super().__init__(reader)
        self.track = track

    def summary(self) -> dict:
        """The reader's summary and the odometry's."""
        return {**self.reader.summary(), "odometry": self.track.summary()}

    def origins(self, indices):
        """Sensor positions of those scans, from the track."""
        return np.asarray([self.track.pose_of(i)[:3, 3] for i in indices], np.float64)

    def __getitem__(self, index: int):
        scan = self.reader[index]
        if index < self.track.first or index > self.track.last:
            raise TibkiError(f"scan {index} lies outside the scans the odometry placed ({self.track.first} … "
                             f"{self.track.last})")
        pose = self.track.pose_of(index)
        if not scan.world_frame:
            return replace(scan, pose=pose)
        inverse = np.linalg.inv(np.asarray(scan.pose, np.float64))
        free = None if scan.free_beams is None else _moved(scan.free_beams, inverse)
        flow = None if scan.flow is None else np.asarray(scan.flow) @ inverse[:3, :3].T
        return replace(scan, points=_moved(scan.points, inverse), pose=pose, world_frame=False, free_beams=free,
                       flow=flow)


def _moved(points, transform: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    return apply_pose(points, transform, 3)[0].astype(points.dtype)
