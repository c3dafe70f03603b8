"""A fusion run, as `tibki fuse` makes it and scripts can too: plan it, then run it.

`plan_run` decides and checks everything before a scan is fused (reader, config, scene flow for a
spatiotemporal map, scan selection, map placement, exports, output folder); `FusionRun(plan).run()`
fuses in this process (checkpoints, resume) and `distributed.DaskFusionRun(plan, …).run()` on Dask,
with the same outputs: map.npz (or a tiled map), config.yaml, the exports and summary.json, written
last. The command line only parses its options into a plan and runs it; what a run says goes
through `RunHooks`.
"""
import contextlib
import hashlib
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Optional

from . import checkpoints, loop, outputs
from ..core.config import MapConfig
from ..core.errors import TibkiError
from ..core.extent import dataset_origins, dropped_warning, fit_to_data
from ..models import scan_inputs


@dataclass
class RunHooks:
    """How a run talks: echo(line) for what it did, warn(line) for what went wrong but not fatally,
    progress(total, done) → a context manager whose value is called as advance(index, stats, report)
    after each scan (None: no progress display), and with_progress(label, operation) → operation's
    result, where operation(progress) saves the map with a progress(done, total, stage) callback or None."""

    echo: Callable = print
    warn: Callable = print
    progress: Optional[Callable] = None
    with_progress: Callable = staticmethod(lambda label, operation: operation(None))
    note: Optional[Callable] = None  # note(line) for what the run noticed about its input (default: echo)
    watcher: Optional[object] = None  # watcher.scan(scan, bki_map) after each fused scan, watcher.finish(bki_map)


@dataclass
class RunPlan:
    """What a fusion run reads and writes, decided before any scan is fused."""

    dataset: Path
    fmt: str
    reader: object
    reader_options: dict
    config: MapConfig
    indices: list
    outdir: Path
    exports: list = field(default_factory=list)
    on_error: str = "raise"
    notes: list = field(default_factory=list)  # config and placement notes, printed before the run
    started: float = field(default_factory=time.perf_counter)
    num_class_given: bool = True  # whether num_class was chosen (option, config file, preset) or is the default
    odometry: Optional[object] = None  # the OdometryTrack that placed the scans (tibki.odometry), or None


def select_scans(count: int, scans: Optional[str], stride: int, dataset) -> list:
    """The scan indices START:STOP (either may be left out) and every stride-th pick of `count` scans;
    refuses a selection of no scan."""
    start, stop = 0, count
    if scans:
        try:
            first, _, last = scans.partition(":")
            start = int(first) if first else 0
            stop = int(last) if last else count
        except ValueError:
            raise TibkiError(f"--scans must be START:STOP (e.g. 0:100), got {scans!r}") from None
        for name, value in (("START", start), ("STOP", stop)):
            if value < 0:
                raise TibkiError(f"--scans {scans}: {name} {value} is negative; scans count from 0 (first) to "
                                 f"{count - 1} (last) and negative indices are not taken")
    if stride < 1:
        raise TibkiError(f"--stride must be ≥ 1, got {stride}")
    indices = list(range(max(start, 0), min(stop, count), stride))
    if not indices:
        raise TibkiError(f"--scans {scans or ':'} selects no scan: '{dataset}' has {count} scan(s), 0 … {count - 1}")
    return indices


