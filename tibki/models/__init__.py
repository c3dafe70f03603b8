"""Map models: what runs around each scan's update besides the BKI update itself.

MODELS lists them in the order their hooks run (tibki/models/base.py says the hooks): forgetting
and the flow prediction before the scan, the flow update and clamping after it. A map runs those
its config enables, through MapModels. A new model is a MapModel subclass in a module of its own
here (its kernels in kernels/), a line in MODELS, and its fields in MapConfig.
"""
import numpy as np

from .base import TIME_JITTER_S, MapModel, ModelHost, ScanClock
from .clamping import Clamping
from .flow import SceneFlow
from .forgetting import Forgetting

MODELS = (Forgetting, SceneFlow, Clamping)

__all__ = ["MODELS", "MapModel", "MapModels", "ModelHost", "ScanClock", "TIME_JITTER_S", "Clamping", "Forgetting",
           "SceneFlow", "enabled_models", "scan_inputs"]


def enabled_models(config) -> list:
    """The model types a map of this config runs, in hook order."""
    return [model for model in MODELS if model.enabled(config)]


def scan_inputs(config) -> frozenset:
    """What every scan must bring to a map of this config besides its points: "flow", "time"."""
    return frozenset().union(*(model.needs(config) for model in enabled_models(config)))


class MapModels:
    """The models of one map, run as one: each hook calls theirs in MODELS order."""

    def __init__(self, bki_map, config):
        self.clock = ScanClock()
        host = ModelHost(bki_map, self.clock)
        self.models = []
        try:
            for model in enabled_models(config):
                self.models.append(model(config, host))
        except BaseException:
            self.destroy()
            raise

    @classmethod
    def none(cls) -> "MapModels":
        """No models (what a map holds until its own are built)."""
        empty = cls.__new__(cls)
        empty.clock, empty.models = ScanClock(), []
        return empty

    def __bool__(self) -> bool:
        return bool(self.models)

    @property
    def inputs(self) -> frozenset:
        """What every scan must bring ("flow", "time")."""
        return frozenset().union(*(type(m).needs(m.config) for m in self.models))

    @property
    def merges(self) -> bool:
        """Whether maps with these models can be merged exactly."""
        return all(m.merges for m in self.models)

    def before_scan(self, time) -> None:
        """Check the time, run each model's prediction, then move the clock on."""
        if not self.models:
            return
        self.clock.check(time)
        for model in self.models:
            model.before_scan(time)
        self.clock.advance(time)

    def added_training(self):
        """(points, labels) the models add to this scan's scatter, or None."""
        parts = [p for p in (m.added_training() for m in self.models) if p is not None]
        if not parts:
            return None
        return tuple(np.concatenate(column) for column in zip(*parts))

    def after_scatter(self, training) -> None:
        """Each model's step after the scan's mass went in."""
        for model in self.models:
            model.after_scatter(training)

    def state(self) -> dict:
        """Named arrays a map file keeps: the clock and each model's state (None without models)."""
        if not self.models:
            return None
        state = self.clock.state()
        for model in self.models:
            state.update(model.state())
        return state

    def restore(self, arrays: dict) -> None:
        """Take back what state() gave."""
        if self.models:
            self.clock.restore(arrays)
        for model in self.models:
            model.restore(arrays)

    def voxel_flow(self, local_keys: np.ndarray, num_class: int) -> np.ndarray:
        """(M, K) flow magnitudes at local keys: the flow model's, 0 without one."""
        for model in self.models:
            flow = model.voxel_flow(local_keys)
            if flow is not None:
                return flow
        return np.zeros((len(local_keys), num_class), np.float32)

    def destroy(self) -> None:
        """Give back what each model owns."""
        for model in self.models:
            model.destroy()
        self.models = []
