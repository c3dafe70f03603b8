"""The tibki command line: fuse a dataset into a map, inspect, configure and export maps."""
import time
from datetime import datetime
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(help="Continuous occupancy and semantic mapping by Bayesian kernel inference.",
                  no_args_is_help=True, add_completion=False)

# Command-line overrides and the config fields they set.
OVERRIDES = {"resolution": float, "sf2": float, "ell": float, "free_resolution": float, "ds_resolution": float,
             "max_range": float, "free_thresh": float, "occupied_thresh": float, "var_thresh": float,
             "prior_A": float, "prior_B": float, "num_class": int, "kernel": str}


class OnError(str, Enum):
    """What fuse does with a scan it cannot read: stop, or record it and go on."""

    raise_ = "raise"
    skip = "skip"


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _scan_indices(count: int, scans: Optional[str], stride: int) -> list:
    start, stop = 0, count
    if scans:
        try:
            first, _, last = scans.partition(":")
            start = int(first) if first else 0
            stop = int(last) if last else count
        except ValueError:
            _fail(f"--scans must be START:STOP (e.g. 0:100), got {scans!r}")
    if stride < 1:
        _fail(f"--stride must be ≥ 1, got {stride}")
    return list(range(max(start, 0), min(stop, count), stride))


def _start_taichi(arch: str, threads: int) -> None:
    import tibki

    if not tibki.taichi_initialized():
        tibki.init(arch, threads=threads)


