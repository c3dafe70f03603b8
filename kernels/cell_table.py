"""Voxel down-sampling through a dense table of cell blocks (CPU and CUDA: f64 atomics).

The cells of a scan's box (cell = floor(x · inv_ds) − key_lo, 0 ≤ cell < extent, as PCL's VoxelGrid
computes it in f32) are grouped in blocks of EDGE[dim] cells per axis. A dense table over the box's
blocks gives each block that holds a point a slot, and a pool of slots holds one number per cell:

1. locate_cells: each point's block and place in it, computed once and stored; table[block] = 1;
2. (host) the marked blocks get slots 1 … S in table order;
3. mark_cells: pool[slot, place] = 1 for the cell of every point;
4. count_cells: per slot, its marked cells; (host) their prefix sums;
5. number_cells: the marked cells numbered 1 … cells, slot by slot, place by place (the order does not
   depend on the threads; nor do the sums, the f64 sums of a cell's f32 coordinates being exact: the
   same scan gives the same training set, bit for bit);
6. accumulate: f64 coordinate sums and label counts per cell number (atomics);
7. downsample.finish_centroids.

Unlike a pointer SNode tree, the table and pool are plain arrays: a lookup is two loads, the numbering
sweeps only the blocks this scan touched, and nothing is left to clear (both are made per build).

Memory safety. A point's cell is computed once, by locate_cells, and stored as two integers (its block,
its place); the later passes read them and derive nothing from floats. Every index read from another
kernel's output is checked all the same: a cell outside the box, a block without a slot, a slot, place
or cell number outside its array, a label outside the count table are counted in `bad` (BAD_* below)
and never written through.
"""
import numpy as np
import taichi as ti

from .downsample import finish_centroids
from .scatter import Keys, Labels, Points

EDGE = {2: 16, 3: 8}  # cells per axis of a block
MAX_TABLE_BLOCKS = 1 << 24  # blocks of a scan's box, at most (64 MiB of table); beyond, the caller reduces in numpy
MAX_POOL_CELLS = 1 << 26  # cells of the touched blocks, at most (256 MiB of pool); likewise
# Cells of the touched blocks per point, at most: sparse points (far returns of a long-range scan, one a block)
# would make the pool mostly empty cells to zero and sweep, and numpy's sort is then faster (measured: 131,000
# points spread over a 60 m sphere, 512 cells a point: 66 ms against numpy's 17; a 64 × 2048 scan's hits, 6.8 a
# point: faster than numpy).
POOL_CELLS_PER_POINT = 16
# What `bad` counts, by index.
BAD_CELL, BAD_BLOCK, BAD_NUMBER, BAD_LABEL = range(4)
BAD_NAMES = ("point outside the scan's box", "block without a slot", "cell number", "label")

Ints = Labels  # (N,) int32
Sums = ti.types.ndarray(dtype=ti.f64, ndim=2)
Counts = ti.types.ndarray(dtype=ti.i32, ndim=2)


@ti.kernel
def locate_cells(points: Points, inv_ds: ti.f32, key_lo: Keys, extent: Keys, blocks_per_axis: Keys, table: Ints,
                 block_of: Ints, place_of: Ints, bad: Ints, dim: ti.template()):
    """block_of[n], place_of[n]: the row-major number of points[n]'s block in the table and of its cell in
    the block (block −1 where the cell lies outside the box, counted in bad); table[block] = 1 (table:
    zeros, one entry per block of the box)."""
    edge = ti.static(EDGE[dim])
    for n in range(points.shape[0]):
        block = 0
        place = 0
        for a in ti.static(range(dim)):
            cell = ti.cast(ti.floor(points[n, a] * inv_ds), ti.i32) - key_lo[a]
            if block >= 0 and 0 <= cell and cell < extent[a]:
                block = block * blocks_per_axis[a] + cell // edge
                place = place * edge + cell % edge
            else:
                block = -1
        if 0 <= block and block < table.shape[0]:
            table[block] = 1
        else:
            block = -1
            ti.atomic_add(bad[BAD_CELL], 1)
        block_of[n] = block
        place_of[n] = place


@ti.func
def _slot_of(n, block_of: ti.template(), place_of: ti.template(), table: ti.template(), pool: ti.template(),
             bad: ti.template()):
    """(slot − 1, place) of point n's cell in the pool (locate_cells stored its block and place), slot −1
    where it has none: block −1 (outside the box, counted by locate_cells), or an index that is not one
    (counted here)."""
    s = -1
    b = block_of[n]
    place = place_of[n]
    if b != -1:
        if 0 <= b and b < table.shape[0]:
            s = table[b] - 1
        if s < 0 or s >= pool.shape[0] or place < 0 or place >= pool.shape[1]:
            ti.atomic_add(bad[BAD_BLOCK], 1)
            s = -1
    return s, place


@ti.kernel
def mark_cells(block_of: Ints, place_of: Ints, table: Ints, pool: Counts, bad: Ints):
    """pool[slot − 1, place] = 1 for every point's cell (table: each marked block's slot 1 … S, pool: zeros)."""
    for n in range(ti.min(block_of.shape[0], place_of.shape[0])):
        s, place = _slot_of(n, block_of, place_of, table, pool, bad)
        if s >= 0:
            pool[s, place] = 1


