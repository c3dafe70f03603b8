"""`tibki fuse --workers N | --scheduler ADDR [--tile-size M]`: the Dask side of the fuse command."""
import time
from pathlib import Path

import typer


def open_client(workers: int, scheduler: str, threads: int):
    """(client, cluster or None): a LocalCluster of `workers` processes, or the cluster at `scheduler`."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise typer.BadParameter("--workers / --scheduler need Dask: pip install 'tibki[dask]'") from None
    if scheduler:
        return Client(scheduler, timeout="20s"), None
    cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


def fuse_with_dask(dataset, fmt, options, indices, cfg, outdir: Path, exports, workers, scheduler, chunk_size,
                   tile_size, on_error, threads, progress, started) -> None:
    """Fuse on Dask and write OUTDIR as the single-process fuse does (or a tiled map with tile_size)."""
    import tibki
    from tibki import pipeline
    from tibki.cli import _fail as fail
    from tibki.cli import _start_taichi as start_taichi
    from tibki.distributed import DatasetSpec, TiledMap, fuse_on_dask, fuse_tiled_on_dask
    from tibki.fileio import with_progress_line

    spec = DatasetSpec(str(Path(dataset).resolve()), fmt, {k: str(v) if isinstance(v, Path) else v
                                                          for k, v in options.items() if v is not None})
    try:
        client, cluster = open_client(workers, scheduler, threads)
    except (typer.BadParameter, OSError) as exc:
        fail(str(exc))
    where = scheduler or f"a local cluster of {max(workers, 1)} worker processes"
    typer.echo(f"fusing {len(indices)} scans in chunks of {chunk_size} on {where}")
    start = time.perf_counter()
    try:
        if tile_size:
            manifest = fuse_tiled_on_dask(client, spec, indices, cfg, outdir, tile_size, chunk_size, on_error,
                                          threads_per_task=threads or 1)
            report = pipeline.FuseReport.from_dict(manifest["report"])
            result_map = TiledMap(outdir)
        else:
            bar = _progress(len(indices)) if progress else None
            counts, report = fuse_on_dask(client, spec, indices, cfg, chunk_size, on_error, threads or 1,
                                          progress=(lambda n: bar.advance(n)) if bar else None)
            if bar:
                bar.stop()
    except tibki.TibkiError as exc:
        fail(str(exc))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    seconds_cluster = time.perf_counter() - start
    empty = pipeline.nothing_fused(report, len(indices))
    if empty is not None:
        fail(empty if tile_size else f"{empty}; no map written")
    start_taichi("cpu", threads)
    if not tile_size:
        result_map = tibki.BKIMap.from_counts(cfg, counts.keys, counts.counts, counts.scans,
                                              training_inserted=counts.training_points)
        with_progress_line(f"saving {outdir / 'map.npz'}", lambda line: result_map.save(outdir / "map.npz", line))
    dask_options = {"workers": workers, "scheduler": scheduler, "chunk_size": chunk_size, "tile_size": tile_size}
    summary = pipeline.write_run_outputs(outdir, result_map, cfg, report, exports,
                                         outdir / ("manifest.json" if tile_size else "map.npz"), started,
                                         dataset=str(dataset), format=fmt, scans=len(indices), arch="cpu",
                                         seconds_cluster=seconds_cluster, dask=dask_options)
    result_map.destroy()
    typer.echo(f"{report.scans_fused} scans, {report.points_in} points → {summary['voxels']} voxels "
               f"{summary['voxels_by_state']} in {seconds_cluster:.2f} s on Dask; wrote {outdir}/")


class _progress:
    """A rich bar of scans done."""

    def __init__(self, total: int):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("fusing on Dask"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        self.task = self.bar.add_task("fuse", total=total)
        self.bar.start()

    def advance(self, n: int) -> None:
        """n more scans are fused."""
        self.bar.update(self.task, advance=n)

    def stop(self) -> None:
        """Close the bar."""
        self.bar.stop()
