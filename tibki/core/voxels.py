"""Tables of voxels and query results, as plain numpy arrays."""
from dataclasses import dataclass

import numpy as np

from ..kernels.posterior import LABEL, LABEL_PROB, LABEL_VAR, OBSERVED, PROB, STATE, VAR


@dataclass
class Posterior:
    """Posterior per voxel or test point.

    prob / var: occupancy probability (1 − mean of the free class) and its variance;
    state: FREE (0), OCCUPIED (1) or UNKNOWN (2); label: the class of largest α (0 = free);
    label_prob / label_var: that class's mean and variance; observed: received kernel mass.
    """

    prob: np.ndarray
    var: np.ndarray
    state: np.ndarray
    label: np.ndarray
    label_prob: np.ndarray
    label_var: np.ndarray
    observed: np.ndarray

    @classmethod
    def from_tables(cls, table_f: np.ndarray, table_i: np.ndarray) -> "Posterior":
        """Split the kernels' float and integer tables into named columns."""
        return cls(prob=table_f[:, PROB], var=table_f[:, VAR], state=table_i[:, STATE].astype(np.uint8),
                   label=table_i[:, LABEL], label_prob=table_f[:, LABEL_PROB],
                   label_var=table_f[:, LABEL_VAR], observed=table_i[:, OBSERVED].astype(bool))

    def __len__(self) -> int:
        return len(self.prob)


@dataclass
class VoxelTable:
    """Every observed voxel of a map: integer keys, pseudocounts and posterior.

    centers and alpha are computed on first use, so extracting 10^7 voxels stays cheap.
    """

    keys: np.ndarray  # (M, dim) int32; voxel key k covers [k·res, (k+1)·res)
    counts: np.ndarray  # (M, K) float32 kernel mass received, without priors
    posterior: Posterior
    resolution: float
    priors: np.ndarray  # (K,) float32

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def centers(self) -> np.ndarray:
        """(M, dim) float64 voxel centres, (key + 0.5)·resolution."""
        return (self.keys + 0.5) * self.resolution

    @property
    def alpha(self) -> np.ndarray:
        """(M, K) float32 Dirichlet parameters, counts + priors."""
        return self.counts + self.priors

    def __getattr__(self, name):
        # prob, var, state, label, … straight from the posterior
        if name != "posterior" and "posterior" in self.__dict__:
            return getattr(self.__dict__["posterior"], name)
        raise AttributeError(name)

    def select(self, index) -> "VoxelTable":
        """The voxels picked by a boolean mask or an index array, in that order."""
        post = Posterior(**{k: v[index] for k, v in vars(self.posterior).items()})
        return VoxelTable(self.keys[index], self.counts[index], post, self.resolution, self.priors)

    def sorted(self) -> "VoxelTable":
        """The same voxels in lexicographic key order (extraction order varies between runs)."""
        return self.select(np.lexsort(self.keys.T[::-1]))
