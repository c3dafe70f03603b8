"""The binned scatter: the BKI update with private buffers and plain adds (CPU).

scatter_ball (kernels/scatter.py) gives every point–voxel pair a lookup through the layout and a
float atomic. Here the training points are counting-sorted by their home bin (a cube of
`bin_edge` voxels); a group of bins belongs to one CPU task at a time, which adds each point's
ℓ-ball into a dense buffer of its own (the bin plus a halo of ⌈r⌉ + 1 voxels, per class; Taichi fields
of the process's `Scratch`) with plain adds, over a fixed box of ⌈2r⌉ voxels per axis placed by the
point's position in its voxel, so that the innermost axis compiles to vector code. When a bin is done
the buffer rows it wrote go into the map: one lookup per map block the buffer overlaps, one atomic
per voxel and class with mass (neighbouring bins share halo voxels). Distances and the test d² < r²
are scatter_ball's term by term, so the voxels that receive mass are the same and the sums differ by
float32 rounding order.

Memory safety: a point's bin is computed once (count_bins) and stored; sort_into_bins and the
scatter read it, and every index read from another kernel's output (a bin number, a point number,
a label, a buffer box, a grid index, a pool slot) is checked before use. A failed check counts in
`bad` (BAD_* below) and writes nothing; the caller turns a count into an error.

On a GPU the same design maps a bin to a thread block and its buffer to shared memory
(ti.simt.block.SharedArray); not written yet: maps on GPU backends take scatter_ball.
"""
import functools
import math

import numpy as np
import taichi as ti

from .hashed import column_bounds
from .posterior import channel_index
from .scatter import Labels, Points, cell_and_fraction, row_range
from .sparse_kernel import sparse_kernel_unit

# Taichi 1.7.4's CPU range-for hands its threads 512 consecutive iterations at a time (measured: a
# loop of 4 heavy iterations runs on one thread, as do 4 × 64; 4 × 512 runs on two), and
# ti.loop_config(block_dim=…) does not change that on the CPU. A group is one task: it runs its bins
# in turn, in its own buffer.
TASK_ITERATIONS = 512
GROUPS_PER_THREAD = 16  # several tasks per thread balance the load
# Voxels per axis of a bin, largest first: the largest whose group buffer fits BUFFER_BYTES (else the
# smallest). Larger bins share fewer halo voxels with their neighbours, so the flush writes fewer values
# into the map: 3-D K = 2 at 24 against 16, 7 % faster at 1 thread, the same at 2 (measured, 2026-12-18).
BIN_EDGES = {2: (32, 16), 3: (24, 16, 8)}
BUFFER_BYTES = 256 * 1024  # a group's buffer stays in the core's L2 cache
ALL_BUFFERS_BYTES = 64 * 1024 ** 2  # the groups' buffers together, at most (fewer groups on many cores)
MAX_BOX_WIDTH = 8  # wider boxes (ℓ over 4 voxels) compile slowly and gain little: scatter_ball then
MAX_BIN_CELLS = 1 << 22  # bins of a scan's bounding box, at most max(MAX_BIN_CELLS, 4 × its points); else scatter_ball

# What `bad` counts, by index.
BAD_BIN, BAD_ORDER, BAD_BIN_NUMBER, BAD_POINT, BAD_LABEL, BAD_BOX, BAD_GRID, BAD_SLOT, BAD_SHAPE = range(9)
BAD_NAMES = ("point outside the bins", "bin overfull", "bin number", "point number", "label",
             "ball outside its buffer", "voxel outside the grid", "block without a slot", "scratch array shape")

Ints = Labels  # (N,) int32


def box_geometry(radius_vox: float) -> tuple:
    """(width, halo) of the box of voxels a point's ball can reach, radius in voxels.

    The voxel centres within r of a point whose fraction in its voxel is f lie at offsets o with
    |o + ½ − f| < r: an open interval of length 2r, which holds at most ⌈2r⌉ whole numbers, from
    ⌈f − ½ − r⌉ on. The halo around a bin reaches any such box: o ≥ −⌈r⌉ − 1 and o + width ≤ ⌈r⌉ + 2."""
    width = max(1, math.ceil(2.0 * radius_vox))
    return width, math.ceil(radius_vox) + 1


