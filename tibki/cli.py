"""The tibki command line: fuse a dataset into a map, inspect, configure and export maps."""
import functools
import signal
import sys
import time
from datetime import datetime
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from tibki.errors import TibkiError

app = typer.Typer(help="Continuous occupancy and semantic mapping by Bayesian kernel inference.",
                  no_args_is_help=True, add_completion=False)

# Command-line overrides and the config fields they set.
OVERRIDES = {"resolution": float, "sf2": float, "ell": float, "free_resolution": float, "ds_resolution": float,
             "max_range": float, "free_thresh": float, "occupied_thresh": float, "var_thresh": float,
             "prior_A": float, "prior_B": float, "num_class": int, "kernel": str, "state_rule": str}

# --arch values: a named backend must be the one that runs; auto takes CUDA where it starts, else the CPU
# (not ti.gpu's list, which ends in OpenGL: on a machine without a GPU that is Mesa's software renderer).
ARCHS = ("cpu", "cuda", "vulkan", "metal", "opengl", "gpu", "auto")
ARCH_HELP = "cpu, cuda, vulkan, metal, opengl, gpu (any GPU backend) or auto (CUDA where it starts, else the CPU)"


class OnError(str, Enum):
    """What fuse does with a scan it cannot read: stop, or record it and go on."""

    raise_ = "raise"
    skip = "skip"


