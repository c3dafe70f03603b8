"""Voxel addressing: from a voxel's index relative to its grid to where its counts live.

Kernels compute a voxel's grid index I (key − the grid's key offset) and ask an address
object where its counts are: `locate(I)` gives (field index, found) and `grid_index(J)`
the way back. The sparse and dense layouts store voxel I at field index I (DIRECT); the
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