def bin_edge_for(dim: int, channels: int, radius_vox: float) -> int:
    """Voxels per axis of a bin: the largest of BIN_EDGES[dim] whose group buffer (the bin and its halo,
    per class, f32) fits BUFFER_BYTES, else the smallest."""
    halo = box_geometry(radius_vox)[1]
    fitting = [e for e in BIN_EDGES[dim] if 4 * channels * (e + 2 * halo) ** dim <= BUFFER_BYTES]
    return fitting[0] if fitting else BIN_EDGES[dim][-1]


@ti.func
def _bin_of_point(points: ti.template(), n, inv_res, key_lo: ti.template(), bin_lo: ti.template(),
                  bin_extent: ti.template(), bin_edge, dim: ti.template()):
    """Row-major number of the bin of points[n] in the bin box, −1 outside it."""
    b = 0
    for a in ti.static(range(dim)):
        cell = cell_and_fraction(points[n, a], inv_res)[0] - key_lo[a]
        k = -1
        if cell >= 0:
            k = cell // bin_edge - bin_lo[a]
        if b >= 0 and 0 <= k and k < bin_extent[a]:
            b = b * bin_extent[a] + k
        else:
            b = -1
    return b


@ti.kernel
def count_bins(points: Points, inv_res: ti.f64, key_lo: Ints, bin_lo: Ints, bin_extent: Ints, bin_edge: ti.i32,
               bin_of: Ints, bin_count: Ints, bad: Ints, dim: ti.template()):
    """bin_of[n]: the bin of points[n] (row-major over the bin box from bin_lo, bin_extent bins per axis),
    or −1 outside the box (counted in bad); bin_count[b] += 1 for each point of bin b."""
    for n in range(points.shape[0]):
        b = _bin_of_point(points, n, inv_res, key_lo, bin_lo, bin_extent, bin_edge, dim)
        bin_of[n] = b
        if b >= 0:
            ti.atomic_add(bin_count[b], 1)
        else:
            ti.atomic_add(bad[BAD_BIN], 1)


@ti.kernel
def sort_into_bins(bin_of: Ints, bin_start: Ints, bin_end: Ints, cursor: Ints, order: Ints, bad: Ints):
    """order[bin_start[b] …): the points of bin b (cursor starts as bin_start); a position outside
    [bin_start[b], bin_end[b]) is counted in bad and not written."""
    for n in range(bin_of.shape[0]):
        b = bin_of[n]
        if 0 <= b and b < cursor.shape[0]:
            at = ti.atomic_add(cursor[b], 1)
            if bin_start[b] <= at and at < bin_end[b] and at < order.shape[0]:
                order[at] = n
            else:
                ti.atomic_add(bad[BAD_ORDER], 1)


@ti.func
def _row_index(c, v, side, dim: ti.template()):
    """Flat index of the row (class c, v's first dim − 1 coordinates) along the last axis of a buffer."""
    i = c
    for a in ti.static(range(dim - 1)):
        i = i * side + v[a]
    return i


@ti.func
def _row_weights(w: ti.template(), at: ti.template(), d2_row, d_last, r2, inv_r, sf2, width: ti.template()):
    """σ0·k(d) of one row's width voxels into lanes at … at + width of w."""
    for k in ti.static(range(width)):
        d2 = d2_row + d_last[k]
        s = ti.select(d2 < r2, 1.0 - ti.sqrt(d2) * inv_r, 0.0)
        w[at + k] = sf2 * sparse_kernel_unit(ti.max(s, 0.0))


@ti.func
def _box_row(first, offset, frac, row, width: ti.template(), dim: ti.template()):
    """(buffer coordinates of the box row's first voxel, its squared distance on the first dim − 1 axes)."""
    last = ti.static(dim - 1)
    d2_row = ti.cast(0.0, ti.f32)
    v = first
    r = row
    for a in ti.static(range(last - 1, -1, -1)):
        o = r % width
        r //= width
        d = ti.cast(offset[a] + o, ti.f32) + 0.5 - frac[a]
        d2_row += d * d
        v[a] += o
    return v, d2_row


