"""tibki: continuous occupancy and semantic mapping by Bayesian kernel inference on Taichi.

Names are imported on first use, so `import tibki` (and `tibki --help`) does not start
Taichi's import until a map, kernel or reader is needed.
"""
import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "MapConfig": "config", "PRESETS": "config", "preset": "config",
    "ConfigError": "errors", "ExtentError": "errors", "MapFileError": "errors", "ScanError": "errors",
    "TibkiError": "errors", "InputWarning": "errors",
    "FREE": "kernels.states", "OCCUPIED": "kernels.states", "STATE_NAMES": "kernels.states",
    "UNKNOWN": "kernels.states",
    "BKIMap": "map", "init": "runtime", "taichi_initialized": "runtime",
    "ScanStats": "training", "TrainingSet": "training", "Posterior": "voxels", "VoxelTable": "voxels",
}

_SUBPACKAGES = ("sim", "evaluation", "distributed", "readers")  # tibki.sim etc. without importing them first

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(_SUBPACKAGES))
