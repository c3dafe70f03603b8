"""The one record every reader yields."""
from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass
class Scan:
    """One range scan.

    points: (N, dim) float32, in the world frame when `world_frame`, else in the sensor frame;
    pose: (dim+1)×(dim+1) sensor-to-world transform; labels: (N,) ints or None;
    timestamp: seconds; source: where it came from (file name), for error messages;
    free_beams: ends of beams that returned nothing, used as free space only.
    """

    points: np.ndarray
    pose: np.ndarray
    labels: Optional[np.ndarray] = None
    timestamp: float = 0.0
    world_frame: bool = True
    source: str = ""
    free_beams: Optional[np.ndarray] = None  # ends of beams without a return (same frame as points)

    @property
    def origin(self) -> np.ndarray:
        """Sensor origin in the world frame."""
        dim = self.pose.shape[0] - 1
        return self.pose[:dim, dim].copy()

    def map_arguments(self, bki_map) -> dict:
        """The keyword arguments of bki_map.insert_scan / training_from_scan for this scan. An
        occupancy map (num_class 2) takes every hit as occupied, whatever classes the labels name."""
        frame = {"origin": self.origin} if self.world_frame else {"pose": self.pose}
        labels = self.labels if bki_map.num_class > 2 else None
        return dict(points=self.points, labels=labels, free_beams=self.free_beams, **frame)

    def insert_into(self, bki_map, **kwargs):
        """Fuse this scan into a map; returns its ScanStats."""
        return bki_map.insert_scan(**self.map_arguments(bki_map), **kwargs)


class ScanReader:
    """What every reader shares: iteration, and for file-per-scan readers len() and source_of()."""

    files: list = []

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def source_of(self, index: int) -> str:
        """Where scan `index` comes from (its file), for messages."""
        return str(self.files[index])
