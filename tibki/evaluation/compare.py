"""Maps side by side on one voxel set: the union of their observed voxels, missing ones scored 0.5.

Each map becomes a `Scored` table (keys, occupancy probability, state, class). compare_maps
puts them on the union of their keys, takes the truth there, keeps the scored voxels and
computes every metric for every map on that same set.
"""
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..keys import pack_keys, unpack_keys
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


def on_keys(scored: Scored, packed_keys):
    """(the map's values at the given packed keys, mask of the keys it has); voxels it lacks get
    prob 0.5, UNKNOWN, class 0."""
    own = pack_keys(scored.keys)
    order = np.argsort(own)
    position = np.searchsorted(own[order], packed_keys)
    position = np.minimum(position, max(len(own) - 1, 0))
    found = own[order][position] == packed_keys if len(own) else np.zeros(len(packed_keys), bool)
    index = order[position]
    prob = np.where(found, scored.prob[index] if len(own) else 0.5, 0.5)
    state = np.where(found, scored.state[index] if len(own) else UNKNOWN, UNKNOWN).astype(np.int8)
    label = np.where(found, scored.label[index] if len(own) else 0, 0).astype(np.int32)
    return Scored(unpack_keys(packed_keys), prob, state, label, scored.num_class), found


def compare_maps(maps: dict, truth_of, roc_points: int = 200) -> dict:
    """Metrics of every map on the scored voxels of the union of their observed voxels.

    maps: name → Scored; truth_of(keys) → VoxelTruth at those keys. Returns
    {"voxels": {...}, name: {auc, roc, free/occupied precision and recall, coverage,
    occupied voxels, and for semantic maps per-class IoU and mIoU}}. auc_common is the AUC on
    the voxels every map observed: accuracy where all have evidence, apart from coverage.
    """
    union = np.unique(np.concatenate([pack_keys(s.keys) for s in maps.values()]))
    truth = truth_of(unpack_keys(union))
    scored = truth.scored
    union, truth_state, truth_label = union[scored], truth.state[scored], truth.label[scored]
    occupied_truth = truth_state == OCCUPIED
    out = {"voxels": {"union": int(len(scored)), "scored": int(scored.sum()),
                      "occupied": int(occupied_truth.sum()), "free": int((~occupied_truth).sum())}}
    placed = {name: on_keys(scored_map, union) for name, scored_map in maps.items()}
    common = np.logical_and.reduce([found for _, found in placed.values()])
    out["voxels"]["common"] = int(common.sum())
    for name, scored_map in maps.items():
        values = placed[name][0]
        fpr, tpr, _ = roc_curve(values.prob, occupied_truth)
        both = occupied_truth[common].any() and not occupied_truth[common].all()
        pick = np.unique(np.linspace(0, len(fpr) - 1, min(roc_points, len(fpr))).astype(int))
        metrics = {"auc": roc_auc(values.prob, occupied_truth),
                   "auc_common": roc_auc(values.prob[common], occupied_truth[common]) if both else float("nan"),
                   "roc": [fpr[pick].tolist(), tpr[pick].tolist()],
                   **state_precision_recall(values.state, truth_state), "coverage": coverage(values.state),
                   "observed_voxels": int(len(scored_map.keys)),
                   "occupied_voxels": int(np.sum(scored_map.state == OCCUPIED))}
        if scored_map.num_class > 2:
            predicted = np.where(values.state == OCCUPIED, values.label, 0)
            # free (class 0) is a class of its own here: occupied predictions on free truth count against
            # their class; the mean runs over the surface classes
            iou = class_iou(predicted, np.where(occupied_truth, truth_label, 0), scored_map.num_class, ignore=(),
                            mean_classes=range(1, scored_map.num_class))
            metrics.update(class_iou=iou["iou"], miou=iou["miou"])
        out[name] = metrics
    return out