@app.command()
def fuse(
    dataset: Path = typer.Argument(..., help="PCD / PLY / NPY folder, KITTI sequence, CARMEN log or ROS bag"),
    outdir: Optional[Path] = typer.Option(None, "-o", "--outdir", help="default: a new folder under results/"),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML with the original parameter names"),
    preset: Optional[str] = typer.Option(None, help="a named parameter set, e.g. la3dm_sim_structured"),
    fmt: Optional[str] = typer.Option(None, "--format", help="pcd, kitti, semantickitti, carmen, bag, points"),
    label_map: Optional[Path] = typer.Option(None, help="SemanticKITTI label-map YAML (learning_map)"),
    labels: Optional[str] = typer.Option(None, help="SemanticKITTI label folder: labels or predictions"),
    poses: Optional[Path] = typer.Option(None, help="poses file of a PLY/NPY folder (KITTI or TUM)"),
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
    scans: Optional[str] = typer.Option(None, help="range START:STOP of scans to fuse"),
    stride: int = typer.Option(1, help="fuse every n-th scan"),
    arch: str = typer.Option("cpu", help="cpu, cuda, vulkan, metal or opengl"),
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
    """Fuse every scan of DATASET into one map: OUTDIR gets map.npz, config.yaml and summary.json."""
    started = time.perf_counter()
    import tibki
    from tibki import pipeline
    from tibki.exports import check_export
    from tibki.readers import detect_format, open_dataset

    exports = [e for e in export.split(",") if e]
    for name in exports:  # before fusing, not after
        try:
            check_export(name)
        except ValueError as exc:
            _fail(str(exc))
    try:
        fmt = fmt or detect_format(dataset)
        reader = open_dataset(dataset, fmt, label_map=label_map, labels=labels, poses=poses)
        base = tibki.MapConfig.from_yaml(config) if config else (tibki.preset(preset) if preset else tibki.MapConfig())
        values = dict(resolution=resolution, sf2=sf2, ell=ell, free_resolution=free_resolution,
                      ds_resolution=ds_resolution, max_range=max_range, free_thresh=free_thresh,
                      occupied_thresh=occupied_thresh, var_thresh=var_thresh, prior_A=prior_a, prior_B=prior_b,
                      num_class=num_class, kernel=kernel)
        changes = {k: v for k, v in values.items() if v is not None}
        dim = 2 if fmt == "carmen" else 3
        if dim != base.dim:
            changes["dim"] = dim
        cfg = base.replace(**changes)
    except tibki.TibkiError as exc:
        _fail(str(exc))
    indices = _scan_indices(len(reader), scans, stride)
    outdir = outdir or Path("results") / f"{Path(dataset).stem}-{datetime.now():%Y%m%d-%H%M%S}"
    outdir.mkdir(parents=True, exist_ok=True)
    if workers or scheduler or tile_size:
        if resume or checkpoint_every:
            _fail("--checkpoint-every / --resume are for single-process runs; a Dask run recomputes lost chunks itself")
        if arch != "cpu":
            _fail("Dask runs use the CPU backend on every worker (--arch cpu)")
        if tile_size is not None and tile_size <= 2 * cfg.ell:
            _fail(f"--tile-size must exceed 2·ell = {2 * cfg.ell} m, got {tile_size}")
        if chunk_size < 1:
            _fail(f"--chunk-size must be ≥ 1, got {chunk_size}")
        from tibki.cli_dask import fuse_with_dask

        fuse_with_dask(dataset, fmt, dict(label_map=label_map, labels=labels, poses=poses), indices, cfg, outdir,
                       exports, workers, scheduler, chunk_size, tile_size, on_error.value, threads, progress, started)
        return
    _start_taichi(arch, threads)
    pipeline.warm_up(cfg)

    resumed = pipeline.load_checkpoint(outdir) if resume else None
    if resume and resumed is None:
        typer.echo(f"no checkpoint in {outdir}: starting from the first scan")
    if resumed is not None:
        bki_map, done, report = resumed
        if bki_map.config != cfg:
            bki_map.destroy()
            _fail(f"the checkpoint in {outdir} was made with another configuration")
    else:
        bki_map, done, report = tibki.BKIMap(cfg), 0, pipeline.FuseReport()

    def checkpoint(position):
        if checkpoint_every and (done + position) % checkpoint_every == 0:
            pipeline.save_checkpoint(outdir, bki_map, done + position, report)

    remaining = indices[done:]
    try:
        if progress:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            with Progress(TextColumn("fusing"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                          TimeRemainingColumn()) as bar:
                task = bar.add_task("fuse", total=len(indices), completed=done, rate="")

                def advance(index, stats):
                    seconds = max(report.seconds_fuse, 1e-9)
                    bar.update(task, advance=1, rate=f"{report.scans_fused / seconds:.1f} scans/s "
                                                     f"{report.points_in / seconds / 1e6:.2f} M points/s")

                pipeline.fuse_scans(bki_map, reader, remaining, report, on_error.value, advance, checkpoint)
        else:
            pipeline.fuse_scans(bki_map, reader, remaining, report, on_error.value, None, checkpoint)
    except tibki.TibkiError as exc:
        _fail(str(exc))
    bki_map.save(outdir / "map.npz")
    summary = pipeline.write_run_outputs(outdir, bki_map, cfg, report, exports, outdir / "map.npz", started,
                                         dataset=str(dataset), format=fmt, scans=len(indices), arch=arch,
                                         threads=threads)
    pipeline.clear_checkpoint(outdir)
    bki_map.destroy()
    typer.echo(f"{report.scans_fused} scans, {report.points_in} points → {summary['voxels']} voxels "
               f"{summary['voxels_by_state']} in {report.seconds_fuse:.2f} s of fusion; wrote {outdir}/")


@app.command()
def info(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder")) -> None:
    """Print a map file's configuration and voxel counts."""
    import numpy as np

    from tibki import MapFileError
    from tibki.distributed.tiled import TiledMap, is_tiled
    from tibki.mapfile import read_map_file

    if is_tiled(map_file):
        try:
            tiled = TiledMap(map_file)
        except MapFileError as exc:
            _fail(str(exc))
        values = tiled.info()
        typer.echo(f"{map_file}: tiled map, {values['tiles']} tiles of {values['tile_size_m']} m, "
                   f"{values['voxels']} observed voxels, {values['scans']} scans; bounds {values['bounds_m'][0]} … "
                   f"{values['bounds_m'][1]} m")
        typer.echo(tiled.config.to_yaml().rstrip())
        return
    try:
        arrays = read_map_file(map_file)
    except MapFileError as exc:
        _fail(str(exc))
    cfg = arrays["config"]
    counts = arrays["counts"]
    typer.echo(f"{map_file}: {cfg.dim}-D, {cfg.num_class} classes, {cfg.kernel} kernel, "
               f"resolution {cfg.resolution} m, {len(counts)} observed voxels, "
               f"{int(arrays.get('scans_inserted', 0))} scans")
    if len(arrays["keys"]):
        lo, hi = arrays["keys"].min(axis=0), arrays["keys"].max(axis=0) + 1
        typer.echo(f"bounds: {(lo * cfg.resolution).tolist()} … {(hi * cfg.resolution).tolist()} m; "
                   f"mass {float(np.sum(counts)):.1f}")
    typer.echo(cfg.to_yaml().rstrip())


@app.command("config")
def config_command(preset: Optional[str] = typer.Option(None, help="print this preset instead")) -> None:
    """Print the default configuration (or a preset) as YAML."""
    import tibki

    try:
        cfg = tibki.preset(preset) if preset else tibki.MapConfig()
    except tibki.ConfigError as exc:
        _fail(str(exc))
    typer.echo(cfg.to_yaml().rstrip())


@app.command("export")
def export_command(map_file: Path = typer.Argument(...),
                   to: str = typer.Option(..., "--to", help="csv, ply, bt, ot or png"),
                   output: Path = typer.Option(..., "-o", "--output"),
                   color_by: str = typer.Option("height", help="PLY colours: height, class or variance"),
                   arch: str = typer.Option("cpu"), threads: int = typer.Option(0)) -> None:
    """Export a map file as CSV, PLY, OctoMap .bt or PNG."""
    import tibki
    from tibki.exports import export_map

    _start_taichi(arch, threads)
    try:
        bki_map = _open_map(map_file)
    except tibki.TibkiError as exc:
        _fail(str(exc))
    try:
        export_map(bki_map, to, output, color_by=color_by)
    except ValueError as exc:
        _fail(str(exc))
    finally:
        bki_map.destroy()
    typer.echo(f"wrote {output}")


def _open_map(path: Path):
    """A BKIMap from a map file, or a TiledMap from a manifest (both have extract, query, destroy)."""
    import tibki
    from tibki.distributed.tiled import TiledMap, is_tiled

    return TiledMap(path) if is_tiled(path) else tibki.BKIMap.load(path)


@app.command()
def query(map_file: Path = typer.Argument(..., help="a tibki map .npz, or a tiled map's manifest.json / folder"),
          points: Path = typer.Option(..., help="points to query: .npy or text (x y [z] per row)"),
          output: Optional[Path] = typer.Option(None, "-o", "--output", help="CSV of the answers (default: print)"),
          arch: str = typer.Option("cpu"), threads: int = typer.Option(0)) -> None:
    """The posterior of the voxel at each point: x,y,z,prob,var,state,class,observed."""
    import numpy as np

    import tibki
    from tibki.exports import query_csv

    _start_taichi(arch, threads)
    try:
        xyz = np.load(points) if points.suffix == ".npy" else np.loadtxt(points, ndmin=2, delimiter=None)
    except (OSError, ValueError) as exc:
        _fail(f"cannot read points file '{points}': {exc}")
    try:
        bki_map = _open_map(map_file)
    except tibki.TibkiError as exc:
        _fail(str(exc))
    try:
        if xyz.ndim != 2 or xyz.shape[1] < bki_map.dim or not np.all(np.isfinite(xyz[:, :bki_map.dim])):
            _fail(f"points file '{points}' needs {bki_map.dim} finite coordinates per row, got shape {xyz.shape}")
        text = query_csv(xyz[:, :bki_map.dim], bki_map.query(xyz[:, :bki_map.dim]))
    finally:
        bki_map.destroy()
    if output is None:
        typer.echo(text.rstrip())
    else:
        from tibki.mapfile import atomic_write

        atomic_write(output, lambda handle: handle.write(text.encode()))
        typer.echo(f"wrote {output}")


@app.command()
def demo(outdir: Path = typer.Option(Path("results/demo"), "-o", "--outdir"),
         size: str = typer.Option("full", help="full (about a minute on 2 cores) or tiny"),
         world: str = typer.Option("default", help="yard (default), warehouse or forest"),
         seed: int = typer.Option(0), octomap: bool = typer.Option(True, help="run the OctoMap baseline"),
         threads: int = typer.Option(0, help="CPU threads (0: all)"), arch: str = typer.Option("cpu")) -> None:
    """Simulate a drive through a procedural world, fuse it with tibki and its baselines, and score the maps."""
    import tibki
    from tibki.demo import SIZES, run_demo

    if size not in SIZES:
        _fail(f"--size must be one of {sorted(SIZES)}, got {size!r}")
    _start_taichi(arch, threads)
    try:
        run_demo(outdir, size=size, world_name=world, seed=seed, octomap=octomap, echo=typer.echo)
    except tibki.TibkiError as exc:
        _fail(str(exc))


@app.command("eval")
def eval_command(maps: list[Path] = typer.Argument(..., help="tibki map .npz files, scored on the union of their voxels"),
                 truth: str = typer.Option(..., help="world.json, sim:NAME[:SEED], an OctoMap .bt, labelled "
                                                     "points (.npy / .txt / .pcd: x y z class) or a SemanticKITTI "
                                                     "sequence folder (velodyne/, labels/, poses.txt, calib.txt)"),
                 label_map: Optional[Path] = typer.Option(None, "--label-map",
                                                          help="SemanticKITTI label-map YAML (labels, learning_map): "
                                                               "class names; a sequence's labels go through it"),
                 output: Optional[Path] = typer.Option(None, "-o", "--output", help="write the metrics as JSON"),
                 arch: str = typer.Option("cpu"), threads: int = typer.Option(0)) -> None:
    """Score maps against ground truth: ROC/AUC, precision/recall, coverage and IoU (or, for labelled
    points or a SemanticKITTI sequence, the semantic BKI authors' protocol: per-class IoU, mIoU, accuracy)."""
    import tibki
    from tibki.evaluation.files import evaluate_files
    from tibki.evaluation.report import format_results

    _start_taichi(arch, threads)
    try:
        results = evaluate_files(maps, truth, label_map)
    except (tibki.TibkiError, ValueError) as exc:
        _fail(str(exc))
    typer.echo(format_results(results))
    if output is not None:
        from tibki.pipeline import write_json

        write_json(output, results)
        typer.echo(f"wrote {output}")


def main() -> None:
    """Entry point of the `tibki` command."""
    app()
