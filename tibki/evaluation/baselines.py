"""The standard OctoMap baseline (pyoctomap): fuse scans, then read its leaves as voxels."""
import time

import numpy as np

from .compare import Scored
from .metrics import FREE, OCCUPIED


def octomap_from_scans(scans, resolution: float, max_range: float = -1.0):
    """(OcTree, seconds) fused with insertPointCloud from world-frame Scan records, OctoMap's defaults."""
    import pyoctomap

    tree = pyoctomap.OcTree(resolution)
    start = time.perf_counter()
    for scan in scans:
        tree.insertPointCloud(np.asarray(scan.points, np.float64), np.asarray(scan.origin, np.float64),
                              float(max_range))
    return tree, time.perf_counter() - start


def scored_octomap(tree) -> Scored:
    """Every voxel of an OcTree's leaves (pruned leaves expanded to voxels) with its probability;
    OctoMap has no unknown state for what it has seen: occupied above its threshold, else free."""
    resolution = tree.getResolution()
    centers, sizes, probs = [], [], []
    for leaf in tree.begin_leafs():
        centers.append(leaf.getCoordinate())
        sizes.append(leaf.getSize())
        probs.append(leaf.current_node.getOccupancy())
    if not centers:
        return Scored(np.zeros((0, 3), np.int64), np.zeros(0), np.zeros(0, np.int8), np.zeros(0, np.int32))
    centers, probs = np.asarray(centers, np.float64), np.asarray(probs, np.float64)
    steps = np.rint(np.asarray(sizes) / resolution).astype(np.int64)
    keys, prob = [], []
    for step in np.unique(steps):
        pick = steps == step
        lo = np.floor((centers[pick] - step * resolution / 2) / resolution + 0.5).astype(np.int64)
        offsets = np.stack(np.meshgrid(*[np.arange(step)] * 3, indexing="ij"), -1).reshape(-1, 3)
        keys.append((lo[:, None, :] + offsets[None]).reshape(-1, 3))
        prob.append(np.repeat(probs[pick], len(offsets)))
    keys, prob = np.concatenate(keys), np.concatenate(prob)
    state = np.where(prob > tree.getOccupancyThres(), OCCUPIED, FREE).astype(np.int8)
    return Scored(keys, prob, state, state.astype(np.int32), 2)
