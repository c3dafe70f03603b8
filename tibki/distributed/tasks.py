"""What Dask workers run. Pure functions of their arguments: a retried task recomputes the same
result, and only results of finished tasks are ever merged, so nothing is counted twice."""
import atexit
import functools
from dataclasses import dataclass, field

import numpy as np

from ..kernels.keys import row_groups
from .counts import SparseCounts


@dataclass
class DatasetSpec:
    """A dataset every worker opens itself: path (the same on every worker), format, reader options."""

    path: str
    fmt: str = None
    options: dict = field(default_factory=dict)

    def open(self):
        """The reader, opened once per worker process and kept for the worker's next tasks (a CARMEN
        log or a bag is parsed whole when opened: once per chunk would cost more than fusing it)."""
        from ..readers import open_dataset

        import os

        try:  # a file rewritten since (a long-lived cluster) is opened anew
            stat = os.stat(self.path)
            version = (stat.st_mtime_ns, stat.st_size)
        except OSError:
            version = None  # open_dataset says what is wrong with the path
        key = (self.path, self.fmt, repr(sorted(self.options.items())), version)
        if key not in _OPEN_READERS:
            _OPEN_READERS.clear()  # one dataset at a time: a worker serves one run
            _OPEN_READERS[key] = open_dataset(self.path, self.fmt, **self.options)
        return _OPEN_READERS[key]


_OPEN_READERS = {}  # this worker's reader, by DatasetSpec


def ensure_taichi(arch: str = "cpu", threads: int = 0) -> None:
    """Initialise Taichi in this worker process once (a worker is its own program), and have it finalised
    when the process exits, so that the kernels it compiled reach Taichi's offline cache."""
    from ..core.runtime import init, taichi_initialized

    if not taichi_initialized():
        init(arch, threads=threads)
        # Taichi writes its offline cache when its program is finalised. A Dask worker process ends
        # without that (measured: with an empty cache folder, run after run left only the client's
        # kernels there, and each worker compiled its own again, ~1.5 s per worker per run).
        atexit.register(_finalize_taichi)


def _finalize_taichi() -> None:
    import taichi as ti

    ti.reset()


def fuse_chunk(spec: DatasetSpec, indices, config, on_error: str = "raise", arch: str = "cpu",
               threads: int = 0):
    """(SparseCounts, FuseReport) of the scans `indices` fused into a fresh map on this worker."""
    from ..core.map import BKIMap
    from ..run.loop import FuseReport, fuse_scans

    ensure_taichi(arch, threads)
    bki_map = BKIMap(config)
    try:
        report = fuse_scans(bki_map, spec.open(), list(indices), FuseReport(), on_error)
        return SparseCounts.of_map(bki_map), report
    finally:
        bki_map.destroy()


def merge_partials(config, *partials, arch: str = "cpu", threads: int = 0):
    """One (SparseCounts, FuseReport) from several: counts added on a Taichi grid of `config`
    (a parallel scatter, then extraction; several times faster than numpy's sort-based sum of
    merge_counts), reports combined."""
    from ..core.map import BKIMap
    from ..run.loop import FuseReport

    ensure_taichi(arch, threads)
    bki_map = BKIMap(config)
    try:
        for counts, _ in partials:
            bki_map.add_counts(counts.keys, counts.counts)
        merged = SparseCounts.of_map(bki_map)
    finally:
        bki_map.destroy()
    merged.scans = sum(c.scans for c, _ in partials)
    merged.training_points = sum(c.training_points for c, _ in partials)
    return merged, functools.reduce(FuseReport.combine, [r for _, r in partials])


# --- spatial tiling ------------------------------------------------------------------
def tile_of_keys(keys, tile_voxels) -> np.ndarray:
    """Tile index of each voxel key (floor division per axis)."""
    return np.floor_divide(np.asarray(keys, np.int64), np.asarray(tile_voxels, np.int64))


