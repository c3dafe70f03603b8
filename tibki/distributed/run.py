"""Client side: split scans into chunks, submit them, reduce partial maps as a tree, or build tiles."""
import functools
import json
from pathlib import Path

from ..io.fileio import atomic_write
from ..run.loop import FuseReport
from . import tasks
from .tasks import DatasetSpec
from .tiled import MANIFEST, TILED_FORMAT, TILED_VERSION


def chunks_of(indices, chunk_size: int) -> list:
    """Consecutive chunks of at most chunk_size scan indices."""
    indices = list(indices)
    if chunk_size < 1:
        raise ValueError(f"chunk size must be ≥ 1, got {chunk_size}")
    return [indices[i:i + chunk_size] for i in range(0, len(indices), chunk_size)]


def tree_reduce(client, futures: list, merge, fan_in: int = 4):
    """One future from many by merging fan_in at a time on the workers (depth ⌈log_fan_in n⌉)."""
    level = 0
    while len(futures) > 1:
        futures = [client.submit(merge, *futures[i:i + fan_in], key=f"tibki-merge-{level}-{i}-{futures[i].key}",
                                 retries=3)
                   for i in range(0, len(futures), fan_in)]
        level += 1
    return futures[0]


def fuse_on_dask(client, spec: DatasetSpec, indices, config, chunk_size: int = 25, on_error: str = "raise",
                 threads_per_task: int = 0, retries: int = 3, progress=None):
    """(SparseCounts, FuseReport) of all scans `indices`, fused in chunks on the cluster and merged
    exactly. A chunk whose worker dies is recomputed (up to `retries` times)."""
    chunks = chunks_of(indices, chunk_size)
    futures = [client.submit(tasks.fuse_chunk, spec, chunk, config, on_error, "cpu", threads_per_task,
                             retries=retries, pure=False) for chunk in chunks]
    result = tree_reduce(client, futures, functools.partial(tasks.merge_partials, config, threads=threads_per_task))
    if progress is not None:  # progress(scans done) as chunks finish
        from dask.distributed import as_completed

        size = {f.key: len(c) for f, c in zip(futures, chunks)}
        for future in as_completed(futures):
            progress(size[future.key])
    return result.result()


def fuse_tiled_on_dask(client, spec: DatasetSpec, indices, config, outdir, tile_size_m: float,
                       chunk_size: int = 25, on_error: str = "raise", threads_per_task: int = 0,
                       retries: int = 3) -> dict:
    """Fuse into tiles of tile_size_m metres: training points are computed per chunk, sent to the
    tiles within ℓ of them, and each tile is fused and written by one task. Writes outdir/tiles/*.npz
    and outdir/manifest.json; returns the manifest."""
    import numpy as np

    outdir = Path(outdir)
    (outdir / "tiles").mkdir(parents=True, exist_ok=True)
    tile_voxels = [int(np.ceil(tile_size_m / config.resolution))] * config.dim
    if tile_voxels[0] * config.resolution <= 2 * config.ell:
        raise ValueError(f"tile size {tile_size_m} m must exceed 2·ell = {2 * config.ell} m")
    chunks = [client.submit(tasks.training_chunk, spec, chunk, config, tile_voxels, on_error, "cpu",
                            threads_per_task, retries=retries, pure=False) for chunk in chunks_of(indices, chunk_size)]
    touched = [{tuple(t) for t in tiles} for tiles in
               client.gather([client.submit(tasks.tiles_of, c, retries=retries) for c in chunks])]
    report = functools.reduce(FuseReport.combine, client.gather(
        [client.submit(tasks.report_of, c, retries=retries) for c in chunks]))
    entries = []
    for tile in sorted(set().union(*touched)):
        parts = [client.submit(tasks.bucket_of, c, tile, retries=retries) for c, tiles in zip(chunks, touched)
                 if tile in tiles]
        name = "tiles/tile_" + "_".join(str(v) for v in tile) + ".npz"
        entries.append((name, client.submit(tasks.fuse_tile, tile, config, tile_voxels, str(outdir / name),
                                            report.scans_fused, *parts, threads=threads_per_task,
                                            retries=retries, pure=False)))
    manifest = {"format": TILED_FORMAT, "version": TILED_VERSION, "config": config.to_yaml(),
                "tile_voxels": tile_voxels, "scans": report.scans_fused,
                "tiles": [{"file": name, **future.result()} for name, future in entries],
                "report": report.to_dict()}
    text = json.dumps(manifest, indent=1).encode()
    atomic_write(outdir / MANIFEST, lambda handle: handle.write(text))
    return manifest
