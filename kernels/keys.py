"""Integer voxel and block keys packed into one int64 each, for sorting, matching and summing in numpy.

Taichi-free: the host side of the kernels (block tables, continuous-query cubes) and the rest of
tibki (map files, merges, evaluation) share this one packing.
"""
import numpy as np

BITS = {2: 31, 3: 21}  # bits per axis: keys within ±2^(bits−1) voxels (±105 km at 0.1 m in 3-D)


def fits(keys, bias: int = None) -> bool:
    """Whether pack_keys can hold these keys (with bias: non-negative keys below 2^bits once biased)."""
    keys = np.asarray(keys)
    if not len(keys):
        return True
    bits = BITS[keys.shape[1]]
    bias = (1 << (bits - 1)) if bias is None else bias
    return int(keys.min()) + bias >= 0 and int(keys.max()) + bias < (1 << bits)


def pack_keys(keys, bias: int = None) -> np.ndarray:
    """One int64 per 2-D or 3-D key; the order of packed keys is the lexicographic order of keys.

    bias (default 2^(bits−1), signed keys) is added to every coordinate first; bias 0 packs
    non-negative coordinates such as a grid's block indices."""
    keys = np.asarray(keys, np.int64)
    bits = BITS[keys.shape[1]]
    bias = (1 << (bits - 1)) if bias is None else bias
    if not fits(keys, bias):
        raise ValueError(f"keys beyond the {bits}-bit range of packing cannot be packed; got {keys.min()} … "
                         f"{keys.max()}")
    shifted = keys + bias
    packed = shifted[:, 0].copy()
    for axis in range(1, keys.shape[1]):
        packed = (packed << bits) | shifted[:, axis]
    return packed


def unpack_keys(packed, dim: int = 3, bias: int = None) -> np.ndarray:
    """Inverse of pack_keys (with the same bias)."""
    packed = np.asarray(packed, np.int64)
    bits = BITS[dim]
    bias = (1 << (bits - 1)) if bias is None else bias
    mask = (1 << bits) - 1
    axes = [(packed >> (bits * (dim - 1 - axis))) & mask for axis in range(dim)]
    return np.column_stack(axes).reshape(-1, dim) - bias


def unique_rows(keys):
    """(distinct rows sorted lexicographically, inverse) of an integer array (M, dim): a 1-D unique
    of packed keys where they fit, a row-wise unique otherwise."""
    keys = np.asarray(keys)
    if fits(keys):
        packed, inverse = np.unique(pack_keys(keys), return_inverse=True)
        return unpack_keys(packed, keys.shape[1]).astype(keys.dtype), inverse.reshape(-1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)


def row_groups(keys):
    """(key tuple, row indices) for each distinct row of an integer array (M, d), rows in input order."""
    keys = np.asarray(keys)
    if len(keys) == 0:
        return []
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(unique) + 1))
    return [(tuple(key), order[bounds[i]:bounds[i + 1]]) for i, key in enumerate(unique.tolist())]
