"""Scale-out fusion on Dask (the optional `dask` extra): partial maps from chunks of scans,
merged exactly by a tree reduction of sparse pseudocounts, and spatially tiled maps.

    from dask.distributed import Client, LocalCluster
    client = Client(LocalCluster(n_workers=2, threads_per_worker=1))
    counts = fuse_on_dask(client, DatasetSpec("scans/"), range(1000), config)   # SparseCounts

Workers open the dataset themselves (it must be readable at the same path on every worker)
and initialise their own Taichi runtime.
"""
from .counts import SparseCounts, merge_counts
from .run import fuse_on_dask, fuse_tiled_on_dask
from .tasks import DatasetSpec
from .tiled import TiledMap

__all__ = ["SparseCounts", "merge_counts", "DatasetSpec", "fuse_on_dask", "fuse_tiled_on_dask", "TiledMap"]
