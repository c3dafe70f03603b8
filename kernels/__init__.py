"""tibki's Taichi compute layer: sparse grids, the sparse kernel, scatter, down-sampling,
posterior, extraction and continuous queries. No file, CLI or config knowledge lives here."""
from .posterior import FREE, OCCUPIED, STATE_NAMES, UNKNOWN, beta_variance, classify
from .sparse_kernel import SPARSE_KERNEL_COEFFS, sparse_kernel, sparse_kernel_unit

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "STATE_NAMES", "beta_variance", "classify",
           "SPARSE_KERNEL_COEFFS", "sparse_kernel", "sparse_kernel_unit"]
