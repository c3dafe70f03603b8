"""Fusing a whole dataset: scans from a reader into one map, with timing and a summary.

Reads no scans itself (readers do; checkpoints only look at the names and sizes of the files
behind them) and writes only what it is asked to (map, config, summary, checkpoints; at the start
of a run it clears what a killed run left in the output folder), so the CLI and scripts share one loop.
"""
import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .config import MapConfig
from .errors import MapFileError, TibkiError
from .kernels.states import STATE_NAMES
from .map import BKIMap
from .fileio import remove_stale_temps, write_json

CHECKPOINT_STATE = "checkpoint.json"
NO_DROPS = {"nonfinite": 0, "out_of_extent": 0, "max_range": 0, "sensor_origin": 0}
SUMMARY = "summary.json"  # written last: its presence marks a complete run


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
        temporal = {"flow": np.zeros_like(hits)} if config.spatiotemporal else {}  # a D-BKI map needs flow
        if config.forget_unit == "seconds":
            temporal["time"] = 0.0
        m.insert_scan(hits, origin=origin, labels=labels, **temporal)
        m.extract()
        m.query(hits)
    finally:
        m.destroy()


def fuse_scans(bki_map: BKIMap, reader, indices, report: FuseReport, on_error: str = "raise",
               progress: Optional[Callable] = None, checkpoint: Optional[Callable] = None,
               use: Optional[Callable] = None, warn: Optional[Callable] = None) -> FuseReport:
    """Fuse reader[i] for i in indices into bki_map, counting into report.

    on_error "skip" records a scan that cannot be read or inserted and goes on; "raise"
    re-raises. progress(i, stats) is called after each scan; checkpoint(position) after each
    scan too, where position is how many of `indices` are done. use(scan) → ScanStats replaces
    the insertion (e.g. to collect training sets instead). warn(message) hears of each scan that
    put no point into the map (all non-finite, outside the extent or beyond max_range).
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
            reason = unusable_scan(stats)
            if reason is not None and warn is not None:
                warn(f"scan {index} ({reader.source_of(index)}): {reason}")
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
    write_json(outdir / SUMMARY, summary)  # last, so a run killed before it leaves no summary
    return summary


def prepare_outdir(outdir: Path) -> list:
    """Before any fusion: make sure outdir is a folder this process can write (creating it), and
    clear what a killed earlier run left there — temporary files (returned) and its summary.json,
    which would otherwise describe a map that the new run replaces."""
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise TibkiError(f"output folder '{outdir}' is a file, not a folder")
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TibkiError(f"cannot create output folder '{outdir}': {exc.strerror}") from None
    try:
        with tempfile.TemporaryFile(dir=outdir):
            pass
    except OSError as exc:
        raise TibkiError(f"output folder '{outdir}' is not writable: {exc.strerror}") from None
    stale = remove_stale_temps(outdir)
    (outdir / SUMMARY).unlink(missing_ok=True)
    return stale


def describe_selection(indices) -> str:
    """A scan selection as START:STOP:STRIDE (every selection the CLI makes is a range), else a hash."""
    indices = [int(i) for i in indices]
    if not indices:
        return "none"
    step = indices[1] - indices[0] if len(indices) > 1 else 1
    if step > 0 and indices == list(range(indices[0], indices[-1] + 1, step)):
        return f"{indices[0]}:{indices[-1] + 1}:{step}"
    return "list " + hashlib.sha256(json.dumps(indices).encode()).hexdigest()[:16]


def scan_fingerprint(dataset: Path, reader, indices) -> str:
    """A hash of what the selected scans are read from: each scan's source (relative to the dataset)
    and the name and size of every file behind them — the scans' own files, and the dataset itself
    when it is one file, else its top-level files that are no scan's (poses, calibration, a bag)."""
    root = str(dataset)
    digest = hashlib.sha256()
    if Path(dataset).is_file():
        files = {root}
    else:
        scan_files = {reader.source_of(i) for i in range(len(reader))}
        files = {str(p) for p in Path(dataset).iterdir() if p.is_file() and str(p) not in scan_files}
    for index in indices:
        source = reader.source_of(index)
        digest.update((source[len(root):] if source.startswith(root) else source).encode() + b"\0")
        if os.path.isfile(source):
            files.add(source)
    for name in sorted(files):
        relative = os.path.relpath(name, root) if name != root else Path(name).name
        digest.update(f"{relative}={os.path.getsize(name)}\0".encode())
    return digest.hexdigest()


