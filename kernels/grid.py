"""Sparse Taichi grids for maps: a top pointer, small pointer levels, dense leaf blocks.

A grid is a scalar field indexed (voxel axes…, channel), built with a FieldsBuilder.
Backends without pointer SNodes get a dense window of the extent ("dense"), or a pool of
leaf blocks found through a hash table ("hashed", kernels/hashed.py).
Several pointer levels keep the top-level pointer array small: one pointer level over
a 1 km × 1 km × 64 m extent at 0.1 m costs 2 GB of RSS on finalize alone.

Taichi 1.7.x corrupts the heap once a process has built some 16-30 pointer trees (measured
here; cf. taichi #8750), and never returns pointer memory to the OS (taichi #5777). So the
grids of one rank, class count and dtype share an arena: one tree with SLOTS_PER_ARENA
slots stacked along axis 0. A grid is a slot; destroying a map clears its slot for the next.
"""
import contextlib
import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import pointer_memory
from .address import DIRECT
from .hashed import HashedBlocks
from .posterior import channel_index

# Node sizes matter too (measured): with 16-40 KB pointer or leaf nodes a process crashed after
# 8-30 trees; with 64-byte pointer nodes and leaf blocks within 8 KB, 60 maps alive at once and
# 100 made and destroyed in turn ran clean.
# Branching of the pointer levels above the leaf blocks, by dimension (64-byte pointer nodes).
POINTER_BRANCHING = {2: (2, 2, 2, 2), 3: (2, 2, 2, 2)}
# Voxels per axis that a top-level cell covers at least: smaller leaf blocks get more pointer levels
# instead of a larger top array (the top array is allocated whole, for every slot of an arena).
MIN_TOP_SPAN = {2: 128, 3: 64}
# Largest leaf block (voxels per axis) by dimension; smaller ones keep a block within 8 KB for many classes.
MAX_LEAF_BLOCK = {2: 16, 3: 8}
LEAF_BLOCK_BYTES = 8192
# Many-class 3-D maps take 2³ leaf blocks. A map's memory is its active leaf blocks, and a block is
# active as soon as one of its voxels is observed; per voxel a block holds 4·K bytes of counts, so the
# empty voxels of partly observed blocks cost most where K is large. Measured with K = 20
# (benchmarks/bench_memory.py, benchmarks/results/bench_memory.md), bytes per observed voxel, 2³ vs 4³:
# 91.6 vs 125.2 on bench_suite's room scan, 90.1 vs 112.9 on a 6-scan street drive at 0.3 m (resident
# memory, pointer nodes included, 167 vs 185), 112 vs 129 on sparse scans at 0.1 m; the target is
# 4·K + 16 = 96. The counts stay f32 and exact: f16 halves them but loses up to 0.3 % of a count, drops
# voxels of tiny mass and overflows at 65504. The update is 4-40 % slower (more blocks per ℓ-ball). For
# few classes larger blocks win: their empty voxels cost little, their pointer nodes and loops less.
SMALL_LEAF_CHANNELS = 8
SMALL_LEAF = {3: 2}


@dataclass(frozen=True)
class GridBudget:
    """What grids may allocate: pointer trees in a process (Taichi 1.7.x crashes after some 16-30,
    cf. taichi #8750), bytes of one dense window or hashed pool, and bytes of Taichi's pointer memory
    (kernels/pointer_memory.py). The caller chooses; tibki reads TIBKI_MAX_TREES, TIBKI_DENSE_BYTES and
    TIBKI_POINTER_BYTES (tibki.core.runtime.grid_budget)."""

    max_trees: int = 12
    dense_bytes: int = dataclasses.field(default_factory=lambda: default_dense_bytes())
    pointer_bytes: int = pointer_memory.POINTER_BYTES_LIMIT  # all pointer trees of the process, on the CPU


