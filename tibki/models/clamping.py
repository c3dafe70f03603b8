"""Clamping, as OctoMap clamps log-odds: after each scan a voxel's observed mass is capped at
max_mass (its counts scaled down together, so its class probabilities stay), so that a voxel seen
full for a long time can still change its mind within a few scans."""
import numpy as np

from ..kernels import dynamics as dynamics_kernels
from .base import MapModel


class Clamping(MapModel):
    """Each voxel's observed mass capped at max_mass after every scan."""

    merges = False

    @classmethod
    def enabled(cls, config) -> bool:
        """On when max_mass > 0."""
        return config.max_mass > 0

    def after_scatter(self, training) -> None:
        """Cap every voxel's mass."""
        g = self.host.counts_grid
        dynamics_kernels.temper_counts(g.field, g.blocks, g.leaf, g.index_lo, g.index_hi, np.float32(1.0),
                                       np.float32(self.config.max_mass))
