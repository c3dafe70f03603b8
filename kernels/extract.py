"""Compaction of a count grid into dense tables of its observed voxels.

Rows come out in block-major order: blocks sorted by their index (lexicographically), and within a
block its voxels row-major, so that a map file needs no sort (tibki.io.mapfile) and every run lists
the same map the same way. Sparse grids list their active blocks (list_blocks), the host sorts
them and turns their observed counts into row offsets; grids of dense blocks (the dense and
hashed layouts) number their blocks and take offsets the same way. No 64-bit atomic is needed
(OpenGL has none).
"""
import taichi as ti

from .lookup import stored_voxel, voxel_index
from .posterior import FloatTable, IntTable, Priors, StateRule, channel_index, write_posterior
from .scatter import Keys


@ti.func
def _observed(counts: ti.template(), I):
    """Whether the voxel at I holds kernel mass: a channel above 0 (counts are never negative).
    Stops at the first such channel, usually the first: most voxels of a map are seen free."""
    num_class = ti.static(counts.shape[len(counts.shape) - 1])
    found = False
    for c in range(num_class):
        if counts[channel_index(I, c)] > 0.0:
            found = True
            break
    return found


@ti.func
def _block_voxel(B, v, leaf: ti.template()):
    dim = ti.static(v.n)
    I = ti.Vector([0] * dim)
    for a in ti.static(range(dim)):
        I[a] = B[a] * leaf + v[a]
    return I


@ti.func
def _in_slot(B, leaf: ti.template(), lo, hi):
    start = B[0] * leaf
    return lo <= start and start < hi


@ti.kernel
def count_observed(counts: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32,
                   hi: ti.i32) -> ti.i64:
    """Number of voxels with positive kernel mass among the blocks with axis-0 index in [lo, hi)."""
    dim = ti.static(len(counts.shape) - 1)
    total = ti.cast(0, ti.i64)
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            n = 0
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                if _observed(counts, _block_voxel(B, v, leaf)):
                    n += 1
            total += n
    return total


@ti.kernel
def count_blocks(blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32) -> ti.i64:
    """Number of active leaf blocks with axis-0 index in [lo, hi)."""
    total = ti.cast(0, ti.i64)
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            total += 1
    return total


@ti.func
def _write_block_rows(m, counts: ti.template(), address: ti.template(), B, leaf: ti.template(), key_lo: ti.template(),
                      priors: ti.template(), rule: ti.template(), keys: ti.template(), raw: ti.template(),
                      table_f: ti.template(), table_i: ti.template(), posterior: ti.template()):
    """Write key, raw counts and (when posterior) the posterior of the observed voxels of block B from row m on."""
    dim = ti.static(len(counts.shape) - 1)  # B may have a trailing channel-block axis
    num_class = ti.static(counts.shape[dim])
    for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
        I = _block_voxel(B, v, leaf)
        if _observed(counts, I) and m < keys.shape[0]:  # (rows were counted by another kernel: never past them)
            K = address.grid_index(I)
            for a in ti.static(range(dim)):
                keys[m, a] = K[a] + key_lo[a]
            for c in range(num_class):
                raw[m, c] = counts[channel_index(I, c)]
            if ti.static(posterior):
                write_posterior(m, counts, I, 1.0, priors, rule, table_f, table_i)
            m += 1


