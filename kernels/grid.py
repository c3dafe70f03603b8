"""Sparse Taichi grids that a map owns: pointer → pointer → dense, built with a FieldsBuilder.

A count grid is one scalar field indexed (voxel axes…, channel). Its index is the
voxel key minus `key_lo`, so the field is never indexed with negative numbers.
Two pointer levels keep the top-level pointer array small: a single pointer level
over a 1 km × 1 km × 64 m extent at 0.1 m costs 2 GB of RSS on finalize alone.
"""
import contextlib
import warnings
from dataclasses import dataclass

import numpy as np
import taichi as ti

# Leaf blocks (voxels per axis) and super blocks (leaf blocks per axis) by dimension.
LEAF_BLOCK = {2: 16, 3: 8}
SUPER_BLOCK = {2: 16, 3: 16}


@contextlib.contextmanager
def quiet_taichi_log():
    """Raise Taichi's log level to errors for a moment, then restore the host's level."""
    levels = ("trace", "debug", "info", "warn", "error", "critical")
    current = next((lv for lv in levels if ti._logging.is_logging_effective(lv)), "critical")
    ti._logging.set_logging_level("error")
    try:
        yield
    finally:
        ti._logging.set_logging_level(current)


@dataclass
class SparseGrid:
    """A scalar sparse field over a voxel extent, and the SNode tree that owns it."""

    field: ti.Field
    tree: object
    top: object  # the top pointer SNode
    blocks: object  # the SNode whose cells are the dense leaf blocks
    dim: int
    channels: int
    leaf: int
    key_lo: np.ndarray  # (dim,) int32, key of field index 0
    shape: tuple  # voxels per axis

    def clear(self) -> None:
        """Deactivate every block; values read as 0 afterwards."""
        with quiet_taichi_log():
            # Taichi's deactivate casts its own block indices and logs a warning when compiling.
            deactivate_blocks(self.blocks, self.top)

    def destroy(self) -> None:
        """Free the SNode tree (its memory is reused by later trees of this program)."""
        if self.tree is not None:
            self.tree.destroy()
            self.tree = None


def grid_shape(dim: int, extent_voxels) -> tuple:
    """Voxels per axis, rounded up to whole super blocks."""
    span = LEAF_BLOCK[dim] * SUPER_BLOCK[dim]
    return tuple(int(-(-int(n) // span) * span) for n in extent_voxels)


def build_sparse_grid(dim: int, extent_voxels, key_lo, channels: int, dtype) -> SparseGrid:
    """Build a sparse scalar field of `channels` values per voxel; no voxel is active yet.

    Args:
        dim: 2 or 3 spatial axes.
        extent_voxels: voxels per axis the grid must cover (rounded up to super blocks).
        key_lo: voxel key of the grid's first voxel on each axis.
        channels: values per voxel (the last field axis); 0 means no channel axis.
        dtype: Taichi dtype of the values.
    """
    shape = grid_shape(dim, extent_voxels)
    leaf, sup = LEAF_BLOCK[dim], SUPER_BLOCK[dim]
    axes = ti.axes(*range(dim + (1 if channels else 0)))
    chan = (1,) if channels else ()
    top_shape = tuple(n // (leaf * sup) for n in shape) + chan
    builder = ti.FieldsBuilder()
    field = ti.field(dtype)
    top = builder.pointer(axes, top_shape)
    blocks = top.pointer(axes, (sup,) * dim + chan)
    with warnings.catch_warnings():
        # Taichi suggests power-of-two channel counts; K classes are what they are.
        warnings.filterwarnings("ignore", message="Shape .* is detected on non-first division")
        blocks.dense(axes, (leaf,) * dim + ((channels,) if channels else ())).place(field)
    tree = builder.finalize()
    return SparseGrid(field=field, tree=tree, top=top, blocks=blocks, dim=dim, channels=channels,
                      leaf=leaf, key_lo=np.asarray(key_lo, dtype=np.int32), shape=shape)


@ti.kernel
def deactivate_blocks(blocks: ti.template(), top: ti.template()):
    """Deactivate every leaf block, then every super block (their memory is recycled, zeroed)."""
    for I in ti.grouped(blocks):
        ti.deactivate(blocks, I)
    for I in ti.grouped(top):
        ti.deactivate(top, I)
