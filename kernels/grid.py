"""Sparse Taichi grids that maps own: a top pointer, small pointer levels, dense leaf blocks.

A grid is one scalar field indexed (voxel axes…, channel), built with a FieldsBuilder.
Its index is the voxel key minus `key_lo`, so the field is never indexed with negative
numbers. Several pointer levels keep the top-level pointer array small: one pointer
level over a 1 km × 1 km × 64 m extent at 0.1 m costs 2 GB of RSS on finalize alone.

Taichi 1.7.4 corrupts the heap once a process has created a few dozen sparse trees
whose pointer or leaf nodes are large (measured: 8-30 trees with 4-40 KB nodes; 40+
with the 64-byte pointer nodes and ≤ 4 KB leaves used here), and pointer memory is
never returned to the OS (taichi #5777). So released grids go to a pool and a later
grid of the same geometry reuses the tree instead of building a new one.
"""
import contextlib
import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

# Branching of the pointer levels above the leaf blocks, by dimension (64-byte pointer nodes).
POINTER_BRANCHING = {2: (2, 2, 2, 2), 3: (2, 2, 2)}
# Largest leaf block (voxels per axis) by dimension; smaller ones keep a block ≤ 4 KB for many classes.
MAX_LEAF_BLOCK = {2: 16, 3: 8}
LEAF_BLOCK_BYTES = 4096


def leaf_block(dim: int, channels: int, itemsize: int = 4) -> int:
    """Voxels per axis of a leaf block: the largest power of two ≤ MAX_LEAF_BLOCK within 4 KB."""
    leaf = MAX_LEAF_BLOCK[dim]
    while leaf > 2 and leaf ** dim * max(channels, 1) * itemsize > LEAF_BLOCK_BYTES:
        leaf //= 2
    return leaf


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
    levels: tuple  # the pointer SNodes, top first; the cells of the last are the leaf blocks
    dim: int
    channels: int
    leaf: int
    key_lo: np.ndarray  # (dim,) int32, key of field index 0
    shape: tuple  # voxels per axis

    @property
    def blocks(self):
        """The pointer SNode whose cells are the dense leaf blocks."""
        return self.levels[-1]

    def clear(self) -> None:
        """Deactivate every block, deepest pointer level first; values read as 0 afterwards."""
        with quiet_taichi_log():
            # Taichi's deactivate casts its own block indices and logs a warning when compiling.
            deactivate_levels(tuple(reversed(self.levels)))

    def destroy(self) -> None:
        """Destroy the SNode tree now (prefer release_grid, which lets a later grid reuse it)."""
        if self.tree is not None:
            self.tree.destroy()
            self.tree = None


def grid_shape(dim: int, extent_voxels, leaf: int) -> tuple:
    """Voxels per axis, rounded up to whole top-level cells."""
    span = leaf * int(np.prod(POINTER_BRANCHING[dim]))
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
    leaf, branching = leaf_block(dim, channels), POINTER_BRANCHING[dim]
    shape = grid_shape(dim, extent_voxels, leaf)
    axes = ti.axes(*range(dim + (1 if channels else 0)))
    chan = (1,) if channels else ()
    span = leaf * int(np.prod(branching))
    top_shape = tuple(n // span for n in shape) + chan
    builder = ti.FieldsBuilder()
    field = ti.field(dtype)
    levels = [builder.pointer(axes, top_shape)]
    for b in branching:
        levels.append(levels[-1].pointer(axes, (b,) * dim + chan))
    with quiet_taichi_log():
        # Taichi suggests power-of-two channel counts; K classes are what they are.
        levels[-1].dense(axes, (leaf,) * dim + ((channels,) if channels else ())).place(field)
    tree = builder.finalize()
    global _trees_built
    _trees_built += 1
    return SparseGrid(field=field, tree=tree, levels=tuple(levels), dim=dim, channels=channels,
                      leaf=leaf, key_lo=np.asarray(key_lo, dtype=np.int32), shape=shape)


@ti.kernel
def deactivate_levels(levels: ti.template()):
    """Deactivate every cell of each pointer SNode in turn (their nodes are recycled, zeroed)."""
    for level in ti.static(levels):
        for I in ti.grouped(level):
            ti.deactivate(level, I)


# --- the pool of released grids ----------------------------------------------------------
_pool = []
_trees_built = 0


def max_trees() -> int:
    """Most sparse trees a process may build (TIBKI_MAX_TREES, default 12; crashes seen from ~16)."""
    return int(os.environ.get("TIBKI_MAX_TREES", "12"))


def acquire_grid(dim: int, extent_voxels, key_lo, channels: int, dtype, round_up: bool = False) -> SparseGrid:
    """A cleared grid covering extent_voxels from the pool, or a newly built one.

    A pooled grid of the same rank, channels and dtype whose shape covers the extent is
    reused whatever its key_lo (the offset is the caller's, not the tree's). round_up
    builds power-of-two shapes so that later, larger requests still fit.
    Raises RuntimeError instead of building more trees than max_trees().
    """
    leaf = leaf_block(dim, channels)
    needed = grid_shape(dim, extent_voxels, leaf)
    fitting = [g for g in _pool if (g.dim, g.channels, g.field.dtype) == (dim, channels, dtype)
               and all(have >= need for have, need in zip(g.shape, needed))]
    if fitting:
        grid = min(fitting, key=lambda g: int(np.prod(g.shape, dtype=np.float64)))
        _pool.remove(grid)
    else:
        if _trees_built >= max_trees():
            raise RuntimeError(
                f"tibki has built {_trees_built} sparse Taichi trees in this process, its limit "
                f"(TIBKI_MAX_TREES={max_trees()}): Taichi 1.7.x crashes once a process has built about "
                f"20 field trees (taichi #8750). Destroy maps you no longer need (a destroyed map's tree "
                f"is reused by the next map of the same rank and classes), or keep fewer alive at once.")
        if round_up:  # one power-of-two cube, so that a few sizes serve every later request
            side = 1 << int(np.ceil(np.log2(max(max(needed), 64))))
            needed = (side,) * dim
        grid = build_sparse_grid(dim, needed, key_lo, channels, dtype)
    grid.key_lo = np.asarray(key_lo, dtype=np.int32)
    return grid


def release_grid(grid: SparseGrid) -> None:
    """Clear a grid and keep its tree for reuse by a later grid."""
    grid.clear()
    _pool.append(grid)


def trees_built() -> int:
    """Number of sparse trees this process has built (the pool reuses them)."""
    return _trees_built


def free_pool() -> None:
    """Destroy every pooled tree (Taichi reuses the memory for later trees, never returns it)."""
    for grid in _pool:
        grid.destroy()
    _pool.clear()
