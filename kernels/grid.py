"""Sparse Taichi grids for maps: a top pointer, small pointer levels, dense leaf blocks.

A grid is a scalar field indexed (voxel axes…, channel), built with a FieldsBuilder.
Several pointer levels keep the top-level pointer array small: one pointer level over
a 1 km × 1 km × 64 m extent at 0.1 m costs 2 GB of RSS on finalize alone.

Taichi 1.7.x corrupts the heap once a process has built some 16-30 sparse trees (measured
here; cf. taichi #8750), and never returns pointer memory to the OS (taichi #5777). So the
grids of one rank, class count and dtype share an arena: one tree with SLOTS_PER_ARENA
slots stacked along axis 0. A grid is a slot; destroying a map clears its slot for the next.
"""
import contextlib
import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .posterior import channel_index

# Node sizes matter too (measured): with 16-40 KB pointer or leaf nodes a process crashed after
# 8-30 trees; with 64-byte pointer nodes and leaf blocks within 8 KB, 60 maps alive at once and
# 100 made and destroyed in turn ran clean.
# Branching of the pointer levels above the leaf blocks, by dimension (64-byte pointer nodes).
POINTER_BRANCHING = {2: (2, 2, 2, 2), 3: (2, 2, 2, 2)}
# Largest leaf block (voxels per axis) by dimension; smaller ones keep a block within 8 KB for many classes.
MAX_LEAF_BLOCK = {2: 16, 3: 8}
LEAF_BLOCK_BYTES = 8192


def leaf_block(dim: int, channels: int, itemsize: int = 4) -> int:
    """Voxels per axis of a leaf block: the largest power of two ≤ MAX_LEAF_BLOCK within 8 KB."""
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