def plan_run(dataset, fmt: str = None, reader_options: dict = None, config_files=(), preset: str = None,
             overrides: dict = None, scans: str = None, stride: int = 1, outdir=None, exports=(),
             on_error: str = "raise", odometry=None, resume: bool = False, progress=None,
             flow: str = None) -> RunPlan:
    """A checked plan: the dataset's reader; the config from preset, config files (layered, later
    wins) and overrides (MapConfig fields), in the reader's dimension; the selected scans; the map
    centred on them unless map_center / extent say otherwise; exports that fit the map; OUTDIR
    (default: a new folder under results/). Raises TibkiError naming what is wrong.

    odometry (tibki.odometry.OdometrySettings): the scans are placed by odometry instead of the poses
    the dataset has (or lacks): registered in order here (progress(done, total) after each), or, when
    `resume`, read back from the poses file in OUTDIR that the run resumed wrote.
    flow "estimate": a spatiotemporal map's scene flow is estimated from the scans (tibki.sceneflow),
    replacing what the dataset carries, if anything."""
    from ..core.config import preset as named_preset
    from ..io.config_files import layer_configs
    from ..io.exports import check_export
    from ..readers import detect_format, open_dataset

    dataset = Path(dataset)
    fmt = fmt or detect_format(dataset)
    reader_options = {**{k: v for k, v in (reader_options or {}).items() if v is not None}, "on_bad_record": on_error}
    if reader_options.get("no_return") is not None and fmt != "carmen":
        raise TibkiError(f"--no-return is for CARMEN logs; '{dataset}' is read as {fmt}")
    if odometry is not None:
        if reader_options.get("poses") is not None:
            raise TibkiError("--poses and --odometry both place the scans; give one of them")
        reader_options["unposed"] = True  # the formats that take it read no poses (tibki.readers)
    reader = open_dataset(dataset, fmt, **reader_options)
    notes = []
    base = named_preset(preset) if preset else None
    if config_files:
        layered = layer_configs(config_files, base)
        notes += layered.messages()
        base = layered.config
    changes = {k: v for k, v in (overrides or {}).items() if v is not None}
    config = (base or MapConfig()).replace(**changes, dim=reader.dim)
    check_flow(config, reader, dataset, fmt, flow)
    for name in exports:
        check_export(name, config.dim)
    indices = select_scans(len(reader), scans, stride, dataset)
    if config.spatiotemporal and stride > 1:
        notes.append(f"note: --stride {stride} with scene flow: a scan's flow is its motion over one scan interval, "
                     f"and the map moves the last scan's moving points by it, while the next scan fused is {stride} "
                     f"intervals later: moving objects lag behind their points (fuse every scan, or give the flow "
                     f"over {stride} intervals)")
    outdir = Path(outdir) if outdir else Path("results") / f"{dataset.stem}-{datetime.now():%Y%m%d-%H%M%S}"
    track = None
    if odometry is not None:
        reader, track, note = place_by_odometry(reader, indices, odometry.for_map(config), outdir, resume, progress)
        notes.append(note)
    if flow == "estimate":  # after the odometry: objects are registered in the world frame
        reader, note = estimating_flow(reader, config)
        notes.append(note)
    config, placement = fit_to_data(config, dataset_origins(reader, indices))
    if placement:
        notes.append(placement)
    num_class_given = "num_class" in changes or (base is not None and base.num_class != MapConfig().num_class)
    return RunPlan(dataset, fmt, reader, reader_options, config, indices, outdir, list(exports), on_error, notes,
                   num_class_given=num_class_given, odometry=track)


def estimating_flow(reader, config: MapConfig):
    """(the reader with scene flow estimated from its scans, a note saying so)."""
    from ..sceneflow import EstimatedFlowReader, FlowEstimation

    replaced = " (replacing the dataset's)" if getattr(reader, "has_flow", False) else ""
    settings = FlowEstimation(tuple(config.moving_classes))
    note = (f"note: scene flow estimated from the scans{replaced}: the objects of classes "
            f"{', '.join(map(str, settings.moving_classes))}, each registered against the scans before and after it "
            f"(tibki.sceneflow)")
    return EstimatedFlowReader(reader, settings), note


def place_by_odometry(reader, indices, settings, outdir: Path, resume: bool, progress=None):
    """(reader with the odometry's poses, its OdometryTrack, a note): the scans from the first selected to
    the last registered in order, or with `resume` the poses the resumed run wrote to OUTDIR."""
    from ..odometry import POSES_FILE, PosedReader, read_track, track_scans

    first, last = indices[0], indices[-1]
    track = read_track(outdir / POSES_FILE, settings, first, last - first + 1) if resume else None
    if track is not None:
        note = f"note: poses of scans {first} … {last} from {outdir / POSES_FILE} (the odometry of the run resumed)"
    else:
        track = track_scans(reader, first, last, settings, progress)
        note = track.note()
    return PosedReader(reader, track), track, note


def write_poses(plan: RunPlan) -> None:
    """OUTDIR/poses.txt: the poses the odometry gave (KITTI rows, from the first scan placed), when it did."""
    if plan.odometry is not None:
        from ..odometry import POSES_FILE

        plan.odometry.write(plan.outdir / POSES_FILE)


