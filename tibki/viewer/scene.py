"""What the viewer draws, as plain arrays: voxel layers (occupied, free, unknown) with their colours, at
a level of detail that keeps the number drawn within a budget, and the sensor trajectory.

Nothing here needs a window or Polyscope (tibki/viewer/polyscope_view.py draws it), so it is tested
on its own.
"""
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import TibkiError
from ..evaluation.compare import union_of
from ..io.exports import COLOR_BY, voxel_colors
from ..kernels.keys import pack_keys
from ..kernels.states import STATE_NAMES

DEFAULT_MAX_VOXELS = 2_000_000  # drawn per layer; more are merged into coarser voxels (level_of_detail)
STATE_COLORS = {"free": (0.55, 0.75, 0.95), "unknown": (0.75, 0.75, 0.75)}  # one colour each; occupied by color_by


@dataclass
class VoxelLayer:
    """Voxels of one state: centres (N, 3) float32, colours (N, 3) in [0, 1], the edge (m) they are drawn
    with, whether shown at the start, and the level of detail (0: the map's voxels, L: 2^L of them merged)."""

    name: str
    centers: np.ndarray
    colors: np.ndarray
    size: float
    enabled: bool
    level: int = 0


def level_of_detail(keys: np.ndarray, max_voxels: int):
    """(level, index of one representative voxel per coarse cell): the smallest L ≥ 0 at which the keys,
    grouped into cells of 2^L voxels per axis, make at most max_voxels cells; each cell shown by its
    highest voxel (what a view from above sees)."""
    keys = np.asarray(keys, np.int64)
    if len(keys) <= max_voxels:  # a map's keys are distinct: each voxel its own cell
        return 0, np.arange(len(keys))
    level = 1
    while level < 20 and _distinct(_cells(keys, level)) > max_voxels:  # np.sort: fast where argsort is not
        level += 1
    by_height = np.argsort(-keys[:, 2], kind="stable")  # highest first; the stable sort below keeps that order
    packed = _cells(keys[by_height], level)
    order = np.argsort(packed, kind="stable")  # by cell, within a cell the highest voxel first
    run_starts = np.r_[True, packed[order][1:] != packed[order][:-1]]
    return level, np.sort(by_height[order[run_starts]])


def _cells(keys: np.ndarray, level: int) -> np.ndarray:
    """Packed int64 keys of the cells of 2^level voxels that the voxel keys fall into (arithmetic shifts:
    floor for negative keys too)."""
    return pack_keys(keys >> level)


def _distinct(values: np.ndarray) -> int:
    return len(union_of([values]))  # (sort-based: numpy's unique of int64 hashes and is far slower)


def map_layers(table, color_by: str = "class", show=("occupied",), max_voxels: int = DEFAULT_MAX_VOXELS) -> list:
    """The layers of a 3-D map's VoxelTable: occupied voxels coloured by color_by (COLOR_BY), free and
    unknown ones in one colour each; the states in `show` are enabled at the start, the others can be
    switched on in the viewer."""
    if color_by not in COLOR_BY:
        raise TibkiError(f"--color-by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
    unknown = [s for s in show if s not in STATE_NAMES]
    if unknown:
        raise TibkiError(f"--show takes {', '.join(STATE_NAMES)}; got {', '.join(unknown)}")
    if table.keys.shape[1] != 3:
        raise TibkiError(f"the viewer draws 3-D maps; this map is {table.keys.shape[1]}-D (export it --to png)")
    layers = []
    for state, name in enumerate(STATE_NAMES):
        picked = table.select(table.state == state)
        if len(picked) == 0:
            continue
        level, representatives = level_of_detail(picked.keys, max_voxels)
        shown = picked.select(representatives)
        if name == "occupied":
            colors = voxel_colors(shown, color_by)
        else:
            colors = np.tile(STATE_COLORS[name], (len(shown), 1))
        size = table.resolution * (1 << level)
        centers = ((shown.keys >> level) + 0.5) * size
        layers.append(VoxelLayer(name, centers.astype(np.float32), colors.astype(np.float32), size,
                                 name in show, level))
    return layers


def trajectory_near(map_file, poses: Optional[Path] = None) -> Optional[np.ndarray]:
    """(N, 3) sensor positions: from `poses` (KITTI or TUM rows), else from the poses.txt that a run with
    --odometry wrote beside the map, else None."""
    from ..readers.poses import read_poses

    path = Path(poses) if poses is not None else Path(map_file).with_name("poses.txt")
    if not path.is_file():
        if poses is not None:
            raise TibkiError(f"poses file '{path}' does not exist")
        return None
    return read_poses(path)[0][:, :3, 3]
