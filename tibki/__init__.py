"""tibki: continuous occupancy and semantic mapping by Bayesian kernel inference on Taichi."""
import os as _os

try:
    from . import kernels as _kernels  # installed: the top-level kernels/ folder is tibki.kernels
except ImportError:  # a source checkout on sys.path without installing: find kernels/ beside tibki/
    __path__.append(_os.path.join(_os.path.dirname(_os.path.abspath(__file__)), _os.pardir))
    from . import kernels as _kernels
from .config import MapConfig, PRESETS, preset
from .errors import ConfigError, ExtentError, MapFileError, ScanError, TibkiError
from .kernels.posterior import FREE, OCCUPIED, STATE_NAMES, UNKNOWN
from .map import BKIMap
from .runtime import init, taichi_initialized
from .training import ScanStats, TrainingSet
from .voxels import Posterior, VoxelTable

__version__ = "0.1.0"

__all__ = ["BKIMap", "MapConfig", "PRESETS", "preset", "init", "taichi_initialized", "ScanStats",
           "TrainingSet", "Posterior", "VoxelTable", "FREE", "OCCUPIED", "UNKNOWN", "STATE_NAMES",
           "TibkiError", "ConfigError", "ScanError", "ExtentError", "MapFileError"]