@ti.func
def _add_ball(buffer: ti.template(), rows: ti.template(), lanes: ti.template(), g, first, offset, frac, c, side,
              radius_vox, sf2, width: ti.template(), pairs: ti.template(), dim: ti.template()):
    """Add σ0·k(d) of one point to the box of width^dim voxels from buffer voxel `first` (offset from the
    point's voxel, frac its position in it), row by row along the last axis (two rows a vector when
    `pairs`), and mark the rows written. Distances and the test d² < r² are scatter_ball's, term by
    term; a voxel beyond ℓ adds 0."""
    last = ti.static(dim - 1)
    r2 = radius_vox * radius_vox
    inv_r = 1.0 / radius_vox
    d_last = ti.Vector([0.0] * width, ti.f32)  # squared distances along the last axis
    for k in ti.static(range(width)):
        d = ti.cast(offset[last] + k, ti.f32) + 0.5 - frac[last]
        d_last[k] = d * d
    box_rows = 1
    for a in ti.static(range(last)):
        box_rows *= width
    step = ti.static(2 if pairs else 1)
    for pair in range(box_rows // step):
        w = ti.Vector([0.0] * (width * step), ti.f32)
        v0, d2_0 = _box_row(first, offset, frac, pair * step, width, dim)
        _row_weights(w, 0, d2_0, d_last, r2, inv_r, sf2, width)
        v1, d2_1 = v0, d2_0
        if ti.static(pairs):
            v1, d2_1 = _box_row(first, offset, frac, pair * step + 1, width, dim)
            _row_weights(w, width, d2_1, d_last, r2, inv_r, sf2, width)
        # Stored whole and read back, the weights compile to vector code (as plain locals they do not:
        # 3× slower, measured); the adds into the buffer stay scalar.
        lanes[g] = w
        w = lanes[g]
        for h in ti.static(range(step)):
            v = v0 if h == 0 else v1
            row_index = _row_index(c, v, side, dim)
            rows[g, row_index] = 1
            base = row_index * side + v[last]
            for k in ti.static(range(width)):
                buffer[g, base + k] = buffer[g, base + k] + w[h * width + k]


def lane_count(width: int, dim: int) -> int:
    """Weights a vector of the ball's box holds: two rows' where the box has an even number of rows and
    they fit in 8 lanes (AVX2's f32), else one row's."""
    return 2 * width if width ** (dim - 1) % 2 == 0 and 2 * width <= 8 else width


# What a flush knows of each map block its buffer overlaps (`blocks` scratch, per group and block).
BLOCK_STORED, BLOCK_OUTSIDE, BLOCK_NO_SLOT = 0, 1, 2


@ti.func
def _flush_row(counts: ti.template(), buffer: ti.template(), blocks: ti.template(), g, c, row_index, head, z_lo,
               z_hi, corner, side, block_lo, block_span, bad: ti.template(), leaf: ti.template(), dim: ti.template()):
    """Add the buffer's voxels with mass in one row (class c, buffer coordinates `head` on the first
    dim − 1 axes, z_lo … z_hi on the last) into the map and zero them: a segment of the row at a time,
    each inside one map block, whose field index (cached in `blocks`) is looked up once."""
    last = ti.static(dim - 1)
    base = row_index * side
    I = ti.Vector([0] * dim)  # grid index of the segment's first voxel
    k_head = 0  # the row's block number on the first dim − 1 axes
    for a in ti.static(range(last)):
        I[a] = corner[a] + head[a]
        k_head = k_head * block_span[a] + I[a] // leaf - block_lo[a]
    z = z_lo
    while z < z_hi:
        I[last] = corner[last] + z
        block_z = I[last] // leaf
        end = ti.min(z_hi, (block_z + 1) * leaf - corner[last])
        k = (k_head * block_span[last] + block_z - block_lo[last]) * (dim + 1)
        status = blocks[g, k + dim]
        J = I
        for a in ti.static(range(dim)):  # the block's field index, plus the voxel's place in it
            J[a] = blocks[g, k + a] + I[a] % leaf
        for zz in range(z, end):
            w = buffer[g, base + zz]
            if w != 0.0:
                buffer[g, base + zz] = 0.0
                if status == BLOCK_STORED:
                    Jz = J
                    Jz[last] += zz - z
                    counts[channel_index(Jz, c)] += w
                elif status == BLOCK_OUTSIDE:
                    ti.atomic_add(bad[BAD_GRID], 1)
                else:
                    ti.atomic_add(bad[BAD_SLOT], 1)
        z = end


@ti.func
def _flush(counts: ti.template(), address: ti.template(), buffer: ti.template(), rows: ti.template(),
           blocks: ti.template(), g, box_lo, box_hi, corner, side, channels, index_lo: ti.template(),
           index_hi: ti.template(), bad: ti.template(), leaf: ti.template(), dim: ti.template()):
    """Add the buffer's voxels in [box_lo, box_hi) with mass into the map (buffer voxel v is grid index
    corner + v) and zero them and the row marks: first one lookup per map block the box overlaps (its
    field index or why it has none, in `blocks`), then the marked rows. A voxel outside the grid or
    in a block without storage is counted in bad and not written."""
    block_lo = (corner + box_lo) // leaf
    block_span = (corner + box_hi - 1) // leaf - block_lo + 1
    total = 1
    for a in ti.static(range(dim)):
        total *= block_span[a]
    if total * (dim + 1) > blocks.shape[1]:
        ti.atomic_add(bad[BAD_SHAPE], 1)
    else:
        for k in range(total):
            block = block_lo
            r = k
            for a in ti.static(range(dim - 1, -1, -1)):
                block[a] += r % block_span[a]
                r //= block_span[a]
            start = block * leaf
            inside = True
            for a in ti.static(range(dim)):
                inside = inside and index_lo[a] <= start[a] and start[a] + leaf <= index_hi[a]
            J0 = start
            status = BLOCK_OUTSIDE
            if inside:
                found = False
                J0, found = address.locate(start)
                status = BLOCK_STORED if found else BLOCK_NO_SLOT
            for a in ti.static(range(dim)):
                blocks[g, k * (dim + 1) + a] = J0[a]
            blocks[g, k * (dim + 1) + dim] = status
        last = ti.static(dim - 1)
        for c in range(channels):
            for x in range(box_lo[0], box_hi[0]):
                if ti.static(dim == 3):
                    for y in range(box_lo[1], box_hi[1]):
                        row_index = _row_index(c, ti.Vector([x, y]), side, 3)
                        if rows[g, row_index] != 0:
                            rows[g, row_index] = 0
                            _flush_row(counts, buffer, blocks, g, c, row_index, ti.Vector([x, y]), box_lo[last],
                                       box_hi[last], corner, side, block_lo, block_span, bad, leaf, dim)
                else:
                    row_index = _row_index(c, ti.Vector([x]), side, 2)
                    if rows[g, row_index] != 0:
                        rows[g, row_index] = 0
                        _flush_row(counts, buffer, blocks, g, c, row_index, ti.Vector([x]), box_lo[last],
                                   box_hi[last], corner, side, block_lo, block_span, bad, leaf, dim)


@functools.lru_cache(maxsize=None)
def binned_kernel(width: int, lanes_n: int):
    """The binned scatter kernel for boxes of `width` voxels per axis and lanes of lanes_n f32 (width, or
    2·width: two rows a vector, see lane_count)."""

    @ti.kernel
    def scatter_binned(counts: ti.template(), address: ti.template(), points: Points, labels: Ints, order: Ints,
                       bin_start: Ints, bin_end: Ints, bins: Ints, bin_lo: Ints, bin_extent: Ints, bin_edge: ti.i32,
                       key_lo: Ints, index_lo: Ints, index_hi: Ints, inv_res: ti.f64, radius_vox: ti.f32, sf2: ti.f32,
                       halo: ti.i32, groups: ti.i32, buffer: ti.template(), rows: ti.template(), blocks: ti.template(),
                       lanes: ti.template(), bad: Ints,
                       leaf: ti.template()):
        """Add σ0·k(d) of every point of the listed bins to channel labels[n] of the voxels within
        radius_vox of it (grid index = floor(x·inv_res) − key_lo), through the groups' buffers; bin b's
        points are order[bin_start[b] … bin_end[b]).

        `groups` tasks, each with its row of a Scratch's fields (below): buffer, at least K·side^dim f32
        zeros a row, side = bin_edge + 2·halo, zero again afterwards; rows, at least K·side^(dim−1) i32 zeros,
        a mark per buffer row written (zero again afterwards); blocks, (dim + 1) i32 for each of the most map
        blocks a buffer overlaps; lanes, a vector of lanes_n f32."""
        dim = ti.static(len(counts.shape) - 1)
        channels = ti.static(counts.shape[dim])
        # (what the loop needs is computed inside it: see TAICHI_NOTES on values hoisted above a loop)
        for t in range(groups * TASK_ITERATIONS):
            if t % TASK_ITERATIONS == 0:
                g = t // TASK_ITERATIONS
                side = bin_edge + 2 * halo
                voxels = channels
                for a in ti.static(range(dim)):
                    voxels *= side
                if (buffer.shape[0] < groups or buffer.shape[1] < voxels or rows.shape[0] < groups
                        or rows.shape[1] * side < voxels or blocks.shape[0] < groups or lanes.shape[0] < groups
                        or bin_end.shape[0] != bin_start.shape[0] or labels.shape[0] != points.shape[0]
                        or bin_edge <= 0 or halo < 0):
                    ti.atomic_add(bad[BAD_SHAPE], 1)
                    continue
                j = g
                while j < bins.shape[0]:
                    b = bins[j]
                    j += groups
                    if b < 0 or b >= bin_start.shape[0]:
                        ti.atomic_add(bad[BAD_BIN_NUMBER], 1)
                        continue
                    bin_cell = ti.Vector([0] * dim)
                    r = b
                    for a in ti.static(range(dim - 1, -1, -1)):
                        bin_cell[a] = r % bin_extent[a] + bin_lo[a]
                        r //= bin_extent[a]
                    corner = bin_cell * bin_edge - halo  # grid index of buffer voxel 0
                    box_lo = ti.Vector([side] * dim)
                    box_hi = ti.Vector([0] * dim)
                    for p in range(ti.max(bin_start[b], 0), ti.min(bin_end[b], order.shape[0])):
                        n = order[p]
                        if n < 0 or n >= points.shape[0]:
                            ti.atomic_add(bad[BAD_POINT], 1)
                            continue
                        c = labels[n]
                        if c < 0 or c >= channels:
                            ti.atomic_add(bad[BAD_LABEL], 1)
                            continue
                        first = ti.Vector([0] * dim)
                        offset = ti.Vector([0] * dim)
                        frac = ti.Vector([0.0] * dim, ti.f32)
                        fits = True
                        for a in ti.static(range(dim)):  # as scatter_ball: the voxel and the fraction in f64
                            cell, f = cell_and_fraction(points[n, a], inv_res)
                            frac[a] = f
                            offset[a] = row_range(f, radius_vox)[0]
                            first[a] = cell - key_lo[a] + offset[a] - corner[a]
                            fits = fits and first[a] >= 0 and first[a] + width <= side
                        if not fits:  # not in this bin after all: the bin was computed elsewhere
                            ti.atomic_add(bad[BAD_BOX], 1)
                            continue
                        box_lo = ti.min(box_lo, first)
                        box_hi = ti.max(box_hi, first + width)
                        _add_ball(buffer, rows, lanes, g, first, offset, frac, c, side, radius_vox, sf2, width,
                                  lanes_n == 2 * width, dim)
                    if box_lo[0] < box_hi[0]:
                        _flush(counts, address, buffer, rows, blocks, g, box_lo, box_hi, corner, side, channels,
                               index_lo, index_hi, bad, leaf, dim)

    return scatter_binned


class Scratch:
    """The groups' scratch of the binned scatter as Taichi fields in SNode trees of their own (dense):
    buffer (groups, voxels) f32, rows (groups, rows) i32 and blocks (groups, blocks) i32, and lanes (groups,)
    vectors of n f32 for each lane count n asked for. A call uses a corner of each (its groups, its buffer's
    voxels…): the rows' strides are the fields' own.

    Fields, not ndarrays: a field's shape is fixed when the kernel compiles, so LLVM sees the buffer's
    consecutive addresses (an ndarray's data pointer and shape are reloaded from the kernel's arguments at
    every store); measured on the 396k-point training set, 8–14 % faster at 1 thread and 12–20 % at 2. A kernel
    compiles anew for each scratch it is given (1.5–2 s), hence one scratch for the process (ScratchPool),
    large enough for every map. Fields start at zero; the scatter leaves them zero."""

    def __init__(self, groups: int, voxels: int, rows: int, blocks: int):
        self.shape = (groups, voxels, rows, blocks)
        builder = ti.FieldsBuilder()
        self.buffer, self.rows, self.blocks = ti.field(ti.f32), ti.field(ti.i32), ti.field(ti.i32)
        builder.dense(ti.ij, (groups, voxels)).place(self.buffer)
        builder.dense(ti.ij, (groups, rows)).place(self.rows)
        builder.dense(ti.ij, (groups, blocks)).place(self.blocks)
        self._trees = [builder.finalize()]
        self._lanes = {}

    @staticmethod
    def shape_for(groups: int, channels: int, side: int, dim: int, leaf: int) -> tuple:
        """(groups, voxels, rows, blocks) for buffers of side^dim voxels × channels and map blocks of leaf^dim
        voxels: (dim + 1) integers for each of the most leaf blocks `side` voxels per axis overlap."""
        return (groups, channels * side ** dim, channels * side ** (dim - 1),
                (dim + 1) * (-(-side // leaf) + 1) ** dim)

    def holds(self, shape: tuple) -> bool:
        """Whether every field is at least as large as `shape` asks."""
        return all(have >= need for have, need in zip(self.shape, shape))

    def fields(self, lanes_n: int) -> tuple:
        """(buffer, rows, blocks, lanes of lanes_n f32), in the kernel's order."""
        if lanes_n not in self._lanes:
            builder = ti.FieldsBuilder()
            self._lanes[lanes_n] = ti.Vector.field(lanes_n, ti.f32)
            builder.dense(ti.i, self.shape[0]).place(self._lanes[lanes_n])
            self._trees.append(builder.finalize())
        return self.buffer, self.rows, self.blocks, self._lanes[lanes_n]

    def destroy(self) -> None:
        """Free the fields' memory (the kernels compiled against them are not launched with them again)."""
        for tree in self._trees:
            tree.destroy()
        self._trees = []


# The smallest scratch made, (groups, voxels, rows, blocks): a buffer of BUFFER_BYTES, which bin_edge_for aims
# at, and rows and block tables for any bin of it, so that maps of the usual kinds (K = 2 … 20, balls of 2
# voxels) share the first scratch and its compiled kernel instead of growing it.
SCRATCH_FLOOR = (1, BUFFER_BYTES // 4, 8192, 1024)


class ScratchPool:
    """The process's one Scratch, shared by every map, grown (made anew, larger on every axis needed) when a
    call needs more. Two host threads must not scatter at once (nor may they use Taichi 1.7.4 so)."""

    def __init__(self):
        self.scratch = None

    def get(self, shape: tuple) -> Scratch:
        """A scratch holding `shape` (Scratch.shape_for)."""
        if self.scratch is None or not self.scratch.holds(shape):
            grown = tuple(map(max, shape, self.scratch.shape if self.scratch else SCRATCH_FLOOR))
            self.release()
            self.scratch = Scratch(*grown)
        return self.scratch

    def release(self) -> None:
        """Destroy the scratch: after a failed check, whose scatter may have left a buffer unflushed, or to give
        its memory back (the next call makes one again, and compiles its kernel again)."""
        if self.scratch is not None:
            self.scratch.destroy()
            self.scratch = None


SCRATCH = ScratchPool()


class BinnedScatter:
    """The binned BKI update of a map (sparse kernel, CPU), through the process's scratch (SCRATCH)."""

    @staticmethod
    def applies(radius_vox: float) -> bool:
        """Whether the binned scatter takes balls of this radius (voxels): at most MAX_BOX_WIDTH across."""
        return 0.0 < radius_vox and box_geometry(radius_vox)[0] <= MAX_BOX_WIDTH

    @staticmethod
    def groups_for(threads: int, voxels: int) -> int:
        """Groups (tasks, each with a buffer of `voxels` f32): GROUPS_PER_THREAD per thread, fewer where
        their buffers would pass ALL_BUFFERS_BYTES, at least one per thread."""
        return max(threads, min(GROUPS_PER_THREAD * threads, ALL_BUFFERS_BYTES // (4 * voxels)))

    def __call__(self, grid, points: np.ndarray, labels: np.ndarray, key_lo: np.ndarray, inv_res: float,
                 radius_vox: float, sf2: float, threads: int, bounds: tuple = None) -> dict:
        """Add σ0·k(d) of the points (local, float32, inside the grid by a ball and a voxel) to channel
        labels of the grid's voxels within radius_vox, the grid's blocks reserved (bounds: the points'
        hashed.column_bounds, when known). Returns {check: count} of the failed checks (empty when all
        held), or None when the points' bins are too many (the caller takes scatter_ball)."""
        dim, channels = grid.dim, grid.channels
        width, halo = box_geometry(radius_vox)
        edge = bin_edge_for(dim, channels, radius_vox)
        lo, hi = bounds if bounds is not None else column_bounds(points)
        lo_cell, hi_cell = np.floor(lo * inv_res), np.floor(hi * inv_res)
        bin_lo = np.maximum(lo_cell.astype(np.int64) - key_lo, 0) // edge
        bin_hi = np.maximum(hi_cell.astype(np.int64) - key_lo, 0) // edge
        extent = bin_hi - bin_lo + 1
        if float(np.prod(extent, dtype=np.float64)) > max(MAX_BIN_CELLS, 4 * len(points)):
            return None
        bad = np.zeros(len(BAD_NAMES), np.int32)
        bin_lo, extent, key_lo = bin_lo.astype(np.int32), extent.astype(np.int32), key_lo.astype(np.int32)
        count = np.zeros(int(np.prod(extent)), np.int32)
        bin_of = np.empty(len(points), np.int32)
        count_bins(points, inv_res, key_lo, bin_lo, extent, edge, bin_of, count, bad, dim)
        end = np.cumsum(count, dtype=np.int64).astype(np.int32)
        start = end - count
        order = np.full(len(points), -1, np.int32)
        sort_into_bins(bin_of, start, end, start.copy(), order, bad)
        bins = np.flatnonzero(count).astype(np.int32)
        side = edge + 2 * halo
        groups = self.groups_for(threads, channels * side ** dim)
        scratch = SCRATCH.get(Scratch.shape_for(groups, channels, side, dim, grid.leaf))
        index_lo, index_hi = grid.index_bounds
        lanes_n = lane_count(width, dim)
        binned_kernel(width, lanes_n)(grid.field, grid.address, points, labels, order, start, end, bins, bin_lo,
                                      extent, edge, key_lo, index_lo, index_hi, inv_res, np.float32(radius_vox),
                                      np.float32(sf2), halo, groups, *scratch.fields(lanes_n), bad, grid.leaf)
        failed = {name: int(n) for name, n in zip(BAD_NAMES, bad) if n}
        if failed:
            SCRATCH.release()  # a check that failed may have skipped a flush: no stale mass for the next call
        return failed