class Arena:
    """One SNode tree holding `slots` grids of equal shape, stacked along axis 0.

    Every map of the same rank and class count shares an arena, so a process builds a
    few trees however many maps it makes: Taichi 1.7.x crashes after some 16-30 trees.
    """

    def __init__(self, dim: int, slot_shape: tuple, channels: int, dtype, slots: int, layout: str = "sparse"):
        self.dim, self.channels, self.dtype, self.slots, self.layout = dim, channels, dtype, slots, layout
        self.leaf = leaf_block(dim, channels)
        branching = POINTER_BRANCHING[dim] if layout == "sparse" else ()
        self.span = self.leaf * int(np.prod(branching))
        self.slot_shape = tuple(int(n) for n in slot_shape)
        shape = (self.slot_shape[0] * slots,) + self.slot_shape[1:]
        axes = ti.axes(*range(dim + (1 if channels else 0)))
        chan = (1,) if channels else ()
        builder = ti.FieldsBuilder()
        self.field = ti.field(dtype)
        # dense: backends without pointer SNodes (Vulkan, Metal, OpenGL) get a dense window of blocks
        top = builder.pointer if layout == "sparse" else builder.dense
        levels = [top(axes, tuple(n // self.span for n in shape) + chan)]
        for b in branching:
            levels.append(levels[-1].pointer(axes, (b,) * dim + chan))
        with quiet_taichi_log():
            # Taichi suggests power-of-two channel counts; K classes are what they are.
            levels[-1].dense(axes, (self.leaf,) * dim + ((channels,) if channels else ())).place(self.field)
        self.levels = tuple(levels)
        # voxels per cell of each pointer level along an axis, top first
        self.level_spans = tuple(self.leaf * int(np.prod(branching[j:])) for j in range(len(branching) + 1))
        self.tree = builder.finalize()
        self.free_slots = list(range(slots - 1, -1, -1))
        global _trees_built, _dense_trees_built
        if layout == "sparse":
            _trees_built += 1
        else:  # the heap corruption that caps trees was measured with pointer trees only
            _dense_trees_built += 1

    def fits(self, dim: int, channels: int, dtype, shape: tuple, layout: str = "sparse") -> bool:
        """Whether a free slot of this arena can hold a grid of this kind and shape."""
        kind = (self.dim, self.channels, self.dtype, self.leaf, self.layout)
        return (bool(self.free_slots) and kind == (dim, channels, dtype, leaf_block(dim, channels), layout)
                and all(have >= need for have, need in zip(self.slot_shape, shape))
                and (layout == "sparse" or tuple(shape) == self.slot_shape))  # a dense window is exactly its size

    def destroy(self) -> None:
        """Destroy the tree; every grid of this arena becomes invalid."""
        if self.tree is not None:
            self.tree.destroy()
            self.tree = None


@dataclass
class SparseGrid:
    """A scalar sparse field over a voxel extent: one slot of an arena.

    key_lo is the voxel key of the grid's first voxel; kernels index the shared field
    with key − field_key_lo, which lands in this slot's range [index_lo, index_hi) on axis 0.
    """

    arena: Arena
    slot: int
    key_lo: np.ndarray  # (dim,) int32
    voxels: tuple  # voxels per axis the grid covers (≤ the slot's shape)

    @property
    def field(self):
        """The arena's scalar field (shared by the grids of the arena)."""
        return self.arena.field

    @property
    def levels(self) -> tuple:
        """The pointer SNodes, top first; the cells of the last are the leaf blocks."""
        return self.arena.levels

    @property
    def blocks(self):
        """The pointer SNode whose cells are the dense leaf blocks."""
        return self.arena.levels[-1]

    @property
    def dim(self) -> int:
        """Spatial axes, 2 or 3."""
        return self.arena.dim

    @property
    def channels(self) -> int:
        """Values per voxel (0: no channel axis)."""
        return self.arena.channels

    @property
    def leaf(self) -> int:
        """Voxels per axis of a leaf block."""
        return self.arena.leaf

    @property
    def shape(self) -> tuple:
        """Voxels per axis of this grid."""
        return self.voxels

    @property
    def index_lo(self) -> int:
        """First axis-0 field index of this grid's slot."""
        return self.slot * self.arena.slot_shape[0]

    @property
    def index_hi(self) -> int:
        """One past the last axis-0 field index of this grid's slot."""
        return self.index_lo + self.arena.slot_shape[0]

    @property
    def field_key_lo(self) -> np.ndarray:
        """Key at field index 0: kernels index the field with key − field_key_lo."""
        shifted = self.key_lo.astype(np.int64).copy()
        shifted[0] -= self.index_lo
        return shifted.astype(np.int32)

    @property
    def index_bounds(self) -> tuple:
        """(lo, hi) int32 arrays of this slot's field indices per axis, hi exclusive."""
        lo = np.zeros(self.dim, np.int32)
        lo[0] = self.index_lo
        return lo, lo + np.asarray(self.shape, np.int32)

    def clear(self) -> None:
        """Deactivate this grid's blocks, deepest pointer level first; values read as 0 afterwards.
        A dense grid (its arena's only slot) is zeroed instead."""
        if self.arena.layout == "dense":
            # block by block: one launch over all voxels (field.fill) exceeds Vulkan dispatch limits
            zero_blocks(self.arena.field, tuple(n // self.leaf for n in self.arena.slot_shape), self.leaf,
                        self.arena.channels)
            return
        with quiet_taichi_log():
            # Taichi's deactivate casts its own block indices and logs a warning when compiling.
            deactivate_levels(tuple(reversed(self.arena.levels)), tuple(reversed(self.arena.level_spans)),
                              self.index_lo, self.index_hi)


def grid_shape(dim: int, extent_voxels, leaf: int, layout: str = "sparse") -> tuple:
    """Voxels per axis, rounded up to whole top-level cells (whole leaf blocks when dense)."""
    span = leaf * int(np.prod(POINTER_BRANCHING[dim])) if layout == "sparse" else leaf
    return tuple(int(-(-int(n) // span) * span) for n in extent_voxels)


@ti.kernel
def zero_blocks(field: ti.template(), block_counts: ti.template(), leaf: ti.template(), channels: ti.template()):
    """Set every value of a dense-layout grid to zero, one leaf block per thread."""
    dim = ti.static(len(block_counts))
    for B in ti.grouped(ti.ndrange(*block_counts)):
        for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
            I = B * leaf + v
            if ti.static(channels == 0):
                field[I] = 0
            else:
                for c in range(channels):
                    field[channel_index(I, c)] = 0


@ti.kernel
def deactivate_levels(levels: ti.template(), spans: ti.template(), lo: ti.i32, hi: ti.i32):
    """Deactivate the cells of each pointer SNode in turn whose axis-0 voxel index is in [lo, hi)."""
    for j in ti.static(range(len(levels))):
        for I in ti.grouped(levels[j]):
            start = I[0] * spans[j]
            if lo <= start and start < hi:
                ti.deactivate(levels[j], I)


# --- the pool of arenas --------------------------------------------------------------------
SLOTS_PER_ARENA = 8
# Smallest side of a rounded-up (scratch) grid: a 204 m cube at 0.1 m in 3-D, 1.6 km in 2-D.
MIN_ROUNDED_SIDE = {2: 16384, 3: 2048}
_arenas = []
_trees_built = 0
_dense_trees_built = 0


def max_trees() -> int:
    """Most sparse trees a process may build (TIBKI_MAX_TREES, default 12; crashes seen from ~16)."""
    return int(os.environ.get("TIBKI_MAX_TREES", "12"))


def dense_budget_bytes() -> int:
    """Largest dense window a map may allocate (TIBKI_DENSE_BYTES, default 2 GiB)."""
    return int(float(os.environ.get("TIBKI_DENSE_BYTES", str(2 * 1024 ** 3))))


def acquire_grid(dim: int, extent_voxels, key_lo, channels: int, dtype, round_up: bool = False,
                 at_least=None, layout: str = "sparse") -> SparseGrid:
    """An empty grid covering extent_voxels voxels from key_lo: a free slot of a fitting arena.

    round_up builds arenas of power-of-two cubes, so that later, larger requests still fit;
    at_least (voxels per axis) is the smallest slot shape of a newly built arena. layout
    "dense" builds a dense window (one slot per arena) for backends without pointer SNodes.
    Raises RuntimeError instead of building more trees than max_trees(), and ValueError when a
    dense window would exceed dense_budget_bytes().
    """
    needed = voxels = grid_shape(dim, extent_voxels, leaf_block(dim, channels), layout)
    if layout == "dense":
        size = float(np.prod(needed, dtype=np.float64)) * max(channels, 1) * 4
        if size > dense_budget_bytes():
            raise ValueError(f"a dense grid of {list(needed)} voxels × {max(channels, 1)} values needs "
                             f"{size / 2 ** 30:.1f} GiB, over TIBKI_DENSE_BYTES = {dense_budget_bytes() / 2 ** 30:.1f} "
                             f"GiB: give the map a smaller extent (MapConfig.extent)")
        round_up, at_least = False, None
    fitting = [a for a in _arenas if a.tree is not None and a.fits(dim, channels, dtype, needed, layout)]
    if fitting:
        arena = min(fitting, key=lambda a: float(np.prod(a.slot_shape, dtype=np.float64)))
    else:
        if layout == "sparse" and _trees_built >= max_trees():
            raise RuntimeError(
                f"tibki has built {_trees_built} sparse Taichi trees in this process, its limit "
                f"(TIBKI_MAX_TREES={max_trees()}): Taichi 1.7.x crashes once a process has built some "
                f"16-30 field trees (cf. taichi #8750). Each tree holds {SLOTS_PER_ARENA} maps of one rank "
                f"and class count; destroy maps you no longer need, or use fewer kinds of map at once.")
        if round_up:  # one power-of-two cube, large from the start, so that later requests fit
            side = 1 << int(np.ceil(np.log2(max(max(needed), MIN_ROUNDED_SIDE[dim]))))
            needed = (side,) * dim
        if at_least is not None:  # build for the common size, so that later maps of it fit too
            needed = grid_shape(dim, np.maximum(needed, at_least), leaf_block(dim, channels))
        arena = Arena(dim, needed, channels, dtype, SLOTS_PER_ARENA if layout == "sparse" else 1, layout)
        _arenas.append(arena)
    return SparseGrid(arena=arena, slot=arena.free_slots.pop(), key_lo=np.asarray(key_lo, dtype=np.int32),
                      voxels=voxels)


def release_grid(grid: SparseGrid, cleared: bool = False) -> None:
    """Clear a grid (unless the caller just did) and give its slot back to the arena."""
    if not cleared:
        grid.clear()
    grid.arena.free_slots.append(grid.slot)


def trees_built() -> int:
    """Number of sparse (pointer) trees this process has built."""
    return _trees_built


def dense_trees_built() -> int:
    """Number of dense-layout trees this process has built (not capped by max_trees)."""
    return _dense_trees_built


def free_unused_arenas() -> None:
    """Destroy arenas with no grid in use (Taichi reuses their memory, never returns it)."""
    for arena in list(_arenas):
        if len(arena.free_slots) == arena.slots:
            arena.destroy()
            _arenas.remove(arena)