@ti.kernel
def count_cells(pool: Counts, per_slot: Ints):
    """per_slot[s]: the marked cells of slot s + 1."""
    for s in range(ti.min(pool.shape[0], per_slot.shape[0])):
        n = 0
        for place in range(pool.shape[1]):
            n += pool[s, place]
        per_slot[s] = n


@ti.kernel
def number_cells(pool: Counts, first: Ints):
    """The marked cells of slot s + 1 numbered first[s] + 1, first[s] + 2, … in place order (first: the
    exclusive prefix sums of count_cells)."""
    for s in range(ti.min(pool.shape[0], first.shape[0])):
        number = first[s]
        for place in range(pool.shape[1]):
            if pool[s, place] != 0:
                number += 1
                pool[s, place] = number


@ti.kernel
def accumulate(points: Points, labels: Ints, block_of: Ints, place_of: Ints, table: Ints, pool: Counts,
               lead_weight: ti.i32, sums: Sums, label_counts: Counts, bad: Ints, dim: ti.template()):
    """Add each point's coordinates (f64) and a count of its label to its cell's row (number − 1) of
    sums and label_counts; point 0 counts lead_weight times (the sensor origin, stored once)."""
    for n in range(ti.min(points.shape[0], ti.min(block_of.shape[0], labels.shape[0]))):
        s, place = _slot_of(n, block_of, place_of, table, pool, bad)
        if s >= 0:
            row = pool[s, place] - 1
            label = labels[n]
            if row < 0 or row >= sums.shape[0] or row >= label_counts.shape[0]:
                ti.atomic_add(bad[BAD_NUMBER], 1)
            elif label < 0 or label >= label_counts.shape[1]:
                ti.atomic_add(bad[BAD_LABEL], 1)
            else:
                w = 1
                if n == 0:
                    w = lead_weight
                for a in ti.static(range(dim)):
                    ti.atomic_add(sums[row, a], ti.cast(w, ti.f64) * ti.cast(points[n, a], ti.f64))
                ti.atomic_add(label_counts[row, label], w)


def downsample_cells(points: np.ndarray, labels: np.ndarray, inv_ds: np.float32, key_lo: np.ndarray,
                     extent: np.ndarray, num_labels: int, lead_weight: int = 1):
    """(centroids float32, majority labels (lowest on ties), {check: count} of the kernels' failed checks)
    of the points' cells (floor(x · inv_ds) − key_lo, inside `extent` cells per axis), in block-then-place
    order; point 0 counts lead_weight times. None when the box's blocks or the touched blocks' cells pass
    MAX_TABLE_BLOCKS, MAX_POOL_CELLS or POOL_CELLS_PER_POINT a point (the caller then reduces in numpy). When a
    check failed the centroids are empty."""
    dim = points.shape[1]
    edge = EDGE[dim]
    blocks_per_axis = -(-np.asarray(extent, np.int64) // edge)
    if float(np.prod(blocks_per_axis, dtype=np.float64)) > MAX_TABLE_BLOCKS:
        return None
    table = np.zeros(int(np.prod(blocks_per_axis)), np.int32)
    block_of = np.empty(len(points), np.int32)
    place_of = np.empty(len(points), np.int32)
    bad = np.zeros(len(BAD_NAMES), np.int32)
    key_lo, extent = np.asarray(key_lo, np.int32), np.asarray(extent, np.int32)
    locate_cells(points, inv_ds, key_lo, extent, blocks_per_axis.astype(np.int32), table, block_of, place_of, bad,
                 dim)
    marked = np.flatnonzero(table)
    cells_held = len(marked) * edge ** dim
    if cells_held > MAX_POOL_CELLS or cells_held > POOL_CELLS_PER_POINT * len(points):
        return None
    table[marked] = np.arange(1, len(marked) + 1, dtype=np.int32)
    pool = np.zeros((max(len(marked), 1), edge ** dim), np.int32)
    mark_cells(block_of, place_of, table, pool, bad)
    per_slot = np.zeros(len(pool), np.int32)
    count_cells(pool, per_slot)
    first = np.zeros(len(pool), np.int32)
    np.cumsum(per_slot[:-1], out=first[1:])
    cells = int(first[-1] + per_slot[-1])
    number_cells(pool, first)
    sums = np.zeros((max(cells, 1), dim), np.float64)
    label_counts = np.zeros((max(cells, 1), num_labels), np.int32)
    accumulate(points, labels, block_of, place_of, table, pool, int(lead_weight), sums, label_counts, bad, dim)
    failed = {name: int(n) for name, n in zip(BAD_NAMES, bad) if n}
    if failed:
        cells = 0
    centroids = np.empty((cells, dim), np.float32)
    majority = np.empty(cells, np.int32)
    if cells:
        finish_centroids(sums[:cells], label_counts[:cells], centroids, majority)
    return centroids, majority, failed


def supported() -> bool:
    """Whether the initialised backend runs these kernels (f64 atomics: CPU and CUDA; not Vulkan, Metal, OpenGL)."""
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64, ti.cuda)
