"""Sparse pseudocounts (voxel keys + counts) and their exact sum."""
from dataclasses import dataclass

import numpy as np

from ..kernels.keys import unique_rows


@dataclass
class SparseCounts:
    """Kernel mass per voxel: keys (M, dim) int32 in any order, counts (M, K) float32; plus how many
    scans and training points went into it."""

    keys: np.ndarray
    counts: np.ndarray
    scans: int = 0
    training_points: int = 0

    @classmethod
    def empty(cls, dim: int, num_class: int) -> "SparseCounts":
        """No voxels."""
        return cls(np.zeros((0, dim), np.int32), np.zeros((0, num_class), np.float32))

    @classmethod
    def of_map(cls, bki_map) -> "SparseCounts":
        """The observed voxels of a tibki map."""
        table = bki_map.extract()
        return cls(table.keys.astype(np.int32), table.counts.astype(np.float32), bki_map.scans_inserted,
                   bki_map.training_inserted)

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def nbytes(self) -> int:
        """Bytes of keys and counts (what a merge ships between workers)."""
        return self.keys.nbytes + self.counts.nbytes


def merge_counts(*parts: SparseCounts) -> SparseCounts:
    """The exact sum of sparse pseudocounts: one row per distinct key, counts added.

    Rows are summed in float64 and rounded once, so a merge is as exact as float32 storage allows
    whatever the order of the parts.
    """
    parts = [p for p in parts if p is not None]
    keys = np.concatenate([p.keys for p in parts]).astype(np.int32)
    counts = np.concatenate([p.counts for p in parts])
    scans = sum(p.scans for p in parts)
    training = sum(p.training_points for p in parts)
    if len(keys) == 0:
        return SparseCounts(keys, counts.astype(np.float32), scans, training)
    unique, inverse = unique_rows(keys)
    summed = np.column_stack([np.bincount(inverse, weights=counts[:, c], minlength=len(unique))
                              for c in range(counts.shape[1])])
    return SparseCounts(unique.astype(np.int32), summed.astype(np.float32), scans, training)
