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


def ball_pairs(points, resolution: float, reach: float, chunk: int = 20000):
    """Every (point, voxel) pair with the voxel's centre closer than reach to the point:
    (point indices (P,), voxel keys (P, dim) int64, distances (P,) float64)."""
    points = np.asarray(points, dtype=np.float64)
    dim = points.shape[1]
    span = int(np.ceil(reach / resolution)) + 1
    grid = np.stack(np.meshgrid(*[np.arange(-span, span + 1)] * dim, indexing="ij"), -1).reshape(-1, dim)
    index_parts, key_parts, distance_parts = [], [], []
    for start in range(0, len(points), chunk):
        p = points[start:start + chunk]
        keys = np.floor(p / resolution).astype(np.int64)[:, None, :] + grid[None, :, :]
        d = np.linalg.norm((keys + 0.5) * resolution - p[:, None, :], axis=2)
        near = d < reach
        index_parts.append(np.broadcast_to(np.arange(start, start + len(p))[:, None], near.shape)[near])
        key_parts.append(keys[near])
        distance_parts.append(d[near])
    if not key_parts:
        return np.empty(0, np.int64), np.empty((0, dim), np.int64), np.empty(0)
    return np.concatenate(index_parts), np.concatenate(key_parts), np.concatenate(distance_parts)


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
        index, all_keys, d = ball_pairs(points, resolution, ell, chunk)
        w = sparse_kernel_np(d, ell, sf2)
        hit = w > 0
        all_keys, all_labels, all_weights = all_keys[hit], labels[index[hit]], w[hit]
    if len(all_keys) == 0:
        return np.empty((0, dim), np.int64), np.zeros((0, num_class))
    unique, inverse = np.unique(all_keys, axis=0, return_inverse=True)
    counts = np.zeros((len(unique), num_class))
    np.add.at(counts, (inverse.reshape(-1), all_labels), all_weights)
    return unique, counts


def matern32_np(d, ell: float, sf2: float) -> np.ndarray:
    """Matérn-3/2 kernel σ·(1 + √3·d/ℓ)·exp(−√3·d/ℓ) in float64."""
    q = np.sqrt(3.0) * np.asarray(d, dtype=np.float64) / ell
    return sf2 * (1.0 + q) * np.exp(-q)


class OracleTemporalMap:
    """D-BKI's scene-flow model, forgetting and clamping as tibki defines them (tibki/models/), in
    float64 dictionaries keyed by voxel: α (observed mass) and f per class, scan by scan.

    step() takes a scan's training set (points, labels 0 … K−1, flow), as BKIMap.training_from_scan
    makes it, and does the prediction, the update with the last scan's propagated points, and the flow
    update; it knows no extent (keep the points well inside the map's)."""

    def __init__(self, config):
        self.config = config
        self.alpha, self.flow = {}, {}
        self.pending = None
        self.moving = np.zeros(config.num_class, bool)
        self.moving[list(config.moving_classes or [])] = True

    def step(self, points, labels, flow=None, forget_factor: float = None) -> None:
        """One scan: predict, update, flow (forget_factor overrides the per-scan forgetting factor)."""
        cfg, K = self.config, self.config.num_class
        points, labels = np.asarray(points, np.float64), np.asarray(labels, np.int64)
        factor = forget_factor if forget_factor is not None else (
            0.5 ** (1.0 / cfg.forget_half_life) if cfg.forget_half_life > 0 else 1.0)
        for key in self.alpha:
            self.alpha[key] *= factor
        for key, f in self.flow.items():
            if key in self.alpha:
                self.alpha[key] *= np.exp(-f ** 2)
        train_points, train_labels = points, labels
        propagated, self.pending = self.pending, None
        if propagated is not None:
            train_points = np.concatenate([points, propagated[0]])
            train_labels = np.concatenate([labels, propagated[1]])
        keys, counts = oracle_counts(train_points, train_labels, cfg.resolution, cfg.ell, cfg.sf2, K)
        for key, row in zip(map(tuple, keys), counts):
            self.alpha[key] = self.alpha.get(key, np.zeros(K)) + row
        if cfg.spatiotemporal:
            self._update_flow(points, labels, np.asarray(flow, np.float64), propagated)
        if cfg.max_mass > 0:
            for key, row in self.alpha.items():
                if row.sum() > cfg.max_mass:
                    self.alpha[key] = row * (cfg.max_mass / row.sum())

    def _update_flow(self, points, labels, flow, propagated=None) -> None:
        """The flow step: the speeds of this scan's moving points and of the propagated ones smoothed into
        every voxel they reach, each voxel's flow relaxed by γ; this scan's moving points moved on."""
        cfg, K = self.config, self.config.num_class
        moving = (labels > 0) & self.moving[labels]
        sums, numbers = {}, {}
        p, c, v = points[moving], labels[moving], flow[moving]
        if propagated is not None:
            p = np.concatenate([p, np.asarray(propagated[0], np.float64)])
            c = np.concatenate([c, np.asarray(propagated[1], np.int64)])
            v = np.concatenate([v, np.asarray(propagated[2], np.float64)])
        if len(p):
            speed = np.linalg.norm(v, axis=1)
            index, keys, d = ball_pairs(p, cfg.resolution, cfg.flow_reach_m)
            weights = matern32_np(d, cfg.flow_ell, cfg.flow_sf2) * speed[index]
            for i, key, w in zip(index, map(tuple, keys), weights):
                classes = (c[i], 0) if self.moving[0] else (c[i],)
                for k in classes:
                    sums.setdefault(key, np.zeros(K))[k] += w
                    numbers.setdefault(key, np.zeros(K))[k] += 1
        if cfg.propagate and moving.any():  # only what was seen moves on
            seen, seen_flow = points[moving], flow[moving]
            self.pending = ((seen + seen_flow).astype(np.float32).astype(np.float64), labels[moving],
                            seen_flow.astype(np.float32))
        for key in set(self.flow) | set(sums):
            s, n = sums.get(key, np.zeros(K)), numbers.get(key, np.zeros(K))
            speed = np.where(n > 0, s / np.maximum(n, 1), 0.0)
            free_speed = speed[0] if self.moving[0] else 0.0
            target = np.where(self.moving & (np.arange(K) > 0), speed, free_speed)
            f = cfg.flow_gamma * target + (1 - cfg.flow_gamma) * self.flow.get(key, np.zeros(K))
            if not cfg.free_sample:
                f[0] = 0.0
            self.flow[key] = f

    def tables(self):
        """(keys (M, dim), α (M, K), f (M, K)) of the voxels with mass, keys sorted."""
        keys = sorted(k for k, row in self.alpha.items() if row.sum() > 0)
        K = self.config.num_class
        alpha = np.array([self.alpha[k] for k in keys]).reshape(-1, K)
        flow = np.array([self.flow.get(k, np.zeros(K)) for k in keys]).reshape(-1, K)
        return np.array(keys, np.int64).reshape(-1, self.config.dim), alpha, flow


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
