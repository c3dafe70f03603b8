"""Forgetting: before each scan every count is scaled by 2^(−Δ / forget_half_life), Δ being one scan
(forget_unit "scans") or the seconds since the last scan ("seconds"). Mass seen long ago fades, so
what moved away is unlearnt; it costs static detail (benchmarks/study_defaults.py)."""
import numpy as np

from ..core.errors import ScanError
from ..kernels import dynamics as dynamics_kernels
from .base import MapModel


class Forgetting(MapModel):
    """Exponential forgetting of the counts, per scan or per second."""

    merges = False

    @classmethod
    def enabled(cls, config) -> bool:
        """On when forget_half_life > 0."""
        return config.forget_half_life > 0

    @classmethod
    def needs(cls, config) -> frozenset:
        """Per second, each scan needs its time."""
        return frozenset({"time"}) if config.forget_unit == "seconds" else frozenset()

    def factor(self, time) -> float:
        """What the counts are scaled by before this scan; ScanError without a time where one is needed,
        or for one before the last scan's (beyond the clock's jitter)."""
        cfg = self.config
        if cfg.forget_unit == "scans":
            return 0.5 ** (1.0 / cfg.forget_half_life)
        if time is None:
            raise ScanError("this map forgets per second (forget_unit 'seconds'): give insert_scan(..., time=) in "
                            "seconds")
        return 0.5 ** (self.host.clock.elapsed(time) / cfg.forget_half_life)

    def before_scan(self, time) -> None:
        """Scale every count of the map by factor(time)."""
        factor = self.factor(time)
        if factor < 1.0:
            g = self.host.counts_grid
            dynamics_kernels.temper_counts(g.field, g.blocks, g.leaf, g.index_lo, g.index_hi, np.float32(factor),
                                           np.float32(0.0))