def _fail(message: str) -> None:
    """`error: MESSAGE` as one line on stderr (line breaks of a YAML or library message folded), exit 2."""
    typer.secho(f"error: {' '.join(str(message).split())}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _show_warnings_as_lines() -> None:
    """Python warnings (a reader's InputWarning, …) as one line `warning: ...` each on stderr."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        _warn(str(message))

    warnings.showwarning = show


def _warn(message: str) -> None:
    """One line on stderr."""
    typer.secho(f"warning: {message}", fg=typer.colors.YELLOW, err=True)


def one_line(exc: BaseException) -> str:
    """An exception as a message: an OSError as its reason and file, anything else its text (_fail folds
    its line breaks)."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: '{exc.filename}'" if exc.filename else exc.strerror
    return str(exc) or type(exc).__name__


def command(*args, **kwargs):
    """app.command for a function whose TibkiError or OSError becomes one line `error: ...` and exit 2,
    so that no command shows a traceback for bad input, a missing file or a full disk."""
    def register(function):
        @functools.wraps(function)
        def run(*call_args, **call_kwargs):
            try:
                return function(*call_args, **call_kwargs)
            except (TibkiError, OSError) as exc:
                _fail(one_line(exc))

        return app.command(*args, **kwargs)(run)

    return register


def _coordinates(option: str, text: Optional[str]) -> Optional[list]:
    """'X,Y[,Z]' → [x, y(, z)] floats; TibkiError naming the option otherwise (None stays None)."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise TibkiError(f"{option} must be comma-separated numbers X,Y[,Z], got {text!r}") from None
    return values


def _scan_indices(count: int, scans: Optional[str], stride: int, dataset) -> list:
    """The scan indices --scans START:STOP and --stride select; refuses a selection of no scan."""
    start, stop = 0, count
    if scans:
        try:
            first, _, last = scans.partition(":")
            start = int(first) if first else 0
            stop = int(last) if last else count
        except ValueError:
            raise TibkiError(f"--scans must be START:STOP (e.g. 0:100), got {scans!r}") from None
    if stride < 1:
        raise TibkiError(f"--stride must be ≥ 1, got {stride}")
    indices = list(range(max(start, 0), min(stop, count), stride))
    if not indices:
        raise TibkiError(f"--scans {scans or ':'} selects no scan: '{dataset}' has {count} scan(s), 0 … {count - 1}")
    return indices


def _start_taichi(arch: str, threads: int) -> str:
    """Start Taichi on `arch` unless the host program already has; returns the backend that runs.

    Taichi falls back to the CPU without an error when the backend is missing: a named backend
    that does not run is refused (--arch auto accepts the fallback, with a warning)."""
    import tibki
    from tibki.runtime import running_arch

    if arch not in ARCHS:
        raise TibkiError(f"--arch must be one of {', '.join(ARCHS)}, got {arch!r}")
    if tibki.taichi_initialized():
        return running_arch()  # the host chose the backend
    tibki.init("cuda" if arch == "auto" else arch, threads=threads)
    running = running_arch()
    if arch == "auto":
        if running == "cpu":
            _warn("--arch auto: CUDA did not start here; running on the CPU")
        return running
    if running != arch and not (arch == "gpu" and running != "cpu"):
        raise TibkiError(f"--arch {arch}: Taichi could not start {arch} here and fell back to {running}; "
                         f"pass --arch auto to accept that, or --arch {running}")
    return running


@command()
def fuse(
    dataset: Path = typer.Argument(..., help="PCD / PLY / NPY folder, KITTI sequence, CARMEN log or ROS bag"),
    outdir: Optional[Path] = typer.Option(None, "-o", "--outdir", help="default: a new folder under results/"),
    config: Optional[list[Path]] = typer.Option(None, "--config", help="YAML with the original parameter names; "
                                                "repeatable, later files win (e.g. semantic_bki.yaml, then the "
                                                "dataset's yaml, as the original launch files layer them)"),
    preset: Optional[str] = typer.Option(None, help="a named parameter set, e.g. la3dm_sim_structured"),
    fmt: Optional[str] = typer.Option(None, "--format", help="pcd, kitti, semantickitti, carmen, bag, points"),
    label_map: Optional[Path] = typer.Option(None, help="SemanticKITTI label-map YAML (learning_map)"),
    labels: Optional[str] = typer.Option(None, help="SemanticKITTI label folder: labels or predictions"),
    poses: Optional[Path] = typer.Option(None, help="poses file of a PLY/NPY folder (KITTI or TUM)"),
    no_return: Optional[str] = typer.Option(None, "--no-return",
                                            help="CARMEN beams without a return: skip (default), free (free "
                                                 "space up to the no-return range, cut at max-range) or "
                                                 "free:<metres>"),
    resolution: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    sf2: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    ell: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    free_resolution: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    ds_resolution: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    max_range: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    free_thresh: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    occupied_thresh: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    var_thresh: Optional[float] = typer.Option(None, rich_help_panel="Parameters"),
    prior_a: Optional[float] = typer.Option(None, "--prior-a", rich_help_panel="Parameters"),
    prior_b: Optional[float] = typer.Option(None, "--prior-b", rich_help_panel="Parameters"),
    num_class: Optional[int] = typer.Option(None, rich_help_panel="Parameters"),
    kernel: Optional[str] = typer.Option(None, help="sparse or counting", rich_help_panel="Parameters"),
    map_center: Optional[str] = typer.Option(None, help="X,Y[,Z]: centre of the map (default: the middle of the "
                                             "scans' sensor origins)", rich_help_panel="Parameters"),
    extent: Optional[str] = typer.Option(None, help="X,Y[,Z] metres the map covers (default: 1024 × 1024 × 64 m at "
                                         "0.1 m, widened to the sensor origins' span plus the sensor's reach)",
                                         rich_help_panel="Parameters"),
    state_rule: Optional[str] = typer.Option(None, help="auto (thresholds for 2 classes, largest_alpha for more), "
                                             "thresholds (BGKOctoMap) or largest_alpha (semantic BKI)",
                                             rich_help_panel="Parameters"),
    scans: Optional[str] = typer.Option(None, help="range START:STOP of scans to fuse"),
    stride: int = typer.Option(1, help="fuse every n-th scan"),
    arch: str = typer.Option("cpu", help=ARCH_HELP),
    threads: int = typer.Option(0, help="CPU threads (0: all)"),
    export: str = typer.Option("", help="comma-separated exports: csv, ply, bt, ot, png"),
    checkpoint_every: int = typer.Option(0, help="save a checkpoint every N scans (0: never)"),
    resume: bool = typer.Option(False, help="continue from the checkpoint in OUTDIR"),
    on_error: OnError = typer.Option(OnError.raise_, help="raise, or skip a scan that cannot be read"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    workers: int = typer.Option(0, help="fuse on a local Dask cluster of N worker processes (needs tibki[dask])",
                                rich_help_panel="Dask"),
    scheduler: Optional[str] = typer.Option(None, help="fuse on an existing Dask cluster, e.g. tcp://host:8786",
                                            rich_help_panel="Dask"),
    chunk_size: int = typer.Option(25, help="scans per Dask task", rich_help_panel="Dask"),
    tile_size: Optional[float] = typer.Option(None, help="write a tiled map of TILE_SIZE-metre tiles "
                                                         "(manifest.json + tiles/) instead of one map.npz",
                                              rich_help_panel="Dask"),
) -> None:
    """Fuse every scan of DATASET into one map: OUTDIR gets map.npz, config.yaml and summary.json
    (written last: a run that did not finish leaves none)."""
    started = time.perf_counter()
    import tibki
    from tibki import pipeline
    from tibki.exports import check_export
    from tibki.extent import dataset_origins, dropped_warning, fit_to_data
    from tibki.fileio import with_progress_line
    from tibki.readers import detect_format, open_dataset

    _show_warnings_as_lines()
    try:
        fmt = fmt or detect_format(dataset)
        if no_return is not None and fmt != "carmen":
            _fail(f"--no-return is for CARMEN logs; '{dataset}' is read as {fmt}")
        reader_options = dict(label_map=label_map, labels=labels, poses=poses, no_return=no_return,
                              on_bad_record=on_error.value)
        reader = open_dataset(dataset, fmt, **reader_options)
        base = tibki.preset(preset) if preset else None
        if config:
            from tibki.config_files import layer_configs

            layered = layer_configs(config, base)
            for line in layered.messages():
                typer.echo(line, err=True)
            base = layered.config
        base = base or tibki.MapConfig()
        values = dict(resolution=resolution, sf2=sf2, ell=ell, free_resolution=free_resolution,
                      ds_resolution=ds_resolution, max_range=max_range, free_thresh=free_thresh,
                      occupied_thresh=occupied_thresh, var_thresh=var_thresh, prior_A=prior_a, prior_B=prior_b,
                      num_class=num_class, kernel=kernel, state_rule=state_rule,
                      map_center=_coordinates("--map-center", map_center), extent=_coordinates("--extent", extent))
        changes = {k: v for k, v in values.items() if v is not None}
        dim = 2 if fmt == "carmen" else 3
        if dim != base.dim:
            changes["dim"] = dim
        cfg = base.replace(**changes)
    except tibki.TibkiError as exc:
        _fail(str(exc))
    # Everything that can be refused is refused here, before any fusion: exports against the map's
    # dim, the scan selection, the output folder.
    exports = [e for e in export.split(",") if e]
    for name in exports:
        check_export(name, cfg.dim)
    indices = _scan_indices(len(reader), scans, stride, dataset)
    cfg, extent_note = fit_to_data(cfg, dataset_origins(reader, indices))  # where --map-center / --extent leave it open
    if extent_note:
        _warn(extent_note)
    outdir = outdir or Path("results") / f"{Path(dataset).stem}-{datetime.now():%Y%m%d-%H%M%S}"
    if workers or scheduler or tile_size:
        if resume or checkpoint_every:
            _fail("--checkpoint-every / --resume are for single-process runs; a Dask run recomputes lost chunks itself")
        if arch not in ("cpu", "auto"):
            _fail("Dask runs use the CPU backend on every worker (--arch cpu)")
        if tile_size is not None and tile_size <= 2 * cfg.ell:
            _fail(f"--tile-size must exceed 2·ell = {2 * cfg.ell} m, got {tile_size}")
        if chunk_size < 1:
            _fail(f"--chunk-size must be ≥ 1, got {chunk_size}")
        pipeline.prepare_outdir(outdir)
        from tibki.cli_dask import fuse_with_dask

        fuse_with_dask(dataset, fmt, reader_options, indices, cfg, outdir,
                       exports, workers, scheduler, chunk_size, tile_size, on_error.value, threads, progress, started)
        return
    pipeline.prepare_outdir(outdir)
    running = _start_taichi(arch, threads)
    pipeline.warm_up(cfg)

    source = pipeline.RunSource(dataset, fmt, reader, indices)
    resumed = pipeline.resume_checkpoint(outdir, cfg, source) if resume else None
    if resume and resumed is None:
        typer.echo(f"no checkpoint in {outdir}: starting from the first scan")
    bki_map, done, report = resumed or (tibki.BKIMap(cfg), 0, pipeline.FuseReport())

    def checkpoint(position):
        if checkpoint_every and (done + position) % checkpoint_every == 0:
            pipeline.save_checkpoint(outdir, bki_map, done + position, report, source)

    remaining = indices[done:]
    try:
        _fuse_with_progress(bki_map, reader, remaining, report, on_error.value, checkpoint,
                            total=len(indices), done=done, progress=progress)
        dropped = dropped_warning(report.points_in, report.points_dropped["out_of_extent"], cfg)
        if dropped:
            _warn(dropped)
        empty = pipeline.nothing_fused(report, len(indices))
        if empty is not None:
            raise TibkiError(f"{empty}; no map written")
        with_progress_line(f"saving {outdir / 'map.npz'}", lambda line: bki_map.save(outdir / "map.npz", line))
        summary = pipeline.write_run_outputs(outdir, bki_map, cfg, report, exports, outdir / "map.npz", started,
                                             dataset=str(dataset), format=fmt, scans=len(indices), arch=running,
                                             arch_requested=arch, threads=threads, **reader.summary())
        pipeline.clear_checkpoint(outdir)
    finally:
        bki_map.destroy()
    typer.echo(f"{report.scans_fused} scans, {report.points_in} points → {summary['voxels']} voxels "
               f"{summary['voxels_by_state']} in {report.seconds_fuse:.2f} s of fusion; wrote {outdir}/")


def _fuse_with_progress(bki_map, reader, indices, report, on_error, checkpoint, total, done, progress):
    """pipeline.fuse_scans with a rich progress bar (or none), and a warning line per scan with no usable point."""
    from tibki import pipeline

    if not progress:
        pipeline.fuse_scans(bki_map, reader, indices, report, on_error, None, checkpoint, warn=_warn)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("fusing"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeRemainingColumn()) as bar:
        task = bar.add_task("fuse", total=total, completed=done, rate="")

        def advance(index, stats):
            seconds = max(report.seconds_fuse, 1e-9)
            bar.update(task, advance=1, rate=f"{report.scans_fused / seconds:.1f} scans/s "
                                             f"{report.points_in / seconds / 1e6:.2f} M points/s")

        pipeline.fuse_scans(bki_map, reader, indices, report, on_error, advance, checkpoint, warn=_warn)


@command()
def info(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder")) -> None:
    """Print a map file's configuration and voxel counts."""
    import numpy as np

    from tibki.distributed.tiled import TiledMap, is_tiled
    from tibki.mapfile import read_map_file

    if is_tiled(map_file):
        tiled = TiledMap(map_file)
        values = tiled.info()
        lo, hi = (_metres(bound, tiled.resolution) for bound in values["bounds_m"])
        typer.echo(f"{map_file}: tiled map, {values['tiles']} tiles of {values['tile_size_m']} m, "
                   f"{values['voxels']} observed voxels, {values['scans']} scans; bounds {lo} … {hi} m")
        typer.echo(tiled.config.to_yaml().rstrip())
        return
    arrays = read_map_file(map_file)
    cfg = arrays["config"]
    counts = arrays["counts"]
    typer.echo(f"{map_file}: {cfg.dim}-D, {cfg.num_class} classes, {cfg.kernel} kernel, "
               f"resolution {cfg.resolution} m, {len(counts)} observed voxels, "
               f"{int(arrays.get('scans_inserted', 0))} scans")
    if len(arrays["keys"]):
        lo, hi = arrays["keys"].min(axis=0), arrays["keys"].max(axis=0) + 1
        typer.echo(f"bounds: {_metres(lo * cfg.resolution, cfg.resolution)} … "
                   f"{_metres(hi * cfg.resolution, cfg.resolution)} m; mass {float(np.sum(counts)):.1f}")
    typer.echo(cfg.to_yaml().rstrip())


def _metres(values, resolution: float) -> str:
    """Coordinates printed to the resolution's decimals: -5.3, not -5.300000000000001 (key × resolution)."""
    from decimal import Decimal

    decimals = max(0, -Decimal(str(resolution)).normalize().as_tuple().exponent)
    return "[" + ", ".join(f"{float(v):.{decimals}f}" for v in values) + "]"


@command("config")
def config_command(preset: Optional[str] = typer.Option(None, help="print this preset instead")) -> None:
    """Print the default configuration (or a preset) as YAML."""
    import tibki

    cfg = tibki.preset(preset) if preset else tibki.MapConfig()
    typer.echo(cfg.to_yaml().rstrip())


@command("export")
def export_command(map_file: Path = typer.Argument(...),
                   to: str = typer.Option(..., "--to", help="csv, ply, bt, ot or png"),
                   output: Path = typer.Option(..., "-o", "--output"),
                   color_by: str = typer.Option("height", help="PLY colours: height, class or variance"),
                   arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """Export a map file as CSV, PLY, OctoMap .bt or PNG."""
    from tibki.exports import check_export, export_map

    check_export(to)
    if output.is_dir():
        raise TibkiError(f"-o '{output}' is a folder; name the file to write, e.g. {output / ('map.' + to)}")
    _start_taichi(arch, threads)
    bki_map = _open_map(map_file)
    try:
        export_map(bki_map, to, output, color_by=color_by)
    finally:
        bki_map.destroy()
    typer.echo(f"wrote {output}")


def _open_map(path: Path):
    """A BKIMap from a map file, or a TiledMap from a manifest (both have extract, query, destroy)."""
    import tibki
    from tibki.distributed.tiled import TiledMap, is_tiled
    from tibki.fileio import with_progress_line

    if is_tiled(path):
        return TiledMap(path)
    return with_progress_line(f"loading {path}", lambda line: tibki.BKIMap.load(path, line))


@command()
def query(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder"),
          points: Path = typer.Option(..., help="points to query: .npy or text (x y [z] per row)"),
          output: Optional[Path] = typer.Option(None, "-o", "--output", help="CSV of the answers (default: print)"),
          arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """The posterior of the voxel at each point: x,y,z,prob,var,state,class,observed."""
    import numpy as np

    from tibki.exports import query_csv

    _start_taichi(arch, threads)
    try:
        xyz = np.load(points) if points.suffix == ".npy" else np.loadtxt(points, ndmin=2, delimiter=None)
    except (OSError, ValueError) as exc:
        _fail(f"cannot read points file '{points}': {one_line(exc)}")
    bki_map = _open_map(map_file)
    try:
        if xyz.ndim != 2 or xyz.shape[1] < bki_map.dim or not np.all(np.isfinite(xyz[:, :bki_map.dim])):
            _fail(f"points file '{points}' needs {bki_map.dim} finite coordinates per row, got shape {xyz.shape}")
        text = query_csv(xyz[:, :bki_map.dim], bki_map.query(xyz[:, :bki_map.dim]))
    finally:
        bki_map.destroy()
    if output is None:
        typer.echo(text.rstrip())
    else:
        from tibki.fileio import atomic_write

        atomic_write(output, lambda handle: handle.write(text.encode()))
        typer.echo(f"wrote {output}")


@command()
def demo(outdir: Path = typer.Option(Path("results/demo"), "-o", "--outdir"),
         size: str = typer.Option("full", help="full (about a minute on 2 cores) or tiny"),
         world: str = typer.Option("default", help="yard (default), warehouse or forest"),
         seed: int = typer.Option(0), octomap: bool = typer.Option(True, help="run the OctoMap baseline"),
         threads: int = typer.Option(0, help="CPU threads (0: all)"),
         arch: str = typer.Option("cpu", help=ARCH_HELP)) -> None:
    """Simulate a drive through a procedural world, fuse it with tibki and its baselines, and score the maps."""
    from tibki.demo import SIZES, run_demo

    if size not in SIZES:
        _fail(f"--size must be one of {sorted(SIZES)}, got {size!r}")
    _start_taichi(arch, threads)
    run_demo(outdir, size=size, world_name=world, seed=seed, octomap=octomap, echo=typer.echo)


@command("eval")
def eval_command(maps: list[Path] = typer.Argument(..., help="tibki map .npz files, scored on the union of their voxels"),
                 truth: str = typer.Option(..., help="world.json, sim:NAME[:SEED], an OctoMap .bt, or labelled "
                                                     "points (.npy / .txt / .pcd: x y z class)"),
                 output: Optional[Path] = typer.Option(None, "-o", "--output", help="write the metrics as JSON"),
                 arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """Score maps against ground truth: ROC/AUC, precision/recall, coverage and IoU (or the SemanticKITTI
    point protocol for labelled points)."""
    from tibki.evaluation.files import evaluate_files
    from tibki.evaluation.report import format_results

    _start_taichi(arch, threads)
    try:
        results = evaluate_files(maps, truth)
    except ValueError as exc:  # TibkiError is one; evaluation's own checks raise plain ValueError too
        _fail(one_line(exc))
    typer.echo(format_results(results))
    if output is not None:
        from tibki.fileio import write_json

        write_json(output, results)
        typer.echo(f"wrote {output}")


def _exit_on_sigterm(signum, frame) -> None:
    """SIGTERM (kill, a job scheduler's timeout) unwinds like Ctrl-C, so atomic writes remove their
    temporary files instead of leaving them in OUTDIR."""
    sys.exit(128 + signum)


def main() -> None:
    """Entry point of the `tibki` command."""
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    app()
