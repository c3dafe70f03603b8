"""Maps side by side on one voxel set: the union of their observed voxels, missing ones scored 0.5.

Each map becomes a `Scored` table (keys, occupancy probability, state, class). compare_maps
puts them on the union of their keys, takes the truth there, keeps the scored voxels and
computes every metric for every map on that same set.
"""
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..kernels.keys import pack_keys, unpack_keys
from .metrics import OCCUPIED, UNKNOWN, class_iou, coverage, roc_auc, roc_curve, state_precision_recall

@dataclass
class Scored:
    """A map's observed voxels: keys (M, 3), prob, state (FREE/OCCUPIED/UNKNOWN), class label,
    num_class, and the variance of prob where the map has one."""

    keys: np.ndarray
    prob: np.ndarray
    state: np.ndarray
    label: np.ndarray
    num_class: int = 2
    var: Optional[np.ndarray] = None


def scored_bki(bki_map) -> Scored:
    """A tibki map's observed voxels."""
    table = bki_map.extract()
    return Scored(table.keys.astype(np.int64), table.prob.astype(np.float64), table.state.astype(np.int8),
                  table.label.astype(np.int32), bki_map.num_class, table.var.astype(np.float64))


def union_of(packed_arrays) -> np.ndarray:
    """Sorted distinct values of the int64 arrays together (np.unique, by sorting: numpy 2.4's
    np.unique of int64 hashes and is 100× slower on millions of keys)."""
    values = np.sort(np.concatenate(list(packed_arrays)))
    return values[np.r_[True, values[1:] != values[:-1]]] if len(values) else values


def on_keys(scored: Scored, own_packed, packed_keys):
    """(prob, state, label, found) of the map at the given packed keys (own_packed: its own keys,
    packed); voxels it lacks get prob 0.5, UNKNOWN, class 0 and found False."""
    n = len(packed_keys)
    if len(own_packed) == 0:
        return np.full(n, 0.5), np.full(n, UNKNOWN, np.int8), np.zeros(n, np.int32), np.zeros(n, bool)
    order = np.argsort(own_packed)
    index = order[np.minimum(np.searchsorted(own_packed[order], packed_keys), len(own_packed) - 1)]
    found = own_packed[index] == packed_keys
    return (np.where(found, scored.prob[index], 0.5), np.where(found, scored.state[index], UNKNOWN).astype(np.int8),
            np.where(found, scored.label[index], 0).astype(np.int32), found)


def compare_maps(maps: dict, truth_of, roc_points: int = 200) -> dict:
    """Metrics of every map on the scored voxels of the union of their observed voxels.

    maps: name → Scored; truth_of(keys) → VoxelTruth at those keys. Returns
    {"voxels": {...}, name: {auc, roc, free/occupied precision and recall, coverage,
    occupied voxels, and for semantic maps per-class IoU and mIoU}}. auc_common is the AUC on
    the voxels every map observed: accuracy where all have evidence, apart from coverage.
    """
    packed = {name: pack_keys(s.keys) for name, s in maps.items()}
    union = union_of(packed.values())
    truth = truth_of(unpack_keys(union))
    scored = truth.scored
    union, truth_state, truth_label = union[scored], truth.state[scored], truth.label[scored]
    occupied_truth = truth_state == OCCUPIED
    out = {"voxels": {"union": int(len(scored)), "scored": int(scored.sum()),
                      "occupied": int(occupied_truth.sum()), "free": int((~occupied_truth).sum())}}
    placed = {name: on_keys(scored_map, packed[name], union) for name, scored_map in maps.items()}
    common = np.logical_and.reduce([found for *_, found in placed.values()])
    out["voxels"]["common"] = int(common.sum())
    both = occupied_truth[common].any() and not occupied_truth[common].all()
    for name, scored_map in maps.items():
        prob, state, label, _ = placed[name]
        fpr, tpr, _ = roc_curve(prob, occupied_truth)
        pick = np.unique(np.linspace(0, len(fpr) - 1, min(roc_points, len(fpr))).astype(int))
        metrics = {"auc": roc_auc(prob, occupied_truth),
                   "auc_common": roc_auc(prob[common], occupied_truth[common]) if both else float("nan"),
                   "roc": [fpr[pick].tolist(), tpr[pick].tolist()],
                   **state_precision_recall(state, truth_state), "coverage": coverage(state),
                   "observed_voxels": int(len(scored_map.keys)),
                   "occupied_voxels": int(np.sum(scored_map.state == OCCUPIED))}
        if scored_map.num_class > 2:
            predicted = np.where(state == OCCUPIED, label, 0)
            # free (class 0) is a class of its own here: occupied predictions on free truth count against
            # their class; the mean runs over the surface classes
            iou = class_iou(predicted, np.where(occupied_truth, truth_label, 0), scored_map.num_class, ignore=(),
                            mean_classes=range(1, scored_map.num_class))
            metrics.update(class_iou=iou["iou"], miou=iou["miou"])
        out[name] = metrics
    return out