def file_digest(path) -> str:
    """NAME sha256:… of a file's content (a label map, a poses file), for a run's record."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return f"{Path(path).name} sha256:{digest.hexdigest()[:16]}"


def map_options(plan: RunPlan) -> dict:
    """The run options outside MapConfig that change the map, as checkpoints and summaries record them
    (a resumed run must have the same): --no-return as the reader's policy, the SemanticKITTI label
    folder, and the content of the --label-map and --poses files."""
    options = {}
    policy = getattr(plan.reader, "policy", None)  # CARMEN logs: given, or the default
    if policy is not None:
        options["no_return"] = str(policy)
    labels = getattr(plan.reader, "labels", None)  # SemanticKITTI: given, or labels/ / predictions/
    if isinstance(labels, str):
        options["labels"] = labels
    for name in ("label_map", "poses"):
        path = plan.reader_options.get(name)
        if path is not None:
            options[name] = file_digest(path)
    if plan.odometry is not None:  # a resumed run keeps its poses only with the same odometry
        settings = plan.odometry.settings
        options["odometry"] = f"{settings.method} voxel {settings.voxel:g} max_range {settings.max_range:g}"
    if getattr(plan.reader, "estimates_flow", False):  # --flow estimate, and how
        options["flow"] = f"estimate {plan.reader.settings}"
    return options


def run_source(plan: RunPlan) -> checkpoints.RunSource:
    """What the plan reads, as checkpoints and summary.json record it."""
    return checkpoints.RunSource(plan.dataset, plan.fmt, plan.reader, plan.indices, map_options(plan))


@contextlib.contextmanager
def claimed_outdir(plan: RunPlan, resume: bool = False, force: bool = False):
    """OUTDIR made (or found writable) and locked for this run (outputs.OutdirLock: a second run into it
    is refused at once). A run that resumes (and finds no checkpoint, as after a finished run) refuses
    (TibkiError naming the folder and what differs), unless `force`, a finished map there (summary.json
    present) that another dataset, selection, run option or configuration made, which it would
    overwrite; a run that does not resume replaces what OUTDIR holds, as asked."""
    outputs.make_outdir(plan.outdir)
    with outputs.OutdirLock(plan.outdir):
        if resume and not force:
            differs = checkpoints.finished_map_mismatch(plan.outdir, plan.config, run_source(plan))
            if differs is not None:
                raise TibkiError(f"{plan.outdir} holds a finished map {differs}; pass --force to overwrite it, "
                                 f"or choose another -o")
        yield plan.outdir


def check_count(name: str, value: int, meaning: str = "") -> None:
    """Refuse a negative count option (--threads -3), naming it."""
    if value < 0:
        raise TibkiError(f"{name} must be ≥ 0{meaning}, got {value}")


class LabelsSeen:
    """The classes the scans' labels name, collected as scans are read (for the note that an occupancy
    map leaves them out)."""

    def __init__(self):
        self.values = set()

    def __call__(self, scan) -> None:
        import numpy as np

        labels = getattr(scan, "labels", None)
        if labels is not None and np.size(labels):
            self.values.update(np.unique(np.asarray(labels)).tolist())

    def note(self) -> Optional[str]:
        if not self.values:
            return None
        lo, hi = min(self.values), max(self.values)
        return (f"note: the scans carry labels {lo}…{hi} ({len(self.values)} classes); without --num-class they "
                f"are fused as occupancy")


FLOW_INPUTS = ("PCD files with fields vx vy vz, or a SemanticKITTI label folder with D-BKI's flow files "
               "NNNNNN.bin (3 float32 per point; --labels predictions)")


FLOW_CHOICES = ("dataset", "estimate")


def check_flow(config: MapConfig, reader, dataset, fmt: str, flow: str = None) -> None:
    """A spatiotemporal map needs each point's scene flow: refuse, before fusing, a dataset whose reader
    brings none, unless it is estimated (`flow` "estimate": then the map must be a semantic, spatiotemporal
    one with moving classes ≥ 1, of 3-D scans)."""
    inputs = scan_inputs(config)
    if flow not in (None, *FLOW_CHOICES):
        raise TibkiError(f"--flow must be one of {', '.join(FLOW_CHOICES)}, got {flow!r}")
    if flow == "estimate":
        if "flow" not in inputs:
            raise TibkiError("--flow estimate gives scene flow to D-BKI's model; add --spatiotemporal (and "
                             "--moving-classes)")
        if config.num_class <= 2 or not any(c >= 1 for c in config.moving_classes or []):
            raise TibkiError(f"--flow estimate finds the moving objects by class: it needs --num-class > 2 and "
                             f"--moving-classes naming classes ≥ 1, got num_class {config.num_class} and "
                             f"moving_classes {config.moving_classes}")
        if reader.dim != 3:
            raise TibkiError(f"--flow estimate registers objects in 3-D; '{dataset}' ({fmt}) has {reader.dim}-D scans")
    elif "flow" in inputs and not getattr(reader, "has_flow", False):
        raise TibkiError(f"'{dataset}' ({fmt}) carries no scene flow, which a spatiotemporal map needs for every "
                         f"point; flow comes from {FLOW_INPUTS}, or --flow estimate (from the scans)")
    if "time" in inputs and not reader.has_timestamps:
        raise TibkiError(f"'{dataset}' ({fmt}) has no scan times in seconds, which forgetting per second needs "
                         f"(--forget-unit seconds); use --forget-unit scans, or data with times (CARMEN logs, bags, "
                         f"scan folders with a TUM poses file)")


class FusionRun:
    """A plan fused in this process: Taichi on `arch`, checkpoints every `checkpoint_every` scans, and
    with `resume` a continuation of the checkpoint in OUTDIR (refused when it was made from another
    dataset, selection or configuration)."""

    def __init__(self, plan: RunPlan, arch: str = "cpu", threads: int = 0, checkpoint_every: int = 0,
                 resume: bool = False, hooks: RunHooks = None):
        check_count("--threads", threads, " (0: all)")
        check_count("--checkpoint-every", checkpoint_every, " (0: never)")
        self.plan, self.arch, self.threads = plan, arch, threads
        self.checkpoint_every, self.resume = checkpoint_every, resume
        self.hooks = hooks or RunHooks()

    def run(self) -> dict:
        """Fuse, write OUTDIR and return the summary; raises TibkiError when nothing could be fused."""
        from ..core.map import BKIMap
        from ..core.runtime import start_backend

        plan, hooks = self.plan, self.hooks
        outputs.prepare_outdir(plan.outdir)
        write_poses(plan)  # first: a resumed run reads them back
        running, note = start_backend(self.arch, self.threads)
        if note:
            hooks.warn(note)
        # No throwaway warm-up map: the first scan compiles (or, from Taichi's offline cache, loads) the
        # kernels it uses, and its time counts in seconds_fuse.
        source = run_source(plan)
        resumed = checkpoints.resume_checkpoint(plan.outdir, plan.config, source) if self.resume else None
        if self.resume and resumed is None:
            hooks.echo(f"no checkpoint in {plan.outdir}: starting from the first scan")
        bki_map, done, report = resumed or (BKIMap(plan.config), 0, loop.FuseReport())

        def checkpoint(position):
            if self.checkpoint_every and (done + position) % self.checkpoint_every == 0:
                checkpoints.save_checkpoint(plan.outdir, bki_map, done + position, report, source)

        # an occupancy map takes every labelled hit as occupied: say so when nobody chose that
        labels_seen = LabelsSeen() if plan.config.num_class == 2 and not plan.num_class_given else None
        try:
            self._fuse(bki_map, plan.indices[done:], report, checkpoint, done, labels_seen)
            if hooks.watcher is not None:
                hooks.watcher.finish(bki_map)
            note = labels_seen.note() if labels_seen is not None else None
            if note:
                (hooks.note or hooks.echo)(note)
            finish(plan, report, hooks)
            save_map(bki_map, plan.outdir / "map.npz", hooks)
            summary = outputs.write_run_outputs(plan.outdir, bki_map, plan.config, report, plan.exports,
                                                 plan.outdir / "map.npz", plan.started, **run_fields(plan),
                                                 arch=running, arch_requested=self.arch, threads=self.threads)
            checkpoints.clear_checkpoint(plan.outdir)
        finally:
            bki_map.destroy()
        hooks.echo(f"{report.scans_fused} scans, {report.points_in} points → {summary['voxels']} voxels "
                   f"{summary['voxels_by_state']} in {report.seconds_fuse:.2f} s of fusion; wrote {plan.outdir}/")
        return summary

    def _fuse(self, bki_map, indices, report, checkpoint, done, observe=None) -> None:
        plan, hooks = self.plan, self.hooks
        last = {}

        def read(scan):  # before the scan is fused
            if observe is not None:
                observe(scan)
            last["scan"] = scan

        def fused(index, stats, advance):  # after
            if advance is not None:
                advance(index, stats, report)
            if hooks.watcher is not None and stats is not None:
                hooks.watcher.scan(last["scan"], bki_map)

        shown = hooks.progress(len(plan.indices), done) if hooks.progress is not None else contextlib.nullcontext()
        with shown as advance:
            loop.fuse_scans(bki_map, plan.reader, indices, report, plan.on_error,
                            lambda index, stats: fused(index, stats, advance), checkpoint, warn=hooks.warn,
                            observe=read)


def finish(plan: RunPlan, report, hooks: RunHooks, what: str = "no map written") -> None:
    """After the scans: the warning for points outside the extent, and the error when nothing was fused."""
    dropped = dropped_warning(report.points_in, report.points_dropped["out_of_extent"], plan.config)
    if dropped:
        hooks.warn(dropped)
    empty = loop.nothing_fused(report, len(plan.indices))
    if empty is not None:
        raise TibkiError(f"{empty}; {what}" if what else empty)


def save_map(bki_map, path: Path, hooks: RunHooks) -> None:
    """bki_map.save(path), with the hooks' progress display."""
    hooks.with_progress(f"saving {path}", lambda progress: bki_map.save(path, progress))


def run_fields(plan: RunPlan) -> dict:
    """The fields that lead a run's summary.json: dataset, format, scans, what the reader decided, and the
    run's source record (as a checkpoint's, without the files' fingerprint: what a later run into the
    same folder compares itself with, claimed_outdir)."""
    source = run_source(plan).record(len(plan.indices), files=False)
    return dict(dataset=str(plan.dataset), format=plan.fmt, scans=len(plan.indices), **plan.reader.summary(),
                source=source)
