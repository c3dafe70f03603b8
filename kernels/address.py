"""Voxel addressing: from a voxel's index relative to its grid to where its counts live.

Kernels compute a voxel's grid index I (key − the grid's key offset) and ask an address
object where its counts are: `locate(I)` gives (field index, found) and `grid_index(J)`
the way back; `near(I_lo)` and `locate_near` do the same for the voxels of one ℓ-ball with a
per-point cache. The sparse and dense layouts store voxel I at field index I (DIRECT); the
hashed layout (kernels/hashed.py) keeps blocks in a pool and finds them in a hash table.
"""
import taichi as ti

from .posterior import channel_index


@ti.data_oriented
class DirectAddress:
    """Sparse and dense layouts: the field index of a voxel is its grid index."""

    @ti.func
    def locate(self, I):
        """(field index, found) of the voxel at grid index I."""
        return I, True

    @ti.func
    def near(self, I_lo):
        """Nothing to cache: locate is free."""
        return 0

    @ti.func
    def locate_near(self, near, I_lo, I):
        """locate(I) (the cache of near() is for the hashed layout)."""
        return I, True

    @ti.func
    def grid_index(self, J):
        """Grid index of the voxel at field index J."""
        return J


DIRECT = DirectAddress()  # one object, so kernels compile once for all direct grids


@ti.func
def deposit(counts: ti.template(), address: ti.template(), I, c, w):
    """Add w to channel c of the voxel at grid index I (nothing when its block is not stored)."""
    J, found = address.locate(I)
    if found:
        counts[channel_index(J, c)] += w


@ti.func
def deposit_near(counts: ti.template(), address: ti.template(), near, I_lo, I, c, w):
    """deposit() for a voxel at or above I_lo, through the cache address.near(I_lo) returned."""
    J, found = address.locate_near(near, I_lo, I)
    if found:
        counts[channel_index(J, c)] += w
