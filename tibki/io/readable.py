"""ReadableMap: what the CLI's info, export, query and eval read from a map, whatever stores it.

BKIMap (one Taichi map) and TiledMap (map files per tile, loaded one at a time) both satisfy it;
code that only reads a map should take a ReadableMap.
"""
from typing import Protocol, runtime_checkable

from ..core.config import MapConfig
from ..core.voxels import Posterior, VoxelTable


@runtime_checkable
class ReadableMap(Protocol):
    """A map that can be read: its geometry, every observed voxel, point queries, and release."""

    config: MapConfig
    dim: int
    num_class: int
    resolution: float
    scans_inserted: int

    def extract(self) -> VoxelTable:
        """Every observed voxel: keys, counts and posterior."""

    def query(self, points) -> Posterior:
        """Posterior of the voxel holding each point."""

    def destroy(self) -> None:
        """Free what the map holds; it cannot be used afterwards."""
