"""The storage layouts of a map's counts, as three types behind one protocol, named in LAYOUTS.

- PointerGrid ("pointer"): pointer SNodes over leaf blocks (CPU, CUDA); only touched blocks exist.
- DenseWindow ("dense"): dense leaf blocks over a bounded window (any backend).
- HashedPool ("hashed"): leaf blocks in a pool behind a host-built hash table (backends without
  pointer SNodes: Vulkan, Metal, OpenGL); unbounded like the pointer grid.

The protocol (what a map and the training builder use, so that they branch on no layout):
reserve(blocks_of, may_grow, budget) storage for the blocks a scatter will touch; observed_count();
active_blocks(); compact(field_key_lo, priors, rule) the observed voxels' keys, counts and posterior
tables; clear(); address (how kernels locate voxels, kernels/address.py); describe() the layout
for stats; indexed_by_key (whether `field` is indexed by voxel key). How a layout builds its
arenas is said by the class attributes and class methods of kernels/grid.Grid (pointer_levels,
block_table, sized_ahead, span, check_request, slot_serves, new_arena), which each type sets here.

A new layout is a Grid subclass here with those and the protocol above, and a line in LAYOUTS.
"""
import numpy as np

from . import extract, pointer_memory
from .grid import (DEFAULT_BUDGET, MAX_POOL_VOXELS, SLOTS_PER_ARENA, Grid, GridBudget, PoolFullError, _arenas,
                   _hashed_arena, acquire_grid, check_pool_budget, copy_blocks, deactivate_levels, leaf_block,
                   pointer_branching, pointer_snodes_supported, quiet_taichi_log, zero_blocks)
from .keys import BITS


