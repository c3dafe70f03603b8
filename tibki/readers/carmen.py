"""CARMEN 2-D laser logs (FLASER / RLASER lines with the laser pose), plain or gzip.

FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta timestamp host logger_timestamp.
Bearings span −90° … +90° over the n readings. A reading at or above no_return (the
log's maximum value) has no return: its beam is free space only.
"""
import gzip
from pathlib import Path

import numpy as np

from ..errors import ScanError
from .scan import Scan, ScanReader

LASER_TAGS = ("FLASER", "RLASER")


class CarmenLog(ScanReader):
    """The laser scans of a CARMEN log as 2-D world-frame Scans (hits and no-return beams)."""

    def __init__(self, path, no_return: float = None, fov_deg: float = 180.0):
        self.path = Path(path)
        if not self.path.is_file():
            raise ScanError(f"CARMEN log '{self.path}' does not exist")
        opener = gzip.open if self.path.suffix == ".gz" else open
        self.records = []
        try:
            with opener(self.path, "rt") as handle:
                for number, line in enumerate(handle, 1):
                    if line.startswith(LASER_TAGS):
                        self.records.append(self._parse(line, number))
        except (OSError, EOFError, UnicodeDecodeError) as exc:
            raise ScanError(f"cannot read CARMEN log '{self.path}': {exc}") from None
        if not self.records:
            raise ScanError(f"CARMEN log '{self.path}' has no FLASER/RLASER lines")
        self.no_return = no_return if no_return is not None else max(r[0].max() for r in self.records)
        self.fov = np.radians(fov_deg)

    def _parse(self, line: str, number: int):
        parts = line.split()
        try:
            n = int(parts[1])
            ranges = np.array(parts[2:2 + n], dtype=np.float64)
            x, y, theta = (float(v) for v in parts[2 + n:5 + n])
            timestamp = float(parts[8 + n]) if len(parts) > 8 + n else float(number)
        except (ValueError, IndexError):
            raise ScanError(f"CARMEN log '{self.path}' line {number}: malformed {parts[0]} record") from None
        if len(ranges) != n:
            raise ScanError(f"CARMEN log '{self.path}' line {number}: {n} readings announced, {len(ranges)} found")
        return ranges, np.array([x, y, theta]), timestamp

    def __len__(self) -> int:
        return len(self.records)

    def source_of(self, index: int) -> str:
        """The log and record of scan `index`."""
        return f"{self.path} record {index}"

    def __getitem__(self, index: int) -> Scan:
        ranges, (x, y, theta), timestamp = self.records[index]
        bearings = theta + np.linspace(-self.fov / 2, self.fov / 2, len(ranges))
        ends = np.column_stack([x + ranges * np.cos(bearings), y + ranges * np.sin(bearings)])
        no_return = ranges >= self.no_return
        pose = np.array([[np.cos(theta), -np.sin(theta), x], [np.sin(theta), np.cos(theta), y], [0, 0, 1.0]])
        return Scan(points=ends[~no_return].astype(np.float32), pose=pose, timestamp=timestamp,
                    world_frame=True, source=self.source_of(index),
                    free_beams=ends[no_return].astype(np.float32))
