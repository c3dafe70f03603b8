"""tibki: continuous occupancy and semantic mapping by Bayesian kernel inference on Taichi.

Names are imported on first use, so `import tibki` (and `tibki --help`) does not start
Taichi's import until a map, kernel or reader is needed.
"""
import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "MapConfig": "core.config", "PRESETS": "core.config", "preset": "core.config",
    "ConfigError": "core.errors", "ExtentError": "core.errors", "MapFileError": "core.errors",
    "ScanError": "core.errors", "TibkiError": "core.errors", "InputWarning": "core.errors",
    "FREE": "kernels.states", "OCCUPIED": "kernels.states", "STATE_NAMES": "kernels.states",
    "UNKNOWN": "kernels.states",
    "BKIMap": "core.map", "init": "core.runtime", "taichi_initialized": "core.runtime",
    "ScanStats": "core.training", "TrainingSet": "core.training", "Posterior": "core.voxels",
    "VoxelTable": "core.voxels",
}

# tibki.sim etc. without importing them first. The architecture, a folder each (README, "Where things go"):
# core (the map and its inference), models (what runs around each scan), kernels (the Taichi layer),
# readers (datasets), io (map files, exports, the originals' config files), run (the fusion loop, its
# outputs and checkpoints, the CLI, the demos), sim, evaluation, distributed.
_SUBPACKAGES = ("core", "models", "readers", "io", "run", "sim", "evaluation", "distributed")

__all__ = sorted(_EXPORTS)


def import_lazily(package: str, names: dict, name: str, into: dict):
    """A package's module __getattr__ for names imported on first use: names[name] is the module
    (relative to package) that defines it; the value is kept in the package's globals `into`."""
    if name not in names:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{package}.{names[name]}"), name)
    into[name] = value
    return value


def __getattr__(name):
    if name in _EXPORTS:
        return import_lazily(__name__, _EXPORTS, name, globals())
    if name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_SUBPACKAGES))
