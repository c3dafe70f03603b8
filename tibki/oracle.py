"""A float64 numpy implementation of the BKI equations: the reference the engine is tested against.

Straightforward and slow on purpose: every training point enumerates the voxel cube
around it, keeps centres with d < ℓ and adds σ0·k(d) with np.add.at. Shares no code
with the Taichi kernels.
"""
import numpy as np


def sparse_kernel_np(d, ell: float, sf2: float) -> np.ndarray:
    """Melkumyan–Ramos sparse kernel in float64 (closed form), 0 for d ≥ ℓ."""
    x = np.asarray(d, dtype=np.float64) / ell
    k = (2.0 + np.cos(2 * np.pi * x)) / 3.0 * (1.0 - x) + np.sin(2 * np.pi * x) / (2 * np.pi)
    return np.where(x < 1.0, sf2 * np.maximum(k, 0.0), 0.0)


def oracle_counts(points, labels, resolution: float, ell: float, sf2: float, num_class: int,
                  kernel: str = "sparse", chunk: int = 20000):
    """Kernel mass per voxel: (keys (M, dim) int64 sorted, counts (M, K) float64)."""
    points = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    dim = points.shape[1]
    if kernel == "counting":
        all_keys = np.floor(points / resolution).astype(np.int64)
        all_labels, all_weights = labels, np.ones(len(points))
    else:
        reach = int(np.ceil(ell / resolution)) + 1
        grid = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * dim, indexing="ij"), -1).reshape(-1, dim)
        key_parts, label_parts, weight_parts = [], [], []
        for start in range(0, len(points), chunk):
            p = points[start:start + chunk]
            home = np.floor(p / resolution).astype(np.int64)
            keys = home[:, None, :] + grid[None, :, :]
            d = np.linalg.norm((keys + 0.5) * resolution - p[:, None, :], axis=2)
            w = sparse_kernel_np(d, ell, sf2)
            hit = (d < ell) & (w > 0)
            key_parts.append(keys[hit])
            label_parts.append(np.broadcast_to(labels[start:start + chunk, None], hit.shape)[hit])
            weight_parts.append(w[hit])
        all_keys = np.concatenate(key_parts) if key_parts else np.empty((0, dim), np.int64)
        all_labels = np.concatenate(label_parts) if label_parts else np.empty(0, np.int64)
        all_weights = np.concatenate(weight_parts) if weight_parts else np.empty(0)
    unique, inverse = np.unique(all_keys, axis=0, return_inverse=True)
    counts = np.zeros((len(unique), num_class))
    np.add.at(counts, (inverse.reshape(-1), all_labels), all_weights)
    return unique, counts


def oracle_posterior(counts, priors, free_thresh: float, occupied_thresh: float, var_thresh: float,
                     state_rule: str = "thresholds") -> dict:
    """Dirichlet posterior of rows of counts: prob, var, state (0 free, 1 occupied, 2 unknown), label, …

    state_rule: "thresholds" (BGKOctoMap) or "largest_alpha" (semantic BKI), as MapConfig.state_rule."""
    alpha = np.asarray(counts, dtype=np.float64) + np.asarray(priors, dtype=np.float64)
    total = alpha.sum(axis=1)
    prob = 1.0 - alpha[:, 0] / total
    var = alpha[:, 0] * (total - alpha[:, 0]) / (total ** 2 * (total + 1))
    label = np.argmax(alpha, axis=1)
    best = alpha[np.arange(len(alpha)), label]
    label_var = best * (total - best) / (total ** 2 * (total + 1))
    state = np.full(len(alpha), 2, np.uint8)
    if state_rule == "largest_alpha":
        known = (np.asarray(counts).sum(axis=1) > 0) & (label_var < var_thresh)
        state[known] = np.where(label[known] == 0, 0, 1)
    elif state_rule == "thresholds":
        state[(prob < free_thresh) & (var < var_thresh)] = 0
        state[(prob > occupied_thresh) & (var < var_thresh)] = 1
    else:
        raise ValueError(f"unknown state rule {state_rule!r}")
    return dict(prob=prob, var=var, state=state, label=label, label_prob=best / total, label_var=label_var)


def oracle_continuous(queries, points, labels, ell: float, sf2: float, num_class: int) -> np.ndarray:
    """Kernel mass (Q, K) at arbitrary query points, by brute force over all training points."""
    queries = np.asarray(queries, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    mass = np.zeros((len(queries), num_class))
    onehot = np.eye(num_class)[np.asarray(labels)]
    for start in range(0, len(queries), 512):
        d = np.linalg.norm(queries[start:start + 512, None, :] - points[None, :, :], axis=2)
        mass[start:start + 512] = sparse_kernel_np(d, ell, sf2) @ onehot
    return mass