@ti.kernel
def list_blocks(counts: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32,
                cursor: ti.types.ndarray(dtype=ti.i32, ndim=1), coords: ti.types.ndarray(dtype=ti.i32, ndim=2),
                observed: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Sparse grids: the active blocks of the slot [lo, hi) that hold observed voxels, as rows of coords
    (block index per axis) with their observed voxel counts; cursor[0] must start at 0 and ends at the
    number of rows (their order varies between runs: the host sorts them)."""
    dim = ti.static(len(counts.shape) - 1)
    for B in ti.grouped(blocks):
        n = 0
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                if _observed(counts, _block_voxel(B, v, leaf)):
                    n += 1
        if n > 0:
            row = ti.atomic_add(cursor[0], 1)
            if row < coords.shape[0]:  # (sized by count_blocks, another kernel: the host checks cursor[0])
                for a in ti.static(range(dim)):
                    coords[row, a] = B[a]
                observed[row] = n


@ti.kernel
def compact_listed_blocks(counts: ti.template(), address: ti.template(), coords: ti.types.ndarray(dtype=ti.i32, ndim=2),
                          offsets: ti.types.ndarray(dtype=ti.i64, ndim=1), leaf: ti.template(), key_lo: Keys,
                          priors: Priors, rule: StateRule, keys: ti.types.ndarray(dtype=ti.i32, ndim=2),
                          raw: ti.types.ndarray(dtype=ti.f32, ndim=2), table_f: FloatTable, table_i: IntTable,
                          posterior: ti.template()):
    """Sparse grids: the observed voxels of block coords[b] from row offsets[b] on (posterior False writes
    keys and counts only: a map file needs no more; the tables may be 1 row)."""
    dim = ti.static(len(counts.shape) - 1)
    for b in range(coords.shape[0]):
        B = ti.Vector([coords[b, a] for a in ti.static(range(dim))])
        _write_block_rows(offsets[b], counts, address, B, leaf, key_lo, priors, rule, keys, raw, table_f, table_i,
                          posterior)


@ti.func
def _numbered_block(b, block_counts: ti.template(), dim: ti.template()):
    """Block index of the b-th block of a dense grid of blocks (row-major over block_counts)."""
    B = ti.Vector([0] * dim)
    rest = b
    for j in ti.static(range(dim)):
        a = ti.static(dim - 1 - j)
        B[a] = rest % block_counts[a]
        rest //= block_counts[a]
    return B


@ti.kernel
def count_numbered_blocks(counts: ti.template(), blocks: ti.i32, block_counts: Keys, leaf: ti.template(),
                          observed: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Dense blocks: observed[b] = observed voxels of block b, for b < blocks."""
    dim = ti.static(len(counts.shape) - 1)
    for b in range(blocks):
        B = _numbered_block(b, block_counts, dim)
        n = 0
        for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
            if _observed(counts, _block_voxel(B, v, leaf)):
                n += 1
        observed[b] = n


@ti.kernel
def compact_numbered_blocks(counts: ti.template(), address: ti.template(), blocks: ti.i32, block_counts: Keys,
                            leaf: ti.template(), offsets: ti.types.ndarray(dtype=ti.i32, ndim=1), key_lo: Keys,
                            priors: Priors, rule: StateRule, keys: ti.types.ndarray(dtype=ti.i32, ndim=2), raw: ti.types.ndarray(dtype=ti.f32, ndim=2),
                            table_f: FloatTable, table_i: IntTable, posterior: ti.template()):
    """Dense blocks: the observed voxels of block b from row offsets[b] on, for b < blocks (posterior: as
    compact_observed)."""
    dim = ti.static(len(counts.shape) - 1)
    for b in range(blocks):
        _write_block_rows(ti.cast(offsets[b], ti.i64), counts, address, _numbered_block(b, block_counts, dim), leaf, key_lo, priors,
                          rule, keys, raw, table_f, table_i, posterior)


@ti.kernel
def query_voxels(counts: ti.template(), address: ti.template(), points: ti.types.ndarray(dtype=ti.f32, ndim=2),
                 inv_res: ti.f64, key_lo: Keys, bounds_lo: Keys, bounds_hi: Keys, priors: Priors, rule: StateRule,
                 table_f: FloatTable, table_i: IntTable):
    """Posterior of the voxel holding each point; points outside [bounds_lo, bounds_hi) read as unobserved."""
    dim = ti.static(len(counts.shape) - 1)
    for m in range(points.shape[0]):
        I, inside = voxel_index(ti.Vector([points[m, a] for a in ti.static(range(dim))]), inv_res, key_lo,
                                bounds_lo, bounds_hi)
        J, weight = stored_voxel(address, I, inside, bounds_lo)
        write_posterior(m, counts, J, weight, priors, rule, table_f, table_i)
