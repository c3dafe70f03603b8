"""tibki's Taichi compute layer: sparse grids, the sparse kernel, scatter, down-sampling,
posterior, extraction and continuous queries. No file, CLI or config knowledge lives here.

The state constants (`states`) and key packing (`keys`) are Taichi-free; the Taichi names below
are imported on first use, so that those two do not start Taichi's import.
"""
import importlib

from .states import FREE, OCCUPIED, STATE_NAMES, UNKNOWN

# The kernel k(d) is kernels.sparse_kernel.sparse_kernel: its module has its name, so it is not re-exported here.
_TAICHI_NAMES = {"beta_variance": "posterior", "classify": "posterior", "SPARSE_KERNEL_COEFFS": "sparse_kernel",
                 "sparse_kernel_unit": "sparse_kernel"}

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "STATE_NAMES", *_TAICHI_NAMES]


def __getattr__(name):
    if name in _TAICHI_NAMES:
        value = getattr(importlib.import_module(f"{__name__}.{_TAICHI_NAMES[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