class PointerGrid(Grid):
    """Pointer SNodes over dense leaf blocks: blocks exist where mass went."""

    layout = "pointer"
    pointer_levels = True
    sized_ahead = True
    slots_per_arena = SLOTS_PER_ARENA
    indexed_by_key = True

    @classmethod
    def span(cls, dim: int, leaf: int) -> int:
        """A top-level pointer cell: grids of every slot line up with the top array."""
        return leaf * int(np.prod(pointer_branching(dim, leaf)))

    def reserve(self, blocks_of, may_grow: bool = True, budget: GridBudget = None, bound_of=None) -> None:
        """A pointer grid activates blocks as kernels write them; this only checks that Taichi's pointer
        memory can take them (kernels/pointer_memory.py), and raises PointerMemoryError (a ValueError)
        when it cannot. bound_of(leaf), when given, is a cheap upper bound of the blocks blocks_of(leaf)
        names; the exact blocks are computed only when that bound does not fit."""
        if not pointer_memory.applies():
            return
        budget = budget or self.budget
        if bound_of is not None and pointer_memory.fits(self.arena, _arenas, int(bound_of(self.leaf)),
                                                        budget.pointer_bytes):
            return  # else count the new blocks exactly
        blocks = np.asarray(blocks_of(self.leaf), np.int64).reshape(-1, self.dim)
        # Only blocks inside the grid can be activated (kernels reject keys beyond it), and Taichi may be
        # asked about no other: is_active on a cell outside a pointer SNode reads outside it.
        inside = np.all((blocks >= 0) & (blocks < np.asarray(self.shape, np.int64) // self.leaf), axis=1)
        blocks = blocks[inside]
        blocks[:, 0] += self.index_lo // self.leaf  # grid blocks → the field's (this slot's range)
        new = pointer_memory.new_blocks_among(self.arena, blocks)
        pointer_memory.check_growth(self.arena, _arenas, new, budget.pointer_bytes)

    def observed_count(self) -> int:
        """Voxels with positive mass."""
        return int(extract.count_observed(self.field, self.blocks, self.leaf, self.index_lo, self.index_hi))

    def active_blocks(self) -> int:
        """Leaf blocks allocated."""
        return int(extract.count_blocks(self.blocks, self.leaf, self.index_lo, self.index_hi))

    def compact(self, field_key_lo, priors=None, rule=None) -> tuple:
        """(keys (M, dim) int32 as kernels index them, counts (M, K), float and int posterior tables) of
        the observed voxels, in block-major order (kernels/extract.py). Without priors and rule, keys and
        counts only (the tables are None)."""
        capacity = self.active_blocks()
        coords, observed = np.empty((max(capacity, 1), self.dim), np.int32), np.empty(max(capacity, 1), np.int32)
        cursor = np.zeros(1, np.int32)
        if capacity:
            extract.list_blocks(self.field, self.blocks, self.leaf, self.index_lo, self.index_hi, cursor, coords,
                                observed)
        listed = int(cursor[0])
        if listed > len(coords):
            raise RuntimeError(f"internal error in tibki's kernels: {listed} blocks listed, {len(coords)} counted "
                               f"(nothing was written past them); please report it")
        order = np.lexsort(coords[:listed].T[::-1])
        coords, observed = np.ascontiguousarray(coords[order]), observed[order]
        offsets = np.zeros(listed, np.int64)
        np.cumsum(observed[:-1], out=offsets[1:])
        count = int(observed.sum())
        keys, counts, table_f, table_i, args = _tables(count, self.dim, self.channels, priors, rule)
        if count:
            extract.compact_listed_blocks(self.field, self.address, coords, offsets, self.leaf, field_key_lo,
                                          *args[:2], keys, counts, *args[2:])
        return keys, counts, table_f, table_i

    def clear(self) -> None:
        """Deactivate this grid's blocks, deepest pointer level first; values read as 0 afterwards."""
        with quiet_taichi_log():
            # Taichi's deactivate casts its own block indices and logs a warning when compiling.
            deactivate_levels(tuple(reversed(self.arena.levels)), tuple(reversed(self.arena.level_spans)),
                              self.index_lo, self.index_hi)

    def describe(self) -> str:
        """The SNode layout, top first."""
        return "pointer" + ">pointer" * (len(self.levels) - 1) + ">dense"


class _NumberedBlocks(Grid):
    """Dense leaf blocks numbered row-major over the arena's grid of blocks: extraction takes per-block
    row offsets from the host and needs no atomic (OpenGL has no 64-bit ones)."""

    def blocks_in_use(self) -> int:
        """How many of the numbered blocks hold storage."""
        return int(np.prod(self.block_counts()))

    def block_counts(self) -> np.ndarray:
        """The arena's grid of blocks, int32 per axis."""
        return np.array([n // self.leaf for n in self.arena.slot_shape], np.int32)

    def observed_per_block(self) -> np.ndarray:
        """Observed voxels of each numbered block."""
        blocks = self.blocks_in_use()
        observed = np.zeros(max(blocks, 1), np.int32)
        if blocks:
            extract.count_numbered_blocks(self.field, blocks, self.block_counts(), self.leaf, observed)
        return observed[:blocks]

    def observed_count(self) -> int:
        """Voxels with positive mass."""
        return int(self.observed_per_block().sum())

    def active_blocks(self) -> int:
        """Leaf blocks holding storage."""
        return self.blocks_in_use()

    def numbered_block_order(self):
        """The numbered blocks in block-major order (by grid block index), or None when numbering is it."""
        return None

    def compact(self, field_key_lo, priors=None, rule=None) -> tuple:
        """(keys, counts, float and int posterior tables) of the observed voxels, in block-major order
        (tables None without priors and rule, as PointerGrid.compact)."""
        per_block = self.observed_per_block()
        count = int(per_block.sum())
        keys, counts, table_f, table_i, args = _tables(count, self.dim, self.channels, priors, rule)
        if count:
            order = self.numbered_block_order()
            offsets = np.zeros(len(per_block), np.int64)  # a pool holds < 2^31 voxels: int32 offsets
            if order is None:
                np.cumsum(per_block[:-1], out=offsets[1:])
            else:  # each block's rows start where the blocks before it in that order end
                starts = np.zeros(len(per_block), np.int64)
                np.cumsum(per_block[order][:-1], out=starts[1:])
                offsets[order] = starts
            extract.compact_numbered_blocks(self.field, self.address, self.blocks_in_use(), self.block_counts(),
                                            self.leaf, offsets.astype(np.int32), field_key_lo, *args[:2],
                                            keys, counts, *args[2:])
        return keys, counts, table_f, table_i

    def clear(self) -> None:
        """Zero every block (the arena's only slot); block by block, since one launch over all voxels
        (field.fill) exceeds Vulkan's dispatch limits."""
        zero_blocks(self.arena.field, tuple(n // self.leaf for n in self.arena.slot_shape), self.leaf,
                    self.arena.channels)

    def describe(self) -> str:
        """The layout and its leaf blocks."""
        return f"{self.layout}>dense"


class DenseWindow(_NumberedBlocks):
    """A dense window over a bounded extent."""

    layout = "dense"
    indexed_by_key = True

    @classmethod
    def check_request(cls, dim: int, shape: tuple, channels: int, budget: GridBudget) -> None:
        """A window is allocated whole: refuse one over budget.dense_bytes (or over int32 row numbers)."""
        size = float(np.prod(shape, dtype=np.float64)) * max(channels, 1) * 4
        if size > budget.dense_bytes or np.prod(shape, dtype=np.float64) > MAX_POOL_VOXELS:
            raise ValueError(f"a dense grid of {list(shape)} voxels × {max(channels, 1)} values needs "
                             f"{size / 2 ** 30:.1f} GiB, over the dense budget of {budget.dense_bytes / 2 ** 30:.1f} "
                             f"GiB: give the map a smaller extent (MapConfig.extent)")

    @classmethod
    def slot_serves(cls, arena, shape: tuple, pool_blocks: int) -> bool:
        """A window serves exactly its size."""
        return tuple(shape) == arena.slot_shape

    def reserve(self, blocks_of, may_grow: bool = True, budget: GridBudget = None, bound_of=None) -> None:
        """Nothing to do: every block of the window exists."""


class HashedPool(_NumberedBlocks):
    """Leaf blocks in a pool, found through a hash table the host builds before each scatter."""

    layout = "hashed"
    block_table = True
    indexed_by_key = False  # its field is the pool: read it through the address (a map's view)

    @classmethod
    def check_request(cls, dim: int, shape: tuple, channels: int, budget: GridBudget) -> None:
        """Block keys are packed in BITS[dim] bits an axis (kernels/keys.py)."""
        if max(shape) // leaf_block(dim, channels) >= 2 ** BITS[dim]:
            raise ValueError(f"a hashed grid of {list(shape)} voxels has over 2^{BITS[dim]} blocks along an "
                             f"axis: give the map a smaller extent or a coarser resolution")

    @classmethod
    def slot_serves(cls, arena, shape: tuple, pool_blocks: int) -> bool:
        """A pool of any capacity serves any extent; a larger first pool may be asked for."""
        return arena.table.capacity >= pool_blocks

    @classmethod
    def new_arena(cls, dim: int, shape: tuple, channels: int, dtype, pool_blocks: int, budget: GridBudget):
        """A one-slot arena whose pool holds at least pool_blocks blocks."""
        return _hashed_arena(cls, dim, channels, dtype, pool_blocks, budget)

    def blocks_in_use(self) -> int:
        """Blocks with pool slots."""
        return self.arena.table.used

    def numbered_block_order(self):
        """Pool slots sorted by the grid block they hold."""
        blocks = self.arena.table.blocks[:self.blocks_in_use()]
        return np.lexsort(np.asarray(blocks).T[::-1])

    def reserve(self, blocks_of, may_grow: bool = True, budget: GridBudget = None, bound_of=None) -> None:
        """Give the blocks blocks_of(leaf) names ((n, dim) grid blocks, unique) pool slots, growing the
        pool when full.

        Growing builds a larger pool, copies the blocks and destroys the old one; kernels compiled
        for the old pool's fields then no longer apply. Raises PoolFullError when the pool is full
        and may_grow is False, and ValueError over budget.dense_bytes (default: the grid's own budget);
        the grid is unchanged then.
        """
        budget = budget or self.budget
        table = self.arena.table
        new = table.missing(blocks_of(self.leaf))
        if len(new) == 0:
            return
        needed = table.used + len(new)
        check_pool_budget(needed, self.block_bytes, budget)
        if needed > table.capacity and not may_grow:
            raise PoolFullError(needed, table.capacity)
        if needed > table.capacity:
            old = self.arena
            self.arena = _hashed_arena(type(self), self.dim, self.channels, old.dtype, needed, budget, old.table.capacity)
            copy_blocks(old.field, self.arena.field, old.table.used, self.leaf, self.channels)
            self.arena.free_slots.pop()
            self.arena.table.assign(np.concatenate([old.table.blocks, new]))
            old.destroy()
            _arenas.remove(old)
            return
        table.assign(new)

    def clear(self) -> None:
        """Zero the pool and empty the table."""
        super().clear()
        self.arena.table.reset()


LAYOUTS = {grid_type.layout: grid_type for grid_type in (PointerGrid, DenseWindow, HashedPool)}


def layout_named(name: str):
    """The grid type of a layout name (a key of LAYOUTS)."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown storage layout {name!r}; choose one of {sorted(LAYOUTS)}")
    return LAYOUTS[name]


def default_layout():
    """The layout a map gets with layout "auto": pointer SNodes where the backend has them, else the hashed pool."""
    return PointerGrid if pointer_snodes_supported() else HashedPool


def make_grid(grid_type, dim: int, extent_voxels, key_lo, channels: int, dtype, at_least=None, pool_blocks: int = 0,
              budget: GridBudget = DEFAULT_BUDGET) -> Grid:
    """An empty grid of a layout (a type of LAYOUTS, or its name); see grid.acquire_grid for the rest."""
    if isinstance(grid_type, str):
        grid_type = layout_named(grid_type)
    return acquire_grid(grid_type, dim, extent_voxels, key_lo, channels, dtype, at_least=at_least,
                        pool_blocks=pool_blocks, budget=budget)


def _tables(count: int, dim: int, channels: int, priors, rule) -> tuple:
    """Output arrays of a compaction, and the kernel's (priors, rule, table_f, table_i, posterior) arguments:
    one-row stand-ins that no kernel writes when there is no posterior to compute."""
    keys, counts = np.empty((count, dim), np.int32), np.empty((count, channels), np.float32)
    if priors is None:
        stand_ins = (np.ones(max(channels, 1), np.float32), np.zeros(4, np.float32),
                     np.empty((1, 4), np.float32), np.empty((1, 3), np.int32), False)
        return keys, counts, None, None, stand_ins
    table_f, table_i = np.empty((count, 4), np.float32), np.empty((count, 3), np.int32)
    return keys, counts, table_f, table_i, (priors, rule, table_f, table_i, True)