@dataclass
class RunSource:
    """What a fusion run reads, as its checkpoints record it: the dataset (path and format), the
    selected scan indices, and a fingerprint of the scans a checkpoint already holds."""

    dataset: Path
    fmt: str
    reader: object
    indices: list

    def record(self, done: int) -> dict:
        """The checkpoint's record after the first `done` selected scans: resolved dataset path, format,
        selection, and scan_fingerprint of those scans (the scans still to come may be fixed meanwhile)."""
        return {"dataset": str(Path(self.dataset).resolve()), "format": self.fmt,
                "scans": describe_selection(self.indices),
                "fingerprint": scan_fingerprint(Path(self.dataset), self.reader, self.indices[:done])}

    def mismatch(self, recorded: Optional[dict], done: int) -> Optional[str]:
        """How a checkpoint's record differs from this run (a phrase), or None when it fits."""
        if recorded is None:
            return "an unrecorded dataset (an older tibki's checkpoint)"
        current = self.record(done)
        labels = {"dataset": "another dataset", "format": "another format", "scans": "another scan selection"}
        for name, label in labels.items():
            if recorded.get(name) != current[name]:
                return f"{label}: {recorded.get(name)} (checkpoint) vs {current[name]} (this run)"
        if recorded.get("fingerprint") != current["fingerprint"]:
            return f"other files: the names or sizes of the {done} scans it holds changed since"
        return None


def config_mismatch(recorded: MapConfig, current: MapConfig) -> Optional[str]:
    """The config fields that differ (checkpoint vs this run), or None when the configs are equal."""
    if recorded == current:
        return None
    a, b = recorded.to_dict(), current.to_dict()
    fields = [f"{name} {a.get(name)} vs {b.get(name)}" for name in sorted(set(a) | set(b)) if a.get(name) != b.get(name)]
    return "another configuration: " + ", ".join(fields)


def save_checkpoint(outdir: Path, bki_map: BKIMap, done: int, report: FuseReport,
                    source: Optional[RunSource] = None) -> None:
    """Map and progress so far, consistent at every instant, with what the run reads (RunSource).

    The map goes to a new file first; only then does the state file (written atomically)
    point at it; older map files are removed last. A crash at any point leaves a state that
    names a complete map holding exactly its `done` scans.
    """
    name = f"checkpoint-{done:07d}.npz"
    bki_map.save(outdir / name)
    write_json(outdir / CHECKPOINT_STATE, {"done": done, "map": name, "report": report.to_dict(),
                                           "source": None if source is None else source.record(done)})
    for old in outdir.glob("checkpoint-*.npz"):
        if old.name != name:
            old.unlink()


def read_checkpoint_state(outdir: Path) -> Optional[dict]:
    """The state file of the checkpoint in outdir (done, map, report, source), or None when there is none."""
    state_path = Path(outdir) / CHECKPOINT_STATE
    if not state_path.is_file():
        return None
    try:
        state = json.loads(state_path.read_text())
        int(state["done"]), str(state["map"]), dict(state["report"])
    except (ValueError, KeyError, TypeError) as exc:
        raise MapFileError(f"checkpoint state '{state_path}' is not a tibki checkpoint: {exc}") from None
    return state


def resume_checkpoint(outdir: Path, config: MapConfig, source: RunSource):
    """(map, done, report) from the checkpoint in outdir, or None when there is none.

    Refuses (TibkiError naming what differs) a checkpoint built from another source (dataset,
    format, scan selection, the files of the scans it holds) or with another configuration, since
    its scans would be silently combined with this run's."""
    outdir = Path(outdir)
    state = read_checkpoint_state(outdir)
    if state is None:
        return None
    restart = f"; remove {outdir / CHECKPOINT_STATE} to start afresh"
    differs = source.mismatch(state.get("source"), int(state["done"]))
    if differs is not None:
        raise TibkiError(f"the checkpoint in {outdir} was made from {differs}{restart}")
    bki_map = BKIMap.load(outdir / state["map"])
    differs = config_mismatch(bki_map.config, config)
    if differs is not None:
        bki_map.destroy()
        raise TibkiError(f"the checkpoint in {outdir} was made with {differs}{restart}")
    return bki_map, int(state["done"]), FuseReport.from_dict(state["report"])


def clear_checkpoint(outdir: Path) -> None:
    """Remove the checkpoint files of a finished run."""
    for path in [outdir / CHECKPOINT_STATE, *outdir.glob("checkpoint-*.npz")]:
        if path.exists():
            path.unlink()
