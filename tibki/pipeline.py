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
from .models import scan_inputs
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
    make_outdir(outdir)
    stale = remove_stale_temps(outdir)
    (Path(outdir) / SUMMARY).unlink(missing_ok=True)
    return stale


def make_outdir(outdir: Path) -> None:
    """outdir as a folder this process can write (created where missing); TibkiError naming it otherwise."""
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


LOCK_FILE = ".tibki.lock"


class OutdirLock:
    """An exclusive lock on an output folder for one run: flock on OUTDIR/.tibki.lock, which holds the
    pid of the run that has it; a second run is refused at once (TibkiError naming that pid). The
    kernel releases the lock of a killed run; release() removes the file (under the lock, so that a run
    waiting on the old file notices it was removed and takes a new one)."""

    def __init__(self, outdir: Path):
        import fcntl

        self.path = Path(outdir) / LOCK_FILE
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise TibkiError(f"{outdir} is in use by another tibki run (pid {holder})") from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:  # the run before removed it between our open and flock
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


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
    options: dict = field(default_factory=dict)  # run options outside MapConfig that change the map

    def record(self, done: int, files: bool = True) -> dict:
        """The checkpoint's record after the first `done` selected scans: resolved dataset path, format,
        selection, the map-changing run options (fusion.map_options: --no-return, …) and (unless not
        `files`) scan_fingerprint of those scans (the scans still to come may be fixed meanwhile)."""
        record = {"dataset": str(Path(self.dataset).resolve()), "format": self.fmt,
                  "scans": describe_selection(self.indices), "options": dict(self.options)}
        if files:
            record["fingerprint"] = scan_fingerprint(Path(self.dataset), self.reader, self.indices[:done])
        return record

    def mismatch(self, recorded: Optional[dict], done: int, files: bool = True,
                 what: str = "checkpoint") -> Optional[str]:
        """How a checkpoint's record (`what`: or a finished run's) differs from this run (a phrase), or None
        when it fits; files False leaves the fingerprint of the scans' files out of the comparison."""
        if recorded is None:
            return f"an unrecorded dataset (an older tibki's {what})"
        current = self.record(done, files)
        labels = {"dataset": "another dataset", "format": "another format", "scans": "another scan selection"}
        for name, label in labels.items():
            if recorded.get(name) != current[name]:
                return f"{label}: {recorded.get(name)} ({what}) vs {current[name]} (this run)"
        options = recorded.get("options")
        if options is None and current["options"]:  # an older tibki recorded no options
            given = ", ".join(f"{option_flag(k)} {v}" for k, v in current["options"].items())
            return f"run options it does not record (an older tibki's {what}), where this run has {given}"
        for name in sorted(set(options or {}) | set(current["options"])):
            before, now = (options or {}).get(name), current["options"].get(name)
            if before != now:
                return f"another {option_flag(name)}: {before} ({what}) vs {now} (this run)"
        if files and recorded.get("fingerprint") != current["fingerprint"]:
            return f"other files: the names or sizes of the {done} scans it holds changed since"
        return None


def option_flag(name: str) -> str:
    """--no-return of no_return: how the command line names a run option."""
    return "--" + name.replace("_", "-")


def finished_map_mismatch(outdir: Path, config: MapConfig, source: RunSource) -> Optional[str]:
    """How the finished map in outdir (summary.json present) was made otherwise than this run would make
    it: from another dataset, format, scan selection or run options (the summary's `source`), or with
    another configuration (its config.yaml); None when there is no finished map or it is this run's (or
    its summary records neither, as a run of an older tibki)."""
    outdir = Path(outdir)
    if not (outdir / SUMMARY).is_file():
        return None
    try:
        summary = json.loads((outdir / SUMMARY).read_text())
    except (OSError, ValueError):
        summary = None
    recorded = summary.get("source") if isinstance(summary, dict) else None
    if isinstance(recorded, dict):
        differs = source.mismatch(recorded, len(source.indices), files=False, what="finished map")
        if differs is not None:
            return f"made from {differs}"
    if not (outdir / "config.yaml").is_file():
        return None
    try:
        finished = MapConfig.from_yaml(outdir / "config.yaml")
    except (OSError, TibkiError) as exc:
        return f"whose config.yaml cannot be read ({exc})"
    differs = config_mismatch(finished, config)
    return None if differs is None else f"made with {differs}"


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
