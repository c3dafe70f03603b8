"""Map quality in a world that moves, at the last scan time t: ghosts, the moving objects, the static scene.

The truth comes from the exact geometry at every scan time (a DynamicWorld, tibki.sim.moving),
with world_truth's voxel rule (b = √3/2 · resolution, half a voxel diagonal):
- the truth at t: world_truth of the world at t;
- swept: voxels whose centre a moving object held or came within b of (its signed distance ≤ b)
  at some scan time up to t, where the static scene alone is free (signed distance > one voxel):
  the voxels moving objects have passed through, without the road and walls they touch;
- moving now: swept voxels within b of a moving object's surface at t (the truth there is
  OCCUPIED, a moving class); swept voxels that are FREE at t are where a moving object has been;
- static: voxels no moving object came within one voxel of at any scan time (the truth there is
  the static scene's).

The metrics (each map on the union of the voxels the maps hold; a voxel a map lacks is not
occupied in it):
- ghost voxels: OCCUPIED in the map, FREE in the truth at t, swept (a moving object was there at
  an earlier scan time); ghosts_removed: the share of the baseline map's ghost voxels that a map
  does not call OCCUPIED;
- moving IoU: TP / (TP + FP + FN) with TP the moving-now voxels the map calls OCCUPIED, FN those
  it does not, FP its ghost voxels (the swept voxels free at t that it calls OCCUPIED); the demo
  counts only the moving-now voxels that hold a point of the last scan (what the sensor sees of
  the moving objects at t);
- the static scene: compare_maps (AUC, precision/recall, class IoU…) on the static voxels, the
  occupied IoU there (OCCUPIED in the map against OCCUPIED in the truth), and the mean class IoU
  over the classes the static scene's occupied truth holds.
"""
from dataclasses import dataclass

import numpy as np

from ..kernels.keys import pack_keys, unpack_keys
from .compare import compare_maps, on_keys, union_of
from .metrics import FREE, OCCUPIED, _ratio
from .truth import NO_TRUTH, VoxelTruth, truth_of_distances


@dataclass
class MotionTruth:
    """Truth of voxels in a moving world at time t (see the module's docstring): the truth at t, and
    the masks swept, moving_now and static."""

    truth: VoxelTruth
    swept: np.ndarray
    moving_now: np.ndarray
    static: np.ndarray

    @property
    def swept_free(self) -> np.ndarray:
        """Swept voxels that are free at t: where a moving object was and is no more."""
        return self.swept & (self.truth.state == FREE)

    def static_truth(self) -> VoxelTruth:
        """The truth at t on the static voxels, NO_TRUTH elsewhere."""
        return VoxelTruth(np.where(self.static, self.truth.state, NO_TRUTH).astype(np.int8),
                          np.where(self.static, self.truth.label, 0).astype(np.int32))


def motion_truth(world, keys, resolution: float, times) -> MotionTruth:
    """MotionTruth of the voxels with integer keys (M, 3) of a DynamicWorld, at the last of the
    scan times `times` (s), the regions swept over all of them.

    The truth at t equals world_truth of world.at(t). It is computed from distances to the static
    primitives and to each mover at each time, each only at the centres within one voxel of the
    primitive's bounding box (see _distances_near): no voxel's truth or region depends on a
    primitive farther than one voxel from its centre.
    """
    keys = np.asarray(keys)
    times = [float(t) for t in times]
    centers = (keys + 0.5) * resolution
    band = np.sqrt(3) / 2 * resolution
    index = _BoxIndex(centers)
    static_sdf, static_label = _distances_near(world.static.primitives, centers, resolution, index)
    touched, near = np.zeros(len(keys), bool), np.zeros(len(keys), bool)
    for t in times:
        distance, label = _distances_near([m.at(t) for m in world.movers], centers, resolution, index)
        touched |= distance <= band
        near |= distance <= resolution
    now_sdf, now_label = distance, label  # at t = times[-1]
    # the nearest surface: static first where as near (world.at(t) lists the static primitives first)
    nearest_label = np.where(np.abs(static_sdf) <= np.abs(now_sdf), static_label, now_label)
    truth = truth_of_distances(np.minimum(static_sdf, now_sdf), nearest_label, resolution)
    static_free = static_sdf > resolution
    return MotionTruth(truth, touched & static_free, (np.abs(now_sdf) <= band) & static_free, ~near)


def _distances_near(primitives, centers, reach: float, index=None):
    """(signed distance to the union of the primitives, class of the nearest surface) at every centre,
    computed only where a primitive's bounding box widened by `reach` holds the centre (inf and
    class 0 where none does). Exact wherever the union's distance is at most `reach`, and every
    primitive within `reach` of a centre is counted for its nearest surface (the first of equals).
    index: a _BoxIndex of the centres, to reuse."""
    index = index or _BoxIndex(centers)
    sdf, label = np.full(len(centers), np.inf), np.zeros(len(centers), np.int32)
    nearest = np.full(len(centers), np.inf)
    for primitive in primitives:
        close = index.within(*primitive.bounding_box(reach))
        distance = primitive.sdf(centers[close])
        sdf[close] = np.minimum(sdf[close], distance)
        closer = np.abs(distance) < nearest[close]
        nearest[close[closer]], label[close[closer]] = np.abs(distance[closer]), primitive.label
    return sdf, label