def default_dense_bytes() -> int:
    """Half the machine's physical memory, at least 2 GiB: a dense window or hashed pool lives in memory
    of its own (not Taichi's pointer memory), so what bounds it is the machine."""
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        physical = 0
    return max(2 * 1024 ** 3, physical // 2)


DEFAULT_BUDGET = GridBudget()


def block_bytes(dim: int, leaf: int, channels: int, itemsize: int = 4) -> int:
    """Bytes of a leaf block of leaf^dim voxels × channels values (at least one)."""
    return leaf ** dim * max(channels, 1) * itemsize


def leaf_block(dim: int, channels: int, itemsize: int = 4) -> int:
    """Voxels per axis of a leaf block: the largest power of two ≤ MAX_LEAF_BLOCK within 8 KB;
    SMALL_LEAF[dim] for SMALL_LEAF_CHANNELS channels or more (see above)."""
    leaf = MAX_LEAF_BLOCK[dim]
    while leaf > 2 and block_bytes(dim, leaf, channels, itemsize) > LEAF_BLOCK_BYTES:
        leaf //= 2
    if channels >= SMALL_LEAF_CHANNELS and dim in SMALL_LEAF:
        leaf = min(leaf, SMALL_LEAF[dim])
    return leaf


def pointer_branching(dim: int, leaf: int) -> tuple:
    """Branching of the pointer levels above leaf blocks of `leaf` voxels per axis: POINTER_BRANCHING,
    with levels of 2 added until a top-level cell spans MIN_TOP_SPAN voxels."""
    branching = POINTER_BRANCHING[dim]
    while leaf * int(np.prod(branching)) < MIN_TOP_SPAN[dim]:
        branching = branching + (2,)
    return branching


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

    def __init__(self, grid_type, dim: int, slot_shape: tuple, channels: int, dtype, slots: int):
        # grid_type: the layout (a Grid subclass of kernels/storage.py) whose grids this arena holds
        self.grid_type, self.layout = grid_type, grid_type.layout
        self.dim, self.channels, self.dtype, self.slots = dim, channels, dtype, slots
        self.leaf = leaf_block(dim, channels)
        branching = pointer_branching(dim, self.leaf) if grid_type.pointer_levels else ()
        self.span = self.leaf * int(np.prod(branching))
        self.slot_shape = tuple(int(n) for n in slot_shape)
        shape = (self.slot_shape[0] * slots,) + self.slot_shape[1:]
        axes = ti.axes(*range(dim + (1 if channels else 0)))
        chan = (1,) if channels else ()
        builder = ti.FieldsBuilder()
        self.field = ti.field(dtype)
        # without pointer levels (backends without pointer SNodes: Vulkan, Metal, OpenGL) blocks are dense
        top = builder.pointer if grid_type.pointer_levels else builder.dense
        levels = [top(axes, tuple(n // self.span for n in shape) + chan)]
        for b in branching:
            levels.append(levels[-1].pointer(axes, (b,) * dim + chan))
        with quiet_taichi_log():
            # Taichi suggests power-of-two channel counts; K classes are what they are.
            levels[-1].dense(axes, (self.leaf,) * dim + ((channels,) if channels else ())).place(self.field)
        self.levels = tuple(levels)
        # voxels per cell of each pointer level along an axis, top first
        self.level_spans = tuple(self.leaf * int(np.prod(branching[j:])) for j in range(len(branching) + 1))
        # a block table's slot shape is its pool: capacity blocks along axis 0
        self.table = HashedBlocks(builder, dim, shape[0] // self.leaf, self.leaf) if grid_type.block_table else None
        self.tree = builder.finalize()
        if self.table is not None:
            self.table.reset()
        self.free_slots = list(range(slots - 1, -1, -1))
        self.owed_clears = {}  # slot → the grid given back without its clear (release_grid)
        global _trees_built
        if grid_type.pointer_levels:  # the heap corruption that caps trees was measured with pointer trees only
            _trees_built += 1

    @property
    def pointer_levels(self) -> bool:
        """Whether pointer SNodes sit above the leaf blocks (their memory is Taichi's pointer pool)."""
        return self.grid_type.pointer_levels

    @property
    def leaf_block_bytes(self) -> int:
        """Bytes of one leaf block (4-byte values)."""
        return block_bytes(self.dim, self.leaf, self.channels)

    def fits(self, grid_type, dim: int, channels: int, dtype, shape: tuple, pool_blocks: int = 0) -> bool:
        """Whether a free slot of this arena can hold a grid of this layout, kind and shape."""
        kind = (self.grid_type, self.dim, self.channels, self.dtype, self.leaf)
        if self.tree is None or not self.free_slots or kind != (grid_type, dim, channels, dtype,
                                                                 leaf_block(dim, channels)):
            return False
        return grid_type.slot_serves(self, shape, pool_blocks)

    def destroy(self) -> None:
        """Destroy the tree; every grid of this arena becomes invalid. Metal and OpenGL cannot destroy
        SNode trees (Taichi 1.7.4): there the tree is only dropped, and its memory stays allocated."""
        if self.tree is not None:
            pointer_memory.retire(self)
            if trees_can_be_destroyed():
                self.tree.destroy()
            else:
                _undestroyed_trees.append(self.tree)
            self.tree = None
            self.owed_clears.clear()


class PoolFullError(ValueError):
    """A hashed pool would have to grow where it must not."""

    def __init__(self, needed: int, capacity: int):
        super().__init__(f"the hashed pool holds {capacity} blocks and would need {needed}")
        self.needed, self.capacity = needed, capacity


@dataclass
class Grid:
    """A scalar field over a voxel extent: one slot of an arena. What the layouts share; each layout
    is a subclass in kernels/storage.py with the rest of the storage protocol.

    key_lo is the voxel key of the grid's first voxel; kernels index the shared field
    with key − field_key_lo, which lands in this slot's range [index_lo, index_hi) on axis 0.
    """

    arena: Arena
    slot: int
    key_lo: np.ndarray  # (dim,) int32
    voxels: tuple  # voxels per axis the grid covers (≤ the slot's shape)
    budget: GridBudget = DEFAULT_BUDGET  # what a hashed pool may grow to

    # What a layout is: each storage type of kernels/storage.py sets these (class attributes, not fields).
    layout = None  # its name (MapConfig.layout)
    pointer_levels = False  # pointer SNodes above the leaf blocks: Taichi's pointer pool and tree cap apply
    block_table = False  # blocks live in a pool and are found through a hash table (kernels/hashed.py)
    sized_ahead = False  # new arenas are built larger than asked (at_least), so later grids fit
    slots_per_arena = 1

    @classmethod
    def span(cls, dim: int, leaf: int) -> int:
        """Voxels per axis that a grid's shape is rounded up to: one leaf block."""
        return leaf

    @classmethod
    def check_request(cls, dim: int, shape: tuple, channels: int, budget: GridBudget) -> None:
        """Raise ValueError when this layout cannot hold a grid of this shape within budget."""

    @classmethod
    def slot_serves(cls, arena: Arena, shape: tuple, pool_blocks: int) -> bool:
        """Whether a free slot of this layout's arena can hold a grid of this shape."""
        return all(have >= need for have, need in zip(arena.slot_shape, shape))

    @classmethod
    def new_arena(cls, dim: int, shape: tuple, channels: int, dtype, pool_blocks: int, budget: GridBudget) -> Arena:
        """A new arena for grids of this layout, slot_shape `shape`."""
        return new_arena(cls, dim, shape, channels, dtype, cls.slots_per_arena)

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
        """One past the last axis-0 field index of this grid's slot (of the pool's used blocks when hashed)."""
        if self.arena.table is not None:
            return self.index_lo + self.arena.table.used * self.leaf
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

    @property
    def block_bytes(self) -> int:
        """Bytes of one of this grid's leaf blocks."""
        return block_bytes(self.dim, self.leaf, self.channels)

    @property
    def address(self):
        """What kernels locate voxels with: the hashed grid's block table, or DIRECT (field index = grid index)."""
        return self.arena.table if self.arena.table is not None else DIRECT

def grid_shape(extent_voxels, span: int) -> tuple:
    """Voxels per axis, rounded up to whole cells of `span` voxels (a layout's Grid.span)."""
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
def copy_blocks(src: ti.template(), dst: ti.template(), blocks: ti.i32, leaf: ti.template(), channels: ti.template()):
    """Copy the first `blocks` leaf blocks (along axis 0) of one pool into another of equal block shape."""
    dim = ti.static(len(src.shape) - (1 if channels else 0))
    for b in range(blocks):
        for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
            I = v
            I[0] += b * leaf
            if ti.static(channels == 0):
                dst[I] = src[I]
            else:
                for c in range(channels):
                    dst[channel_index(I, c)] = src[channel_index(I, c)]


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
_arenas = []
_trees_built = 0
_undestroyed_trees = []  # kept referenced where the backend cannot destroy them


def pointer_snodes_supported() -> bool:
    """Whether the initialised backend has pointer SNodes (CPU and CUDA; not Vulkan, Metal, OpenGL)."""
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64, ti.cuda)


def trees_can_be_destroyed() -> bool:
    """Whether the backend frees SNode trees (LLVM backends and Vulkan; not Metal or OpenGL)."""
    arch = ti.lang.impl.current_cfg().arch
    return arch in (ti.x64, ti.arm64, ti.cuda, ti.vulkan) or arch.name in ("dx11", "dx12")


MAX_POOL_VOXELS = 2 ** 31 - 1  # voxels of a dense window or hashed pool (int32 row offsets)
INITIAL_POOL_BLOCKS = 4096  # a hashed grid's first pool: 16 MiB for 3-D occupancy; it doubles as needed


def check_pool_budget(blocks: int, bytes_per_block: int, budget: GridBudget) -> None:
    """Raise ValueError when `blocks` leaf blocks would exceed budget.dense_bytes."""
    if blocks * bytes_per_block > budget.dense_bytes:
        raise ValueError(f"the map needs {blocks} blocks of {bytes_per_block} bytes "
                         f"({blocks * bytes_per_block / 2 ** 30:.2f} GiB), over the dense budget of "
                         f"{budget.dense_bytes / 2 ** 30:.2f} GiB")


def _hashed_arena(grid_type, dim: int, channels: int, dtype, blocks: int, budget: GridBudget,
                  capacity: int = 0) -> Arena:
    """A new one-slot arena of a block-table layout whose pool holds `blocks` leaf blocks: capacity
    (default INITIAL_POOL_BLOCKS), or when they do not fit the larger of twice that and 1.25 × blocks,
    within budget.dense_bytes."""
    leaf = leaf_block(dim, channels)
    bytes_per_block = block_bytes(dim, leaf, channels)
    check_pool_budget(blocks, bytes_per_block, budget)
    most = MAX_POOL_VOXELS // leaf ** dim  # extraction numbers rows in int32
    if blocks > most:
        raise ValueError(f"the map needs {blocks} blocks, over the {most} of {leaf}^{dim} voxels one pool can number")
    capacity = capacity or INITIAL_POOL_BLOCKS
    if capacity < blocks:  # geometric growth, without doubling past a large need (a pool is zeroed memory)
        capacity = max(2 * capacity, blocks + blocks // 4)
    capacity = max(blocks, 1, min(capacity, budget.dense_bytes // bytes_per_block, most))
    arena = Arena(grid_type, dim, (capacity * leaf,) + (leaf,) * (dim - 1), channels, dtype, 1)
    _arenas.append(arena)
    return arena


def acquire_grid(grid_type, dim: int, extent_voxels, key_lo, channels: int, dtype,
                 at_least=None, pool_blocks: int = 0, budget: GridBudget = DEFAULT_BUDGET) -> Grid:
    """An empty grid of grid_type (a layout of kernels/storage.py) covering extent_voxels voxels from
    key_lo: a free slot of a fitting arena, or a new arena (grid_type.new_arena).

    at_least (voxels per axis) is the smallest slot shape of a newly built arena, so that later, larger
    requests still fit (layouts whose arenas are sized ahead: grid_type.sized_ahead); pool_blocks is the
    smallest pool of a block-table layout. Raises RuntimeError instead of building more pointer trees than
    budget.max_trees, and ValueError where the layout refuses the request (grid_type.check_request).
    """
    leaf = leaf_block(dim, channels)
    needed = voxels = grid_shape(extent_voxels, grid_type.span(dim, leaf))
    grid_type.check_request(dim, needed, channels, budget)
    fitting = [a for a in _arenas if a.fits(grid_type, dim, channels, dtype, needed, pool_blocks)]
    if fitting:
        arena = min(fitting, key=lambda a: float(np.prod(a.slot_shape, dtype=np.float64)))
    else:
        if grid_type.pointer_levels and _trees_built >= budget.max_trees:
            raise RuntimeError(
                f"tibki has built {_trees_built} pointer Taichi trees in this process, its limit "
                f"(max_trees={budget.max_trees}): Taichi 1.7.x crashes once a process has built some "
                f"16-30 field trees (cf. taichi #8750). Each tree holds {SLOTS_PER_ARENA} maps of one rank "
                f"and class count; destroy maps you no longer need, or use fewer kinds of map at once.")
        if grid_type.sized_ahead and at_least is not None:  # build for the common size, so later maps fit too
            needed = grid_shape(np.maximum(needed, at_least), grid_type.span(dim, leaf))
        arena = grid_type.new_arena(dim, needed, channels, dtype, pool_blocks, budget)
    settle_clears(arena)
    return grid_type(arena=arena, slot=arena.free_slots.pop(), key_lo=np.asarray(key_lo, dtype=np.int32),
                     voxels=voxels, budget=budget)


def new_arena(grid_type, dim: int, shape: tuple, channels: int, dtype, slots: int) -> Arena:
    """A new arena of `slots` slots of this shape, in the pool of arenas."""
    arena = Arena(grid_type, dim, shape, channels, dtype, slots)
    _arenas.append(arena)
    return arena


def release_grid(grid: Grid, cleared: bool = False) -> None:
    """Clear a grid (unless the caller just did) and give its slot back to the arena. After
    defer_clears() the clear is owed instead (see there)."""
    if not cleared:
        if _clears_deferred:
            grid.arena.owed_clears[grid.slot] = grid
        else:
            grid.clear()
    grid.arena.free_slots.append(grid.slot)


def defer_clears(deferred: bool = True) -> None:
    """From now on a released grid owes its clear, which runs before its arena next hands out a slot
    (settle_clears): a new grid still starts empty, and the old one's memory serves it, but a process
    that ends first skips the clear. A clear is a kernel launch whose first run in a process loads its
    code: 0.18 s of a 2 s `tibki fuse`, for the map destroyed at its end. For processes that end after
    one job (the `tibki` command): with clears deferred in the test process, which builds many trees,
    Taichi aborted while finalising a new tree (the heap trouble in the notes of Arena)."""
    global _clears_deferred
    _clears_deferred = deferred


_clears_deferred = False


def settle_clears(arena: Arena) -> None:
    """Clear the grids given back to this arena without their clear."""
    while arena.owed_clears:
        _, grid = arena.owed_clears.popitem()
        grid.clear()


def trees_built() -> int:
    """Number of pointer trees this process has built."""
    return _trees_built
