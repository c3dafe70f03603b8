"""The tibki command line: fuse a dataset into a map, inspect, configure and export maps."""
import contextlib
import functools
import signal
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from tibki.run.cli_options import config_overrides, with_config_options
from tibki.core.errors import TibkiError
from tibki.readers import formats_help, formats_taking

app = typer.Typer(help="Continuous occupancy and semantic mapping by Bayesian kernel inference.",
                  no_args_is_help=True, add_completion=False)

# --arch values (runtime.BACKENDS): a named backend must be the one that runs; auto takes CUDA where it
# starts, else the CPU (not ti.gpu's list, which ends in OpenGL: without a GPU, Mesa's software renderer).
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


def _check_threads(threads: int) -> None:
    """--threads counts CPU threads, 0 meaning all: refuse a negative number."""
    if threads < 0:
        raise TibkiError(f"--threads must be ≥ 0 (0: all CPU threads), got {threads}")


def _start_taichi(arch: str, threads: int) -> str:
    """Taichi on `arch` (runtime.start_backend); its note, if any, as a warning line."""
    from tibki.core.runtime import start_backend

    _check_threads(threads)
    running, note = start_backend(arch, threads)
    if note:
        _warn(note)
    return running


@command()
@with_config_options
def fuse(
    dataset: Path = typer.Argument(..., help="PCD / PLY / NPY folder, KITTI sequence, CARMEN log or ROS bag"),
    outdir: Optional[Path] = typer.Option(None, "-o", "--outdir", help="default: a new folder under results/"),
    config: Optional[list[Path]] = typer.Option(None, "--config", help="YAML with the original parameter names; "
                                                "repeatable, later files win (e.g. semantic_bki.yaml, then the "
                                                "dataset's yaml, as the original launch files layer them)"),
    preset: Optional[str] = typer.Option(None, help="a named parameter set, e.g. la3dm_sim_structured"),
    fmt: Optional[str] = typer.Option(None, "--format", help=f"the dataset's format (default: detected) — "
                                                             f"{formats_help()}"),
    label_map: Optional[Path] = typer.Option(None, help=f"label-map YAML (learning_map) [{formats_taking('label_map')}]"),
    labels: Optional[str] = typer.Option(None, help=f"label folder: labels or predictions [{formats_taking('labels')}]"),
    poses: Optional[Path] = typer.Option(None, help=f"poses file (KITTI or TUM rows) [{formats_taking('poses')}]"),
    odometry: Optional[str] = typer.Option(None, help="place the scans by LiDAR odometry instead of the dataset's "
                                                      "poses (for scans without any): kiss-icp or small-gicp (needs "
                                                      "tibki\\[odometry]); OUTDIR/poses.txt gets the poses",
                                           rich_help_panel="Odometry"),
    odometry_voxel: Optional[float] = typer.Option(None, help="the odometry's voxel size in metres (default: "
                                                              "KISS-ICP's max range / 100, small_gicp's 1 m)",
                                                   rich_help_panel="Odometry"),
    flow: Optional[str] = typer.Option(None, help="scene flow of a --spatiotemporal map: dataset (default: what the "
                                                  "files carry) or estimate (each labelled object's motion "
                                                  "registered between consecutive scans, tibki.sceneflow)"),
    no_return: Optional[str] = typer.Option(None, "--no-return",
                                            help="beams without a return: skip (default), free (free space up to "
                                                 "the no-return range, cut at max-range) or free:<metres> "
                                                 f"[{formats_taking('no_return')}]"),
    scans: Optional[str] = typer.Option(None, help="range START:STOP of scans to fuse"),
    stride: int = typer.Option(1, help="fuse every n-th scan"),
    arch: str = typer.Option("cpu", help=ARCH_HELP),
    threads: int = typer.Option(0, help="CPU threads (0: all)"),
    export: str = typer.Option("", help="comma-separated exports: csv, ply, bt, ot, png"),
    checkpoint_every: int = typer.Option(0, help="save a checkpoint every N scans (0: never)"),
    resume: bool = typer.Option(False, help="continue from the checkpoint in OUTDIR"),
    force: bool = typer.Option(False, help="with --resume: overwrite a finished map in OUTDIR that another "
                                           "dataset, scan selection, run option or configuration made"),
    on_error: OnError = typer.Option(OnError.raise_, help="raise, or skip a scan that cannot be read"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    visualize: bool = typer.Option(False, help="show the scans and the map growing in a 3-D window (Polyscope, "
                                               "tibki\\[view]); it stays open when the run ends, until closed"),
    workers: int = typer.Option(0, help="fuse on a local Dask cluster of N worker processes (needs tibki\\[dask])",
                                rich_help_panel="Dask"),
    scheduler: Optional[str] = typer.Option(None, help="fuse on an existing Dask cluster, e.g. tcp://host:8786",
                                            rich_help_panel="Dask"),
    chunk_size: int = typer.Option(0, help="scans per Dask task (0: one chunk per worker thread, or 25 with "
                                      "--tile-size)", rich_help_panel="Dask"),
    tile_size: Optional[float] = typer.Option(None, help="write a tiled map of TILE_SIZE-metre tiles "
                                                         "(manifest.json + tiles/) instead of one map.npz",
                                              rich_help_panel="Dask"),
    **parameters,
) -> None:
    """Fuse every scan of DATASET into one map: OUTDIR gets map.npz, config.yaml and summary.json
    (written last: a run that did not finish leaves none). Every map parameter has its option
    (Parameters); the map is centred on the scans unless --map-center / --extent say otherwise.
    OUTDIR is locked while the run lasts: a second run into it is refused."""
    from tibki.run.fusion import FusionRun, RunHooks, claimed_outdir, plan_run

    _show_warnings_as_lines()
    _check_threads(threads)
    if checkpoint_every < 0:
        raise TibkiError(f"--checkpoint-every must be ≥ 0 (0: never), got {checkpoint_every}")
    dask = bool(workers or scheduler or tile_size)
    if dask and (resume or checkpoint_every):
        raise TibkiError("--checkpoint-every / --resume are for single-process runs; a Dask run recomputes lost "
                         "chunks itself")
    if dask and visualize:
        raise TibkiError("--visualize shows a run fused in this process; leave out --workers/--scheduler/--tile-size")
    if dask and arch not in ("cpu", "auto"):
        raise TibkiError("Dask runs use the CPU backend on every worker (--arch cpu)")
    if odometry_voxel is not None and odometry is None:
        raise TibkiError("--odometry-voxel is a setting of --odometry; name the odometry (kiss-icp or small-gicp)")
    watcher = None
    if visualize:
        from tibki.viewer.live import LiveView

        watcher = LiveView()  # first: a missing display or extra is said before any work
    placing = None
    if odometry is not None:
        from tibki.odometry import OdometrySettings

        placing = OdometrySettings(odometry, odometry_voxel, threads=threads)
    with _odometry_progress(progress and placing is not None) as placed:
        plan = plan_run(dataset, fmt, dict(label_map=label_map, labels=labels, poses=poses, no_return=no_return),
                        config or (), preset, config_overrides(parameters), scans, stride, outdir,
                        [e for e in export.split(",") if e], on_error.value, placing, resume, placed, flow)
    for line in plan.notes:
        typer.echo(line, err=True)
    from tibki.io.fileio import with_progress_line

    hooks = RunHooks(echo=typer.echo, warn=_warn, progress=_progress_bar if progress else None,
                     with_progress=with_progress_line, note=lambda line: typer.echo(line, err=True), watcher=watcher)
    if dask:
        from tibki.distributed.fusion_run import DaskFusionRun

        run = DaskFusionRun(plan, workers, scheduler, chunk_size, tile_size, threads, hooks)
    else:
        run = FusionRun(plan, arch, threads, checkpoint_every, resume, hooks)
    with claimed_outdir(plan, resume, force):  # locked for the run; --resume keeps another run's finished map
        run.run()
    if watcher is not None:
        watcher.ps.show()  # the window stays until its user closes it


@contextlib.contextmanager
def _odometry_progress(shown: bool):
    """A rich bar of scans placed by odometry, when shown; yields progress(done, total) or None."""
    if not shown:
        yield None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("odometry"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()) as bar:
        task = bar.add_task("odometry", total=None)
        yield lambda done, total: bar.update(task, completed=done, total=total)


@contextlib.contextmanager
def _progress_bar(total: int, done: int):
    """A rich bar of scans fused (with rates where the run reports them); yields advance(index, stats, report)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("fusing"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeRemainingColumn()) as bar:
        task = bar.add_task("fuse", total=total, completed=done, rate="")

        def advance(index, stats, report):
            rate = ""
            if report is not None:
                seconds = max(report.seconds_fuse, 1e-9)
                rate = (f"{report.scans_fused / seconds:.1f} scans/s "
                        f"{report.points_in / seconds / 1e6:.2f} M points/s")
            bar.update(task, advance=1, rate=rate)

        yield advance


@command()
def info(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder")) -> None:
    """Print a map file's configuration and voxel counts."""
    import numpy as np

    from tibki.distributed.tiled import TiledMap, is_tiled
    from tibki.io.mapfile import read_map_file, refuse_bad_counts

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
    refuse_bad_counts(map_file, counts)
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
                   color_by: str = typer.Option("height", help="PLY colours: height, class, probability or variance"),
                   arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """Export a map file as CSV, PLY, OctoMap .bt or PNG."""
    from tibki.io.exports import check_export, export_map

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
    from tibki.io.fileio import with_progress_line

    if is_tiled(path):
        return TiledMap(path)
    return with_progress_line(f"loading {path}", lambda line: tibki.BKIMap.load(path, line))


@command()
def view(map_file: Path = typer.Argument(..., help="a tibki map .npz"),
         color_by: str = typer.Option("class", help="occupied voxels' colours: class, height, probability or variance"),
         show: str = typer.Option("occupied", help="comma-separated states shown at the start: occupied, free, "
                                                   "unknown (the others can be switched on in the viewer)"),
         poses: Optional[Path] = typer.Option(None, help="sensor trajectory (KITTI or TUM rows; default: the "
                                                         "poses.txt beside the map, as --odometry writes it)"),
         screenshot: Optional[Path] = typer.Option(None, help="render headless into this PNG (EGL) instead of "
                                                              "opening a window"),
         camera: str = typer.Option(None, help="top (straight down, orthographic) or perspective (default: top "
                                               "for --screenshot, else perspective)"),
         max_voxels: int = typer.Option(2_000_000, help="voxels drawn per state at most; more are merged into "
                                                        "coarser ones (2, 4, … voxels a side)"),
         shading: str = typer.Option("lit", help="lit (depth to the eye) or flat (every voxel its colour exactly)"),
         arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """An interactive 3-D view of a map (Polyscope, tibki\\[view]), or with --screenshot a PNG of it."""
    from tibki.viewer import map_layers, trajectory_near
    from tibki.viewer import polyscope_view

    if max_voxels < 1:
        raise TibkiError(f"--max-voxels must be ≥ 1, got {max_voxels}")
    if screenshot is not None and screenshot.is_dir():
        raise TibkiError(f"--screenshot '{screenshot}' is a folder; name the PNG to write")
    polyscope_view._polyscope()  # the missing extra and display, before the map is loaded
    if screenshot is None:
        polyscope_view.require_display()
    _start_taichi(arch, threads)
    bki_map = _open_map(map_file)
    try:
        layers = map_layers(bki_map.extract(), color_by, [s.strip() for s in show.split(",") if s.strip()],
                            max_voxels)
    finally:
        bki_map.destroy()
    for layer in layers:
        if layer.level:
            typer.echo(f"{layer.name}: drawn as voxels of {layer.size:g} m ({len(layer.centers)} of them; "
                       f"--max-voxels {max_voxels})", err=True)
    trajectory = trajectory_near(map_file, poses)
    if screenshot is not None:
        polyscope_view.screenshot(layers, screenshot, trajectory, camera or "top", shading=shading)
        typer.echo(f"wrote {screenshot}")
    else:
        polyscope_view.show(layers, trajectory, camera or "perspective", shading)


@command()
def query(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder"),
          points: Path = typer.Option(..., help="points to query: .npy, or text of x y [z] per row (whitespace "
                                                "or commas; a header row naming x, y, z, as the export's CSV has)"),
          output: Optional[Path] = typer.Option(None, "-o", "--output", help="CSV of the answers (default: print)"),
          arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """The posterior of the voxel at each point: x,y,z,prob,var,state,class,observed."""
    import numpy as np

    from tibki.io.exports import query_csv
    from tibki.io.query_points import read_query_points

    _start_taichi(arch, threads)
    try:
        xyz = read_query_points(points)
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
        from tibki.io.fileio import atomic_write

        atomic_write(output, lambda handle: handle.write(text.encode()))
        typer.echo(f"wrote {output}")


@command()
def demo(outdir: Path = typer.Option(Path("results/demo"), "-o", "--outdir"),
         size: str = typer.Option("full", help="full (about a minute on 2 cores) or tiny"),
         world: str = typer.Option("default", help="yard (default), warehouse or forest; or dynamic: a street "
                                                    "with traffic, static BKI against D-BKI, forgetting and "
                                                    "OctoMap"),
         seed: int = typer.Option(0), octomap: bool = typer.Option(True, help="run the OctoMap baseline"),
         threads: int = typer.Option(0, help="CPU threads (0: all)"),
         arch: str = typer.Option("cpu", help=ARCH_HELP)) -> None:
    """Simulate a drive through a procedural world, fuse it with tibki and its baselines, and score the maps
    (--world dynamic: a street with moving cars and pedestrians, scored on ghosts and moving objects too)."""
    from tibki.run.demo import DYNAMIC_WORLD, SIZES, run_demo
    from tibki.sim import WORLDS

    if size not in SIZES:
        _fail(f"--size must be one of {sorted(SIZES)}, got {size!r}")
    if world not in WORLDS and world != DYNAMIC_WORLD:
        _fail(f"unknown world {world!r}; choose one of {sorted([*WORLDS, DYNAMIC_WORLD])}")
    _start_taichi(arch, threads)
    run_demo(outdir, size=size, world_name=world, seed=seed, octomap=octomap, echo=typer.echo)


@command("eval")
def eval_command(maps: list[Path] = typer.Argument(..., help="tibki map .npz files, scored on the union of their voxels"),
                 truth: str = typer.Option(..., help="world.json, sim:NAME[:SEED], an OctoMap .bt, labelled "
                                                     "points (.npy / .txt / .pcd: x y z class, or a folder of "
                                                     "labelled .pcd files) or a SemanticKITTI sequence folder "
                                                     "(velodyne/, labels/, poses.txt, calib.txt)"),
                 label_map: Optional[Path] = typer.Option(None, "--label-map",
                                                          help="SemanticKITTI label-map YAML (labels, learning_map): "
                                                               "class names; a sequence's labels go through it"),
                 output: Optional[Path] = typer.Option(None, "-o", "--output", help="write the metrics as JSON"),
                 arch: str = typer.Option("cpu", help=ARCH_HELP), threads: int = typer.Option(0)) -> None:
    """Score maps against ground truth: ROC/AUC, precision/recall, coverage and IoU (or, for labelled
    points or a SemanticKITTI sequence, the semantic BKI authors' protocol: per-class IoU, mIoU, accuracy)."""
    from tibki.evaluation.files import evaluate_files
    from tibki.evaluation.report import format_results

    _show_warnings_as_lines()
    _start_taichi(arch, threads)
    try:
        results = evaluate_files(maps, truth, label_map)
    except ValueError as exc:  # TibkiError is one; evaluation's own checks raise plain ValueError too
        _fail(one_line(exc))
    typer.echo(format_results(results))
    if output is not None:
        from tibki.io.fileio import write_json

        write_json(output, results)
        typer.echo(f"wrote {output}")


def _exit_on_sigterm(signum, frame) -> None:
    """SIGTERM (kill, a job scheduler's timeout) unwinds like Ctrl-C, so atomic writes remove their
    temporary files instead of leaving them in OUTDIR."""
    sys.exit(128 + signum)


def main() -> None:
    """Entry point of the `tibki` command."""
    from tibki.kernels.grid import defer_clears

    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    defer_clears()  # the process ends after its command: a map destroyed at the end need not be cleared
    app()
