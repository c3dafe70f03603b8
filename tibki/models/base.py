"""What a map model is: hooks run around each scan's update, and the narrow view of the map they get.

A map model (forgetting, D-BKI's scene flow, clamping: the modules beside this one) is an object
with these hooks, which BKIMap calls through MapModels (tibki/models/__init__.py) in this order:
1. before_scan(time): before the scan's mass goes in (a prediction step: decay, forgetting);
2. added_training(): training points the model adds to this scan's scatter (points, labels), or None;
3. after_scatter(training): after the scan's mass went in (the flow update, clamping);
and state() / restore(arrays) for map files, voxel_flow(keys) for flow read-outs, destroy() for the
storage it owns. Class attributes say what it needs: `inputs` (what every scan must bring: "flow",
"time"; needs(config) where it depends on the config), `merges` (whether maps with it can be merged:
scans of a temporal model act in order).
"""
import warnings

import numpy as np

from ..core.errors import InputWarning, ScanError

# A scan time at most this many seconds before the last scan's is taken as 0 s elapsed (with a
# warning); one further back is refused: scans out of order, not clock jitter.
TIME_JITTER_S = 1.0


class ModelHost:
    """What a map model may use of its map: the counts grid and its key offset, the geometry, the
    extent test and storage reservation, and the scan clock. Nothing else of the map."""

    def __init__(self, bki_map, clock):
        self._map = bki_map
        self.config = bki_map.config
        self.clock = clock

    @property
    def counts_grid(self):
        """The map's counts grid (kernels/storage.py); it may change layout between scans."""
        return self._map._grid

    @property
    def counts_key_lo(self) -> np.ndarray:
        """What kernels index the counts grid's field with (local keys)."""
        return self._map._field_key_lo

    @property
    def resolution(self) -> float:
        """Metres per voxel."""
        return self._map.resolution

    @property
    def origin_key(self) -> np.ndarray:
        """World key of the map's local origin (map files store world keys)."""
        return self._map._origin_key

    def inside(self, points: np.ndarray, reach: float = None) -> np.ndarray:
        """Which local points keep a ball of radius reach metres (default ℓ) plus a voxel inside the grid."""
        return self._map._inside(points, reach)

    def reserve(self, blocks_of, grid) -> None:
        """Storage for the blocks blocks_of(key_lo, leaf) names in a grid the model owns, before a kernel writes them."""
        self._map._reserve(blocks_of, grid)

    def new_grid(self, channels: int):
        """A grid of the map's layout and extent with `channels` values per voxel, for the model to own."""
        return self._map._model_grid(channels)


class MapModel:
    """A map model with no effect: subclasses override the hooks they need (see the module's text)."""

    inputs = frozenset()  # what each scan must bring: "flow" (scene flow per point), "time" (seconds)
    merges = True  # whether two maps with this model can be merged exactly

    @classmethod
    def enabled(cls, config) -> bool:
        """Whether a map of this config runs the model."""
        raise NotImplementedError

    @classmethod
    def needs(cls, config) -> frozenset:
        """What each scan must bring to a map of this config (default: `inputs`)."""
        return frozenset(cls.inputs)

    def __init__(self, config, host: ModelHost):
        self.config, self.host = config, host

    def before_scan(self, time) -> None:
        """Before the scan's mass goes in; may raise ScanError (nothing has changed then)."""

    def added_training(self):
        """(points, labels) the model adds to this scan's scatter (local frame), or None."""
        return None

    def after_scatter(self, training) -> None:
        """After the scan's training set (tibki.core.training.TrainingSet) and added_training went in."""

    def state(self) -> dict:
        """Named arrays a map file keeps of the model."""
        return {}

    def restore(self, arrays: dict) -> None:
        """Take back what state() gave (arrays as read from a map file)."""

    def voxel_flow(self, local_keys: np.ndarray):
        """(M, K) flow magnitudes of the voxels at local keys, or None when the model keeps no flow."""
        return None

    def destroy(self) -> None:
        """Give back what the model owns."""


class ScanClock:
    """The time of the last scan, shared by a map's models: it never runs back, and steps back of up
    to TIME_JITTER_S are counted (steps_back) and taken as 0 s elapsed."""

    def __init__(self):
        self.last_time = None
        self.steps_back = 0

    @staticmethod
    def check(time) -> None:
        """ScanError for a time that is not a finite number (None is no time)."""
        if time is not None and not np.isfinite(time):
            raise ScanError(f"time must be a finite number of seconds, got {time}")

    def elapsed(self, time) -> float:
        """Seconds from the last scan to this one (0 for the first scan, or within the jitter before
        the last one); ScanError further back."""
        if self.last_time is None:
            return 0.0
        elapsed = float(time) - self.last_time
        if elapsed < -TIME_JITTER_S:
            raise ScanError(f"scan time {time} s is {-elapsed:.3g} s before the last scan's ({self.last_time} s): "
                            f"scans must come in time order (steps back of up to {TIME_JITTER_S} s are taken as 0 s)")
        if elapsed < 0:
            self._step_back(time)
            return 0.0
        return elapsed

    def _step_back(self, time) -> None:
        # Real logs jitter: the Intel CARMEN log has a record 0.11 s before the one ahead of it. Such
        # a scan is taken as 0 s after the last, and the clock stays at the latest time (a warning, the first time).
        self.steps_back += 1
        if self.steps_back == 1:
            warnings.warn(InputWarning(f"scan time {time} s is {self.last_time - float(time):.3g} s before the "
                                       f"last scan's ({self.last_time} s): taken as 0 s elapsed; later steps back "
                                       f"are counted (steps_back) without a warning"), stacklevel=6)

    def advance(self, time) -> None:
        """Move the clock to this scan's time (never back)."""
        if time is not None:
            self.last_time = float(time) if self.last_time is None else max(self.last_time, float(time))

    def state(self) -> dict:
        """The clock in a map file."""
        return {"temporal_last_time": np.array(np.nan if self.last_time is None else self.last_time)}

    def restore(self, arrays: dict) -> None:
        """The clock from a map file."""
        last = arrays.get("temporal_last_time")
        self.last_time = None if last is None or not np.isfinite(float(last)) else float(last)
