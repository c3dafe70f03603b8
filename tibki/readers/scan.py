"""The one record every reader yields."""
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.errors import TibkiError
from ..core.scan_input import drop_sensor_origin, host_array


@dataclass
class Scan:
    """One range scan.

    points: (N, dim) float32, or float64 where the file holds it, in the world frame when `world_frame`,
    else in the sensor frame;
    pose: (dim+1)×(dim+1) sensor-to-world transform; labels: (N,) ints or None;
    timestamp: seconds; source: where it came from (file name), for error messages;
    free_beams: ends of beams that returned nothing, used as free space only;
    flow: (N, dim) scene flow of each point (metres per scan interval, same frame as points) or None.

    Points exactly at the sensor origin ((0, 0, 0) in the sensor frame, the invalid returns of
    many drivers) are no surface: every Scan leaves them out when it is made and counts them in
    dropped_sensor_origin, which its map statistics report (ScanStats.dropped_sensor_origin).
    """

    points: np.ndarray
    pose: np.ndarray
    labels: Optional[np.ndarray] = None
    timestamp: float = 0.0
    world_frame: bool = True
    source: str = ""
    free_beams: Optional[np.ndarray] = None  # ends of beams without a return (same frame as points)
    dropped_sensor_origin: int = 0
    flow: Optional[np.ndarray] = None

    def __post_init__(self):
        self.points = host_array(self.points)
        origin = self.origin if self.world_frame else None
        kept = drop_sensor_origin(self.points, origin)
        if kept is not None:
            self.points = self.points[kept]
            self.labels = np.asarray(self.labels)[kept] if self.labels is not None else None
            self.flow = host_array(self.flow)[kept] if self.flow is not None else None
            self.dropped_sensor_origin += int((~kept).sum())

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
        from ..models import scan_inputs  # (here: the models import Taichi, readers need not)

        inputs = scan_inputs(bki_map.config)  # what the map's models need (tibki/models)
        temporal = {}
        if "flow" in inputs:
            temporal["flow"] = self.flow
        if "time" in inputs:
            temporal["time"] = self.timestamp
        return dict(points=self.points, labels=labels, free_beams=self.free_beams, **frame, **temporal)

    def insert_into(self, bki_map, **kwargs):
        """Fuse this scan into a map; returns its ScanStats."""
        return self._counted(lambda: bki_map.insert_scan(**self.map_arguments(bki_map), **kwargs))

    def training_set(self, bki_map, **kwargs):
        """The TrainingSet bki_map.training_from_scan makes of this scan, without touching the map."""
        return self._counted(lambda: bki_map.training_from_scan(**self.map_arguments(bki_map), **kwargs))

    def _counted(self, make):
        """make()'s ScanStats (or TrainingSet) with the points this Scan dropped counted in; an
        input error names the scan's source."""
        try:
            result = make()
        except TibkiError as exc:
            if self.source and self.source not in str(exc):
                raise type(exc)(f"{self.source}: {exc}") from None
            raise
        stats = getattr(result, "stats", result)
        stats.points_in += self.dropped_sensor_origin
        stats.dropped_sensor_origin += self.dropped_sensor_origin
        return result


class ScanReader:
    """What every reader shares: iteration, and for file-per-scan readers len() and source_of()."""

    files: list = []
    dim: int = 3  # the dimension of its scans (a 2-D laser log says 2)
    has_flow: bool = False  # whether its scans carry scene flow (Scan.flow), as a spatiotemporal map needs
    has_timestamps: bool = False  # whether Scan.timestamp is the scan's time in seconds (not its index)
    estimates_flow: bool = False  # whether the flow is estimated from the scans (tibki.sceneflow), not read

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def source_of(self, index: int) -> str:
        """Where scan `index` comes from (its file), for messages."""
        return str(self.files[index])

    def summary(self) -> dict:
        """What the reader decided about the dataset, for a run's summary.json (nothing by default)."""
        return {}

    def origins(self, indices):
        """Sensor origins (len(indices), dim) of those scans where the reader knows its poses without
        reading the scans, else None (the default)."""
        return None


class ScanList(ScanReader):
    """Scan records held in memory (a simulator's, or any host's) as a reader."""

    def __init__(self, scans, dim: int = 3, has_timestamps: bool = True):
        self.scans = list(scans)
        self.dim, self.has_timestamps = dim, has_timestamps
        self.has_flow = bool(self.scans) and all(scan.flow is not None for scan in self.scans)

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, index: int) -> Scan:
        return self.scans[index]

    def source_of(self, index: int) -> str:
        """The scan's source, or its place in the list."""
        return self.scans[index].source or f"scan {index}"


class WrappedReader(ScanReader):
    """A reader that changes another's scans (PosedReader, EstimatedFlowReader): its length, files, policy,
    labels and sources are the wrapped reader's; subclasses give __getitem__."""

    def __init__(self, reader):
        self.reader = reader
        self.dim, self.has_flow = reader.dim, getattr(reader, "has_flow", False)
        self.has_timestamps = getattr(reader, "has_timestamps", False)

    def __len__(self) -> int:
        return len(self.reader)

    def __getattr__(self, name):  # the wrapped reader's files, policy, labels, …
        if name == "reader":  # not set yet (a copy being made): no recursion
            raise AttributeError(name)
        return getattr(self.reader, name)

    def source_of(self, index: int) -> str:
        """The wrapped reader's source of scan `index`."""
        return self.reader.source_of(index)

    def summary(self) -> dict:
        """The wrapped reader's summary."""
        return self.reader.summary()

    def origins(self, indices):
        """The wrapped reader's sensor origins of those scans (or None)."""
        return self.reader.origins(indices)
