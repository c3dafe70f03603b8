"""Compaction of a count grid into keys and raw counts only (what a map file stores).

The same walk as extract.py's compaction, without the posterior tables: a save needs no α,
probability or state, and leaving them out keeps the save's memory to keys + counts.
"""
import taichi as ti

from .extract import _block_voxel, _in_slot, _numbered_block, _voxel_mass
from .posterior import channel_index
from .scatter import Keys


@ti.func
def _write_block_counts(m, counts: ti.template(), address: ti.template(), B, leaf: ti.template(),
                        key_lo: ti.template(), keys: ti.template(), raw: ti.template()):
    """Write key and raw counts of the observed voxels of block B from row m on."""
    dim = ti.static(len(counts.shape) - 1)
    num_class = ti.static(counts.shape[dim])
    for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
        I = _block_voxel(B, v, leaf)
        if _voxel_mass(counts, I) > 0.0:
            K = address.grid_index(I)
            for a in ti.static(range(dim)):
                keys[m, a] = K[a] + key_lo[a]
            for c in range(num_class):
                raw[m, c] = counts[channel_index(I, c)]
            m += 1


@ti.kernel
def compact_observed_counts(counts: ti.template(), address: ti.template(), blocks: ti.template(),
                            leaf: ti.template(), lo: ti.i32, hi: ti.i32, key_lo: Keys,
                            cursor: ti.types.ndarray(dtype=ti.i64, ndim=1),
                            keys: ti.types.ndarray(dtype=ti.i32, ndim=2), raw: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """Sparse grids: key and counts of every observed voxel of the active blocks in the slot [lo, hi);
    cursor[0] must start at 0."""
    dim = ti.static(len(counts.shape) - 1)
    for B in ti.grouped(blocks):
        n = 0
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                if _voxel_mass(counts, _block_voxel(B, v, leaf)) > 0.0:
                    n += 1
        if n > 0:
            m = ti.atomic_add(cursor[0], ti.cast(n, ti.i64))
            _write_block_counts(m, counts, address, B, leaf, key_lo, keys, raw)


@ti.kernel
def compact_numbered_counts(counts: ti.template(), address: ti.template(), blocks: ti.i32, block_counts: Keys,
                            leaf: ti.template(), offsets: ti.types.ndarray(dtype=ti.i32, ndim=1), key_lo: Keys,
                            keys: ti.types.ndarray(dtype=ti.i32, ndim=2), raw: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """Dense blocks: key and counts of the observed voxels of block b from row offsets[b] on, for b < blocks."""
    dim = ti.static(len(counts.shape) - 1)
    for b in range(blocks):
        _write_block_counts(offsets[b], counts, address, _numbered_block(b, block_counts, dim), leaf, key_lo,
                            keys, raw)