class _BoxIndex:
    """Points sorted by x, to find those inside axis-aligned boxes without a pass over all of them."""

    def __init__(self, points):
        self.order = np.argsort(points[:, 0], kind="stable")
        self.sorted = np.ascontiguousarray(points[self.order])
        self.x = np.ascontiguousarray(self.sorted[:, 0])

    def within(self, lo, hi) -> np.ndarray:
        """Indices (into the points given) of the points with lo ≤ p ≤ hi in every coordinate."""
        start, stop = np.searchsorted(self.x, lo[0], side="left"), np.searchsorted(self.x, hi[0], side="right")
        part = self.sorted[start:stop]
        inside = np.ones(len(part), bool)
        for axis in range(1, part.shape[1]):
            inside &= (part[:, axis] >= lo[axis]) & (part[:, axis] <= hi[axis])
        return self.order[start:stop][inside]


def ghost_voxels(state, truth_state, swept) -> np.ndarray:
    """Mask of ghost voxels: OCCUPIED in the map, FREE in the truth at t, and swept by a moving object."""
    return (np.asarray(state) == OCCUPIED) & (np.asarray(truth_state) == FREE) & np.asarray(swept, bool)


def ghosts_removed(baseline_ghosts, ghosts) -> float:
    """Share of the baseline's ghost voxels that are not ghosts of the other map (same voxels); NaN
    when the baseline has none."""
    baseline_ghosts, ghosts = np.asarray(baseline_ghosts, bool), np.asarray(ghosts, bool)
    return _ratio(np.sum(baseline_ghosts & ~ghosts), np.sum(baseline_ghosts))


def moving_iou(state, moving_now, swept_free) -> dict:
    """IoU of the moving objects at their current place: TP = moving_now ∧ OCCUPIED, FN = moving_now
    ∧ not OCCUPIED, FP = swept_free ∧ OCCUPIED (ghosts); NaN when TP + FP + FN is 0."""
    occupied = np.asarray(state) == OCCUPIED
    moving_now, swept_free = np.asarray(moving_now, bool), np.asarray(swept_free, bool)
    tp, fn, fp = (int(np.sum(m)) for m in (occupied & moving_now, ~occupied & moving_now, occupied & swept_free))
    return {"moving_iou": _ratio(tp, tp + fp + fn), "moving_tp": tp, "moving_fp": fp, "moving_fn": fn}


def occupied_iou(state, truth_state) -> float:
    """IoU of the OCCUPIED state against OCCUPIED truth, over the voxels given (unscored truth left out):
    TP / (TP + FP + FN), FP the occupied calls on free truth, FN the occupied truth not called occupied."""
    state, truth_state = np.asarray(state), np.asarray(truth_state)
    occupied, truth_occupied = state == OCCUPIED, truth_state == OCCUPIED
    tp = np.sum(occupied & truth_occupied)
    return _ratio(tp, tp + np.sum(occupied & (truth_state == FREE)) + np.sum(~occupied & truth_occupied))


def score_dynamic(maps: dict, world, resolution: float, times, baseline: str, seen_now=None) -> dict:
    """Every metric of the module's docstring for maps (name → Scored) of a DynamicWorld at the last
    of the scan times; ghosts_removed against the map named `baseline`. seen_now: the last scan's
    world-frame points; when given, the moving-now voxels are only those holding one of them (the
    part of the moving objects the sensor sees at t: no map can know the rest).

    Returns {"voxels": counts, "time": t, "static_scene": compare_maps on the static voxels, name: {ghosts,
    ghosts_removed, moving_iou (and its TP, FP, FN), static_auc, static_iou, static_miou}}; static_miou
    is the mean class IoU over the classes of the static scene's occupied truth (NaN for occupancy maps).
    """
    packed = {name: pack_keys(s.keys) for name, s in maps.items()}
    union = union_of(packed.values())
    motion = motion_truth(world, unpack_keys(union), resolution, times)
    moving_now = motion.moving_now
    if seen_now is not None:
        seen = union_of([pack_keys(np.floor(np.asarray(seen_now, np.float64)[:, :3] / resolution).astype(np.int64))])
        index = np.minimum(np.searchsorted(seen, union), len(seen) - 1)
        moving_now = moving_now & (seen[index] == union)
    static_truth = motion.static_truth()
    scored_static = static_truth.state != NO_TRUTH

    def truth_of(keys):  # compare_maps asks for the truth of (a subset of) the same union
        index = np.searchsorted(union, pack_keys(keys))
        return VoxelTruth(static_truth.state[index], static_truth.label[index])

    static = compare_maps(maps, truth_of)
    static_classes = np.flatnonzero(np.bincount(static_truth.label[static_truth.state == OCCUPIED]))
    static_classes = static_classes[static_classes > 0]
    out = {"voxels": {"union": int(len(union)), "swept": int(motion.swept.sum()),
                      "swept_free": int(motion.swept_free.sum()), "moving_now": int(moving_now.sum()),
                      "static": int(motion.static.sum()), "static_scored": static["voxels"]["scored"]},
           "time": float(times[-1]), "static_classes": static_classes.tolist(), "static_scene": static}
    ghosts = {}
    for name, scored_map in maps.items():
        _, state, _, _ = on_keys(scored_map, packed[name], union)
        ghosts[name] = ghost_voxels(state, motion.truth.state, motion.swept)
        class_iou = np.asarray(static[name].get("class_iou", [np.nan] * (static_classes.max(initial=0) + 1)))
        out[name] = {"ghosts": int(ghosts[name].sum()),
                     **moving_iou(state, moving_now, motion.swept_free),
                     "static_auc": static[name]["auc"],
                     "static_iou": occupied_iou(state[scored_static], static_truth.state[scored_static]),
                     "static_miou": _nanmean(class_iou[static_classes])}
    for name in maps:
        out[name]["ghosts_removed"] = ghosts_removed(ghosts[baseline], ghosts[name]) if baseline in maps \
            else float("nan")
    return out


def _nanmean(values) -> float:
    values = np.asarray(values, np.float64)
    return float(np.nanmean(values)) if np.any(np.isfinite(values)) else float("nan")
