"""The top-down panel of a 3-D map's PNG: for each column of voxels, how high its highest occupied voxel
stands above the ground around it, over the area the map observed (cropped to its occupied voxels).

Outdoors, the height of the highest voxel above the map's origin is mostly the height of the road,
which slopes and tilts with the sensor: structures show as specks of a similar colour. Above the
ground, a kerb is 0.15 m, a car 1.5 m and a wall its height. The ground of a column is the
GROUND_PERCENTILE-th percentile of the lowest occupied voxels of the columns in its GROUND_TILE_M tile
(the road, the floor), so that a column seen only at its top still stands on the ground around it.
"""
from dataclasses import dataclass

import numpy as np

from ..kernels.states import OCCUPIED

GROUND_TILE_M = 4.0
GROUND_PERCENTILE = 10  # (an integer: it indexes the sorted bottoms)
MARGIN_M = 2.0  # around the occupied voxels' bounding box


@dataclass
class HeightMap:
    """heights: (rows, cols) metres above the ground, NaN where a column holds no occupied voxel; observed:
    (rows, cols) whether the column holds any observed voxel; extent: [x0, x1, y0, y1] in metres; lo: the
    (x, y) key of the first column; rows follow y, columns x."""

    heights: np.ndarray
    observed: np.ndarray
    extent: list
    lo: np.ndarray


def _tile_ground(tiles: np.ndarray, bottoms: np.ndarray) -> np.ndarray:
    """The GROUND_PERCENTILE-th percentile of the bottoms in each tile, for each entry (tiles: packed ids)."""
    order = np.lexsort((bottoms, tiles))
    tiles_sorted, bottoms_sorted = tiles[order], bottoms[order]
    starts = np.flatnonzero(np.r_[True, tiles_sorted[1:] != tiles_sorted[:-1]])
    sizes = np.diff(np.r_[starts, len(tiles_sorted)])
    picked = bottoms_sorted[starts + (sizes - 1) * GROUND_PERCENTILE // 100]
    ground = np.empty(len(tiles), bottoms.dtype)
    ground[order] = np.repeat(picked, sizes)
    return ground


def height_map(keys: np.ndarray, state: np.ndarray, resolution: float) -> HeightMap:
    """The height map of a 3-D map's observed voxels (integer keys (M, 3), their states)."""
    keys = np.asarray(keys, np.int64)
    occupied = keys[np.asarray(state) == OCCUPIED]
    basis = occupied if len(occupied) else keys
    margin = int(np.ceil(MARGIN_M / resolution))
    if len(basis):
        lo, hi = basis[:, :2].min(axis=0) - margin, basis[:, :2].max(axis=0) + margin + 1
    else:
        lo, hi = np.zeros(2, np.int64), np.ones(2, np.int64)
    shape = (int(hi[1] - lo[1]), int(hi[0] - lo[0]))
    observed = np.zeros(shape, bool)
    inside = np.all((keys[:, :2] >= lo) & (keys[:, :2] < hi), axis=1)
    observed[keys[inside, 1] - lo[1], keys[inside, 0] - lo[0]] = True
    heights = np.full(shape, np.nan)
    if len(occupied):
        column = (occupied[:, 1] - lo[1]) * shape[1] + (occupied[:, 0] - lo[0])
        top = np.full(shape[0] * shape[1], np.iinfo(np.int64).min)
        bottom = np.full(shape[0] * shape[1], np.iinfo(np.int64).max)
        np.maximum.at(top, column, occupied[:, 2])
        np.minimum.at(bottom, column, occupied[:, 2])
        columns = np.flatnonzero(top > np.iinfo(np.int64).min)
        rows, cols = np.divmod(columns, shape[1])
        tile = max(1, int(round(GROUND_TILE_M / resolution)))
        tiles = (rows // tile) * (shape[1] // tile + 1) + cols // tile
        ground = _tile_ground(tiles, bottom[columns])
        heights.reshape(-1)[columns] = (top[columns] - ground) * resolution
    extent = [lo[0] * resolution, hi[0] * resolution, lo[1] * resolution, hi[1] * resolution]
    return HeightMap(heights, observed, extent, lo)