def training_chunk(spec: DatasetSpec, indices, config, tile_voxels, on_error: str = "raise",
                   arch: str = "cpu", threads: int = 0):
    """Training points of the scans `indices`, bucketed by tile: ({tile: (points, labels)}, FuseReport).

    A point goes to every tile whose voxels lie within ℓ of it, so each tile gets all the mass it
    receives."""
    from ..core.map import BKIMap
    from ..run.loop import FuseReport, fuse_scans

    ensure_taichi(arch, threads)
    points, labels = [], []
    bki_map = BKIMap(config)

    def collect(scan):
        training = scan.training_set(bki_map, out_of_extent="drop")
        points.append(training.points)
        labels.append(training.labels)
        return training.stats

    try:
        report = fuse_scans(bki_map, spec.open(), list(indices), FuseReport(), on_error, use=collect)
    finally:
        bki_map.destroy()
    return bucket_by_tile(points, labels, config, tile_voxels), report


def bucket_by_tile(points, labels, config, tile_voxels) -> dict:
    """{tile: (points, labels)} with each point in every tile within reach (ℓ) of it."""
    dim = config.dim
    if not points:
        return {}
    points, labels = np.concatenate(points).astype(np.float32), np.concatenate(labels).astype(np.int32)
    reach = config.ell + config.resolution  # voxel centres within ℓ, with a voxel of slack
    tile_m = np.asarray(tile_voxels, np.float64) * config.resolution
    lo = np.floor((points - reach) / tile_m).astype(np.int64)
    hi = np.floor((points + reach) / tile_m).astype(np.int64)
    buckets = {}
    for offset in np.ndindex(*([2] * dim)):
        tiles = lo + np.array(offset)
        pick = np.all(tiles <= hi, axis=1)
        if not pick.any():
            continue
        chosen_points, chosen_labels = points[pick], labels[pick]
        for tile, rows in row_groups(tiles[pick]):
            part = (chosen_points[rows], chosen_labels[rows])
            if tile in buckets:
                part = (np.concatenate([buckets[tile][0], part[0]]), np.concatenate([buckets[tile][1], part[1]]))
            buckets[tile] = part
    return buckets


def tiles_of(chunk_result) -> list:
    """The tiles a training chunk's result touches."""
    return sorted(chunk_result[0])


def report_of(chunk_result):
    """The FuseReport of a training chunk's result."""
    return chunk_result[1]


def bucket_of(chunk_result, tile):
    """One tile's training points from a training chunk's result (empty arrays when none)."""
    buckets, _ = chunk_result
    return buckets.get(tuple(tile))


def fuse_tile(tile, config, tile_voxels, path: str, scans: int, *buckets, arch: str = "cpu",
              threads: int = 0) -> dict:
    """Fuse one tile's training points and write its voxels (only those inside the tile) to `path`;
    returns its manifest entry."""
    from ..core.map import BKIMap
    from ..io.mapfile import save_counts

    ensure_taichi(arch, threads)
    tile = np.asarray(tile, np.int64)
    tile_voxels = np.asarray(tile_voxels, np.int64)
    key_lo, key_hi = tile * tile_voxels, (tile + 1) * tile_voxels
    margin = 4 * (config.ell + config.resolution)
    extent = (tile_voxels * config.resolution + 2 * margin).tolist()
    center = ((key_lo + key_hi) / 2 * config.resolution).tolist()
    bki_map = BKIMap(config.replace(extent=extent, map_center=center))
    try:
        for bucket in buckets:
            if bucket is not None and len(bucket[0]):
                bki_map.insert_training(bucket[0], bucket[1])
        table = bki_map.extract()
    finally:
        bki_map.destroy()
    inside = np.all((table.keys >= key_lo) & (table.keys < key_hi), axis=1)
    save_counts(path, config, table.keys[inside], table.counts[inside], scans)
    return {"tile": tile.tolist(), "key_lo": key_lo.tolist(), "key_hi": key_hi.tolist(),
            "voxels": int(inside.sum())}
