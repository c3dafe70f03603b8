"""The registration libraries that place scans: KISS-ICP and small_gicp, behind the extra tibki[odometry].

An odometer takes the scans of one drive in order, each in its sensor frame, and returns each scan's
sensor-to-world pose (the first scan's frame is the world). Both keep a local map of the scans before
and predict each pose by constant velocity, as LiDAR odometry does:

- "kiss-icp": KISS-ICP (Vizzo et al., RA-L 2023), point-to-point ICP against a voxel hash map with an
  adaptive threshold; the odometry most people in the field reach for first. Its scans here carry no
  per-point times, so de-skewing is off.
- "small-gicp": small_gicp's VGICP (Koide, 2024) against a Gaussian voxel map: plane-to-plane, which
  keeps track along flat facades where point-to-point ICP slides (measured on the simulated town of
  tibki.sim.town: see benchmarks/results/odometry.md).
"""
import importlib.metadata
from dataclasses import asdict, dataclass, replace
from typing import Optional

import numpy as np

from ..core.errors import TibkiError

EXTRA = "pip install 'tibki[odometry]'"
DEFAULT_RANGE_M = 100.0  # KISS-ICP's default range, taken where the map keeps every hit


@dataclass(frozen=True)
class OdometrySettings:
    """Which odometer, and its settings: voxel_size (m) of its local map (None: the odometer's default,
    KISS-ICP's max_range / 100, small_gicp's 1 m), max_range (m) of the points it registers (None: the
    map's max_range, or DEFAULT_RANGE_M where the map keeps every hit: for_map), threads (0: all)."""

    method: str = "kiss-icp"
    voxel_size: Optional[float] = None
    max_range: Optional[float] = None
    threads: int = 0

    def __post_init__(self):
        if self.method not in ODOMETERS:
            raise TibkiError(f"unknown odometry {self.method!r}; choose one of {', '.join(ODOMETERS)}")
        if self.voxel_size is not None and not self.voxel_size > 0:
            raise TibkiError(f"--odometry-voxel must be > 0 metres, got {self.voxel_size}")
        if self.max_range is not None and not self.max_range > 0:
            raise TibkiError(f"the odometry's max range must be > 0 metres, got {self.max_range}")

    def for_map(self, config) -> "OdometrySettings":
        """These settings with max_range filled in from a MapConfig where it is left open."""
        if self.max_range is not None:
            return self
        return replace(self, max_range=config.max_range if config.max_range > 0 else DEFAULT_RANGE_M)

    @property
    def voxel(self) -> float:
        """The voxel size it uses."""
        if self.max_range is None:
            raise TibkiError("odometry settings without a max range (OdometrySettings.for_map fills it in)")
        return self.voxel_size if self.voxel_size is not None else ODOMETERS[self.method].default_voxel(self)

    def record(self) -> dict:
        """The settings as a run's summary.json records them (with the library and its version)."""
        odometer = ODOMETERS[self.method]
        try:
            version = importlib.metadata.version(odometer.package)
        except importlib.metadata.PackageNotFoundError:
            version = None
        return {**asdict(self), "voxel_size": self.voxel, "library": odometer.package, "version": version}


def _library(module: str, method: str):
    """The registration library's module, or a one-line error naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise TibkiError(f"--odometry {method} needs the {module} package: {EXTRA}") from None


class KissIcp:
    """KISS-ICP's pipeline (kiss_icp.kiss_icp.KissICP), de-skewing off."""

    package = "kiss-icp"

    @staticmethod
    def default_voxel(settings: OdometrySettings) -> float:
        return settings.max_range / 100.0  # KISS-ICP's own rule

    def __init__(self, settings: OdometrySettings):
        _library("kiss_icp", settings.method)
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        config = KISSConfig()
        config.data.deskew = False
        config.data.max_range = settings.max_range
        config.data.min_range = 0.0
        config.mapping.voxel_size = settings.voxel
        config.registration.max_num_threads = settings.threads
        self.pipeline = KissICP(config)

    def register(self, points: np.ndarray) -> np.ndarray:
        """The 4×4 pose of the next scan ((N, 3) float64 points in its sensor frame)."""
        self.pipeline.register_frame(points, np.zeros(len(points)))
        return self.pipeline.last_pose.copy()


class SmallGicp:
    """Scan-to-map VGICP of small_gicp: a Gaussian voxel map of the registered scans, each new scan
    (down-sampled to a quarter of the voxel) aligned to it from the constant-velocity guess."""

    package = "small_gicp"

    @staticmethod
    def default_voxel(settings: OdometrySettings) -> float:
        return 1.0

    def __init__(self, settings: OdometrySettings):
        self.gicp = _library("small_gicp", settings.method)
        self.settings = settings
        self.threads = settings.threads or _cpu_count()
        self.local_map = self.gicp.GaussianVoxelMap(settings.voxel)
        self.pose, self.step = np.eye(4), np.eye(4)
        self.started = False

    def register(self, points: np.ndarray) -> np.ndarray:
        """The 4×4 pose of the next scan ((N, 3) float64 points in its sensor frame)."""
        voxel = self.settings.voxel
        near = points[np.einsum("ij,ij->i", points, points) <= self.settings.max_range ** 2]
        cloud, _ = self.gicp.preprocess_points(near, voxel / 4, num_threads=self.threads)
        if self.started:
            guess = self.pose @ self.step
            result = self.gicp.align(self.local_map, cloud, guess, max_correspondence_distance=voxel,
                                     num_threads=self.threads, max_iterations=30)
            pose = np.asarray(result.T_target_source)
            self.step, self.pose = np.linalg.inv(self.pose) @ pose, pose
        self.started = True
        self.local_map.insert(cloud, self.pose)
        return self.pose.copy()


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


ODOMETERS = {"kiss-icp": KissIcp, "small-gicp": SmallGicp}


def make_odometer(settings: OdometrySettings):
    """A fresh odometer of the settings' method (a one-line error when its library is missing)."""
    return ODOMETERS[settings.method](settings)
