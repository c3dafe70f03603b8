"""The fusion loop: scans from a reader into one map, with counts by reason and timing (FuseReport).

Reads no scans itself (readers do) and writes nothing: the outputs (tibki/run/outputs.py) and the
checkpoints (tibki/run/checkpoints.py) are apart, so the CLI, scripts and Dask tasks share this loop.
"""
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ..core.config import MapConfig
from ..core.errors import TibkiError
from ..core.map import BKIMap
from ..models import scan_inputs

NO_DROPS = {"nonfinite": 0, "out_of_extent": 0, "max_range": 0, "sensor_origin": 0}


@dataclass
class FuseReport:
    """What a fusion run did: counts by reason, skipped scans, timings."""

    scans_fused: int = 0
    points_in: int = 0
    points_dropped: dict = field(default_factory=lambda: dict(NO_DROPS))
    training_points: int = 0
    seconds_fuse: float = 0.0
    skipped: list = field(default_factory=list)  # {"scan": i, "source": ..., "error": ...}

    def add(self, stats) -> None:
        """Count one scan's ScanStats."""
        self.scans_fused += 1
        self.points_in += stats.points_in
        self.points_dropped["nonfinite"] += stats.dropped_nonfinite
        self.points_dropped["out_of_extent"] += stats.dropped_out_of_extent
        self.points_dropped["max_range"] += stats.dropped_max_range
        self.points_dropped["sensor_origin"] += stats.dropped_sensor_origin
        self.training_points += stats.training_points

    def combine(self, other: "FuseReport") -> "FuseReport":
        """The report of both runs (of disjoint scans) together."""
        dropped = {k: self.points_dropped[k] + other.points_dropped[k] for k in self.points_dropped}
        return FuseReport(self.scans_fused + other.scans_fused, self.points_in + other.points_in, dropped,
                          self.training_points + other.training_points, self.seconds_fuse + other.seconds_fuse,
                          sorted(self.skipped + other.skipped, key=lambda s: s["scan"]))

    def to_dict(self) -> dict:
        """Plain dict for JSON."""
        return {"scans_fused": self.scans_fused, "points_in": self.points_in,
                "points_dropped": dict(self.points_dropped), "training_points": self.training_points,
                "seconds_fuse": self.seconds_fuse, "skipped_scans": list(self.skipped)}

    @classmethod
    def from_dict(cls, values: dict) -> "FuseReport":
        """Inverse of to_dict (for resuming)."""
        return cls(scans_fused=values["scans_fused"], points_in=values["points_in"],
                   points_dropped={**NO_DROPS, **values["points_dropped"]}, training_points=values["training_points"],
                   seconds_fuse=values["seconds_fuse"], skipped=list(values["skipped_scans"]))


# How summaries and messages name the reasons a point is dropped (FuseReport.points_dropped's keys).
DROP_REASONS = {"nonfinite": "not finite", "out_of_extent": "outside the map extent",
                "max_range": "beyond max_range", "sensor_origin": "at the sensor origin"}


def _dropped_text(dropped: dict) -> str:
    """'3 not finite, 0 outside the map extent, …' of a {reason: count} dict."""
    return ", ".join(f"{count} {DROP_REASONS.get(reason, reason)}" for reason, count in dropped.items())


def unusable_scan(stats) -> Optional[str]:
    """Why a fused scan put nothing into the map (its points' fate by reason), or None when it did."""
    if stats.training_points > 0:
        return None
    if stats.points_in == 0:
        return "no usable point: the scan holds no point"
    dropped = {name[len("dropped_"):]: value for name, value in vars(stats).items() if name.startswith("dropped_")}
    return f"no usable point: {stats.points_in} in, {_dropped_text(dropped)}"


def nothing_fused(report: "FuseReport", scans: int) -> Optional[str]:
    """Why a run put nothing into the map (for the one-line error), or None when it did."""
    if report.training_points > 0:
        return None
    return (f"nothing was fused: {scans} scan(s) selected, {len(report.skipped)} skipped as unreadable, "
            f"{report.points_in} points read, of which {_dropped_text(report.points_dropped)}")


