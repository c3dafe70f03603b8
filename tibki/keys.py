"""Integer voxel keys packed into one int64 each, for sorting, matching and summing in numpy."""
import numpy as np

BITS = {2: 31, 3: 21}  # bits per axis: keys within ±2^(bits−1) voxels (±105 km at 0.1 m in 3-D)


def fits(keys) -> bool:
    """Whether pack_keys can hold these keys."""
    keys = np.asarray(keys)
    half = 1 << (BITS[keys.shape[1]] - 1)
    return not len(keys) or (int(keys.min()) >= -half and int(keys.max()) < half)


def pack_keys(keys) -> np.ndarray:
    """One int64 per 2-D or 3-D key; the order of packed keys is the lexicographic order of keys."""
    keys = np.asarray(keys, np.int64)
    bits = BITS[keys.shape[1]]
    if not fits(keys):
        raise ValueError(f"voxel keys beyond ±2^{bits - 1} cannot be packed; got {keys.min()} … {keys.max()}")
    shifted = keys + (1 << (bits - 1))
    packed = shifted[:, 0]
    for axis in range(1, keys.shape[1]):
        packed = (packed << bits) | shifted[:, axis]
    return packed


def unpack_keys(packed, dim: int = 3) -> np.ndarray:
    """Inverse of pack_keys."""
    packed = np.asarray(packed, np.int64)
    bits = BITS[dim]
    mask = (1 << bits) - 1
    axes = [(packed >> (bits * (dim - 1 - axis))) & mask for axis in range(dim)]
    return np.column_stack(axes) - (1 << (bits - 1))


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
