"""Fusing a whole dataset: scans from a reader into one map, with timing and a summary.

Reads no files itself (readers do) and writes only what it is asked to (map, config,
summary, checkpoints), so the CLI and scripts share one loop.
"""
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .config import MapConfig
from .errors import TibkiError
from .kernels.posterior import STATE_NAMES
from .map import BKIMap
from .mapfile import atomic_write

CHECKPOINT_STATE = "checkpoint.json"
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


def warm_up(config: MapConfig) -> None:
    """Compile the kernels a map of this kind uses, on a throwaway map of the same kind."""
    dim = config.dim
    m = BKIMap(config.replace(keep_training=False))
    try:
        origin = np.asarray(config.center_m)
        hits = origin + np.eye(dim)[:1] * max(2 * config.free_resolution, 3 * config.resolution)
        labels = np.ones(1, np.int32)
        m.insert_scan(hits, origin=origin, labels=labels)
        m.extract()
        m.query(hits)
    finally:
        m.destroy()


def fuse_scans(bki_map: BKIMap, reader, indices, report: FuseReport, on_error: str = "raise",
               progress: Optional[Callable] = None, checkpoint: Optional[Callable] = None,
               use: Optional[Callable] = None) -> FuseReport:
    """Fuse reader[i] for i in indices into bki_map, counting into report.

    on_error "skip" records a scan that cannot be read or inserted and goes on; "raise"
    re-raises. progress(i, stats) is called after each scan; checkpoint(position) after each
    scan too, where position is how many of `indices` are done. use(scan) → ScanStats replaces
    the insertion (e.g. to collect training sets instead).
    """
    use = use or (lambda scan: scan.insert_into(bki_map, out_of_extent="drop"))
    for position, index in enumerate(indices):
        try:
            scan = reader[index]
            start = time.perf_counter()
            stats = use(scan)
            report.seconds_fuse += time.perf_counter() - start
        except (TibkiError, OSError, ValueError) as exc:
            if on_error != "skip":
                raise
            report.skipped.append({"scan": int(index), "source": reader.source_of(index),
                                   "error": str(exc)})
            stats = None
        if stats is not None:
            report.add(stats)
        if progress is not None:
            progress(index, stats)
        if checkpoint is not None:
            checkpoint(position + 1)
    return report


def voxel_summary(bki_map: BKIMap) -> dict:
    """Observed voxels by state (and by class for semantic maps)."""
    table = bki_map.extract()
    states = np.bincount(table.state, minlength=3)
    summary = {"voxels": len(table), "voxels_by_state": {name: int(states[i]) for i, name in enumerate(STATE_NAMES)}}
    if bki_map.num_class > 2:
        occupied = table.state == 1
        summary["occupied_voxels_by_class"] = np.bincount(table.label[occupied],
                                                          minlength=bki_map.num_class).tolist()
    return summary


def write_run_outputs(outdir: Path, bki_map, config: MapConfig, report: FuseReport, exports, map_path,
                      started: float, **summary_fields) -> dict:
    """config.yaml, the exports and summary.json of a finished fusion run in outdir; returns the summary.

    summary_fields (dataset, format, scans, …) lead the summary; the report's counts, the map's
    voxel counts and seconds_total (since `started`, a perf_counter reading, exports included) follow."""
    from .exports import export_map

    config.save_yaml(outdir / "config.yaml")
    written = [str(export_map(bki_map, e, outdir / f"map.{e}")) for e in exports]
    summary = {**summary_fields, **report.to_dict(), **voxel_summary(bki_map),
               "seconds_total": time.perf_counter() - started, "map": str(map_path), "exports": written}
    summary["points_dropped"]["skipped_scans"] = len(report.skipped)
    write_json(outdir / "summary.json", summary)
    return summary


def write_json(path, values: dict) -> None:
    """JSON file, written atomically."""
    text = json.dumps(values, indent=2).encode()
    atomic_write(path, lambda handle: handle.write(text))


def save_checkpoint(outdir: Path, bki_map: BKIMap, done: int, report: FuseReport) -> None:
    """Map and progress so far, consistent at every instant.

    The map goes to a new file first; only then does the state file (written atomically)
    point at it; older map files are removed last. A crash at any point leaves a state that
    names a complete map holding exactly its `done` scans.
    """
    name = f"checkpoint-{done:07d}.npz"
    bki_map.save(outdir / name)
    write_json(outdir / CHECKPOINT_STATE, {"done": done, "map": name, "report": report.to_dict()})
    for old in outdir.glob("checkpoint-*.npz"):
        if old.name != name:
            old.unlink()


def load_checkpoint(outdir: Path):
    """(map, done, report) from the checkpoint in outdir, or None when there is none."""
    state_path = outdir / CHECKPOINT_STATE
    if not state_path.is_file():
        return None
    state = json.loads(state_path.read_text())
    return BKIMap.load(outdir / state["map"]), int(state["done"]), FuseReport.from_dict(state["report"])


def clear_checkpoint(outdir: Path) -> None:
    """Remove the checkpoint files of a finished run."""
    for path in [outdir / CHECKPOINT_STATE, *outdir.glob("checkpoint-*.npz")]:
        if path.exists():
            path.unlink()