def warm_up(config: MapConfig) -> None:
    """Compile the kernels a map of this kind uses, on a throwaway map of the same kind."""
    dim = config.dim
    m = BKIMap(config.replace(keep_training=False))
    try:
        origin = np.asarray(config.center_m)
        hits = origin + np.eye(dim)[:1] * max(2 * config.free_resolution, 3 * config.resolution)
        labels = np.ones(1, np.int32)
        inputs = scan_inputs(config)  # what the map's models need of each scan
        temporal = {"flow": np.zeros_like(hits)} if "flow" in inputs else {}
        if "time" in inputs:
            temporal["time"] = 0.0
        m.insert_scan(hits, origin=origin, labels=labels, **temporal)
        m.extract()
        m.query(hits)
    finally:
        m.destroy()


def holds_no_point(scan) -> bool:
    """Whether a scan has neither a point (an empty file, or one whose every return lay at the sensor
    origin) nor a beam without a return: the map refuses such input, so fuse_scans stands in for it."""
    points, free = getattr(scan, "points", None), getattr(scan, "free_beams", None)
    return points is not None and np.size(points) == 0 and (free is None or np.size(free) == 0)


def _one_nan_point(scan):
    """The scan with one non-finite point in place of none (and a label and flow for it): the map takes it
    as it takes an all-NaN scan (the point is dropped, the scan counts as inserted: a map that forgets
    or propagates per scan moves on), where an empty point array would be refused."""
    import dataclasses

    dim = np.asarray(scan.pose).shape[0] - 1
    nan = np.full((1, dim), np.nan, np.float32)
    return dataclasses.replace(scan, points=nan, labels=np.ones(1, np.int32), flow=nan.copy(), free_beams=None)


def use_scan(use: Callable, scan):
    """use(scan)'s ScanStats; a scan that holds no point counts as fused with 0 points in (the map gets
    it as an all-NaN scan), where the map would refuse it and end the run."""
    if not holds_no_point(scan):
        return use(scan)
    stats = use(_one_nan_point(scan))
    stats.points_in -= 1
    stats.dropped_nonfinite -= 1
    return stats


def fuse_scans(bki_map: BKIMap, reader, indices, report: FuseReport, on_error: str = "raise",
               progress: Optional[Callable] = None, checkpoint: Optional[Callable] = None,
               use: Optional[Callable] = None, warn: Optional[Callable] = None,
               observe: Optional[Callable] = None) -> FuseReport:
    """Fuse reader[i] for i in indices into bki_map, counting into report.

    on_error "skip" records a scan that cannot be read or inserted and goes on; "raise"
    re-raises. progress(i, stats) is called after each scan; checkpoint(position) after each
    scan too, where position is how many of `indices` are done. use(scan) → ScanStats replaces
    the insertion (e.g. to collect training sets instead). warn(message) hears of each scan that
    put no point into the map (all non-finite, outside the extent or beyond max_range, or none at all:
    an empty scan is fused as an all-NaN one). observe(scan) sees each scan read, before it is fused.
    """
    use = use or (lambda scan: scan.insert_into(bki_map, out_of_extent="drop"))
    for position, index in enumerate(indices):
        try:
            scan = reader[index]
            if observe is not None:
                observe(scan)
            start = time.perf_counter()
            stats = use_scan(use, scan)
            report.seconds_fuse += time.perf_counter() - start
        except (TibkiError, OSError, ValueError) as exc:
            if on_error != "skip":
                raise
            report.skipped.append({"scan": int(index), "source": reader.source_of(index),
                                   "error": str(exc)})
            stats = None
        if stats is not None:
            report.add(stats)
            reason = unusable_scan(stats)
            if reason is not None and warn is not None:
                warn(f"scan {index} ({reader.source_of(index)}): {reason}")
        if progress is not None:
            progress(index, stats)
        if checkpoint is not None:
            checkpoint(position + 1)
    return report
