"""A reader's scans with scene flow estimated from the scans before and after each (`--flow estimate`)."""
from collections import OrderedDict
from dataclasses import asdict, replace

import numpy as np

from ..core.errors import TibkiError
from ..core.scan_input import apply_pose
from ..readers.scan import ScanList, WrappedReader
from .estimate import FlowEstimation, estimate_flow, object_points, open3d

CACHED_SCANS = 3  # a scan, the one before and the one after: what an in-order run reads again


class EstimatedFlowReader(WrappedReader):
    """The wrapped reader's scans, each with the flow `estimate_flow` gives from the dataset's scans just
    before and after it (index ± 1, whatever scans a run selects: flow is the motion over one scan interval).
    Flow the dataset carries is replaced. The scans must be labelled: the moving objects are found by class."""

    estimates_flow = True

    def __init__(self, reader, settings: FlowEstimation):
        super().__init__(reader)
        if self.dim != 3:
            raise TibkiError("--flow estimate registers objects in 3-D; this dataset's scans are "
                             f"{self.dim}-D")
        open3d()  # a missing library is said before any scan is read
        self.settings, self.has_flow = settings, True
        self._read = OrderedDict()  # index → (Scan, ObjectPoints), the last CACHED_SCANS read

    def __getstate__(self):  # a Dask worker gets the reader without the cache
        return {**self.__dict__, "_read": OrderedDict()}

    def summary(self) -> dict:
        """The reader's summary and how flow was estimated (every FlowEstimation setting)."""
        settings = {**asdict(self.settings), "moving_classes": list(self.settings.moving_classes)}
        return {**self.reader.summary(), "flow": {"estimated": True, **settings}}

    def __getitem__(self, index: int):
        scan, current = self._scan_and_objects(index)
        near = [self._scan_and_objects(i)[1] if 0 <= i < len(self) else None for i in (index + 1, index - 1)]
        flow = estimate_flow(current, len(scan.points), near[0], near[1], self.settings)
        if not scan.world_frame:  # the flow in the frame of the points, as readers give it
            flow = flow @ np.asarray(scan.pose, np.float64)[:3, :3]
        return replace(scan, flow=flow.astype(np.float32))

    def _scan_and_objects(self, index: int) -> tuple:
        """Scan `index` and its clustered moving-class points, kept for the next calls (an in-order run reads
        each scan once)."""
        if index not in self._read:
            scan = self.reader[index]
            if scan.labels is None:
                raise TibkiError(f"{scan.source or f'scan {index}'}: --flow estimate finds moving objects by their "
                                 f"labels, and this scan has none")
            points = np.asarray(scan.points, np.float64)
            if not scan.world_frame:
                points = apply_pose(points, scan.pose, 3)[0]
            self._read[index] = scan, object_points(points, np.asarray(scan.labels), self.settings)
            while len(self._read) > CACHED_SCANS:
                self._read.popitem(last=False)  # the first read: in order, index − 2 (index + 1 is read next)
        return self._read[index]


def with_estimated_flow(scans, moving_classes, **settings) -> list:
    """The Scan records (consecutive, 3-D, labelled) again, each with the flow estimated from its
    neighbours in the list (FlowEstimation's fields as keyword arguments)."""
    reader = EstimatedFlowReader(ScanList(scans), FlowEstimation(tuple(moving_classes), **settings))
    return [reader[i] for i in range(len(reader))]
