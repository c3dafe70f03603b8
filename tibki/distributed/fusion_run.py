"""A fusion run on Dask, with the face and the outputs of fusion.FusionRun."""
import time
from pathlib import Path

from ..run import loop, outputs
from ..core.errors import TibkiError
from ..run.fusion import RunHooks, RunPlan, finish, run_fields, save_map


def open_client(workers: int, scheduler: str = None):
    """(client, cluster or None): a LocalCluster of `workers` one-thread processes, or the cluster at
    `scheduler`; TibkiError when Dask is missing or the cluster cannot be reached."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise TibkiError("--workers / --scheduler need Dask: pip install 'tibki[dask]'") from None
    try:
        if scheduler:
            return Client(scheduler, timeout="20s"), None
        cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        return Client(cluster), cluster
    except OSError as exc:
        raise TibkiError(f"cannot reach the Dask cluster {scheduler or '(local)'}: {exc}") from None


# Scans per chunk of a tiled run: its tasks hold their chunk's training points, bucketed by tile, in memory.
TILED_CHUNK_SIZE = 25


def worker_threads(client) -> int:
    """Task slots of the cluster now: its workers' threads (at least 1)."""
    return max(sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()), 1)


def chunk_size_for(scans: int, slots: int) -> int:
    """Scans per chunk when none is given: one chunk per task slot.

    Every chunk fuses into a fresh map and ships its partial map to be merged, so each costs about the
    voxels its scans observe, and scans that revisit a place put it into every chunk. Measured on 2
    cores with 2 workers (benchmarks/bench_dask.py, README's Benchmarks): 24 scans of a yard loop took
    6.4 s in chunks of 12, 6.9 s in chunks of 6 and 10.1 s in chunks of 3; the Intel log 4.9–5.7 s
    in chunks of 455 and 5.7 s in chunks of 25. Smaller chunks only spread the loss of a worker
    thinner and the progress finer."""
    return max(-(-scans // max(slots, 1)), 1)


class DaskFusionRun:
    """A plan fused on Dask: a local cluster of `workers` processes or the one at `scheduler`, chunks of
    `chunk_size` scans (0: one chunk per worker thread, see chunk_size_for; TILED_CHUNK_SIZE for a tiled
    map), one map.npz or, with tile_size (metres), a tiled map (manifest.json + tiles/).
    Checkpoints have no place here: Dask recomputes a lost chunk from its inputs."""

    def __init__(self, plan: RunPlan, workers: int = 0, scheduler: str = None, chunk_size: int = 0,
                 tile_size: float = None, threads: int = 0, hooks: RunHooks = None):
        if tile_size is not None and tile_size <= 2 * plan.config.ell:
            raise TibkiError(f"--tile-size must exceed 2·ell = {2 * plan.config.ell} m, got {tile_size}")
        if chunk_size < 0:
            raise TibkiError(f"--chunk-size must be ≥ 1 (or 0: one chunk per worker thread), got {chunk_size}")
        if plan.odometry is not None:
            raise TibkiError("--odometry places the scans in one process and Dask workers read the dataset "
                             "themselves: fuse without --workers/--scheduler, or place the scans once (OUTDIR/poses.txt) "
                             "and give them to a scan folder with --poses")
        if plan.config.temporal:
            raise TibkiError("a map with a temporal model (spatiotemporal, forget_half_life or max_mass) cannot be "
                             "fused on Dask: its scans act in time order, so chunks fused apart do not add up; "
                             "fuse it without --workers/--scheduler")
        self.plan, self.workers, self.scheduler = plan, workers, scheduler
        self.chunk_size, self.tile_size, self.threads = chunk_size, tile_size, threads
        self.hooks = hooks or RunHooks()

    def run(self) -> dict:
        """Fuse on the cluster, write OUTDIR and return the summary."""
        from ..core.map import BKIMap
        from ..core.runtime import start_backend
        from . import DatasetSpec, TiledMap, fuse_tiled_on_dask

        plan, hooks = self.plan, self.hooks
        outputs.prepare_outdir(plan.outdir)
        spec = DatasetSpec(str(Path(plan.dataset).resolve()), plan.fmt,
                           {k: str(v) if isinstance(v, Path) else v for k, v in plan.reader_options.items()})
        client, cluster = open_client(self.workers, self.scheduler)
        where = self.scheduler or f"a local cluster of {max(self.workers, 1)} worker processes"
        chunk_size = self.chunk_size or (TILED_CHUNK_SIZE if self.tile_size else
                                         chunk_size_for(len(plan.indices), worker_threads(client)))
        hooks.echo(f"fusing {len(plan.indices)} scans in chunks of {chunk_size} on {where}")
        start = time.perf_counter()
        try:
            if self.tile_size:
                manifest = fuse_tiled_on_dask(client, spec, plan.indices, plan.config, plan.outdir, self.tile_size,
                                              chunk_size, plan.on_error, threads_per_task=self.threads or 1)
                report = loop.FuseReport.from_dict(manifest["report"])
            else:
                counts, report = self._fuse(client, spec, chunk_size)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        seconds_cluster = time.perf_counter() - start
        finish(plan, report, hooks, "" if self.tile_size else "no map written")
        start_backend("cpu", self.threads)
        if self.tile_size:
            result_map = TiledMap(plan.outdir)
        else:
            result_map = BKIMap.from_counts(plan.config, counts.keys, counts.counts, counts.scans,
                                            training_inserted=counts.training_points)
            save_map(result_map, plan.outdir / "map.npz", hooks)
        dask_options = {"workers": self.workers, "scheduler": self.scheduler, "chunk_size": chunk_size,
                        "tile_size": self.tile_size}
        try:
            summary = outputs.write_run_outputs(plan.outdir, result_map, plan.config, report, plan.exports,
                                                 plan.outdir / ("manifest.json" if self.tile_size else "map.npz"),
                                                 plan.started, **run_fields(plan), arch="cpu",
                                                 seconds_cluster=seconds_cluster, dask=dask_options)
        finally:
            result_map.destroy()
        hooks.echo(f"{report.scans_fused} scans, {report.points_in} points → {summary['voxels']} voxels "
                   f"{summary['voxels_by_state']} in {seconds_cluster:.2f} s on Dask; wrote {plan.outdir}/")
        return summary

    def _fuse(self, client, spec, chunk_size: int):
        from . import fuse_on_dask

        plan = self.plan
        if self.hooks.progress is None:
            return fuse_on_dask(client, spec, plan.indices, plan.config, chunk_size, plan.on_error,
                                self.threads or 1)
        with self.hooks.progress(len(plan.indices), 0) as advance:
            return fuse_on_dask(client, spec, plan.indices, plan.config, chunk_size, plan.on_error,
                                self.threads or 1, progress=lambda n: [advance(None, None, None) for _ in range(n)])
