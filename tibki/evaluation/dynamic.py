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
  it does not, FP its ghost voxels (the swept voxels free at t that it calls OCCUPIED);
- the static scene: compare_maps (AUC, precision/recall, mIoU…) on the static voxels, and the
  occupied IoU there (OCCUPIED in the map against OCCUPIED in the truth).
"""
from dataclasses import dataclass

import numpy as np

from ..kernels.keys import pack_keys, unpack_keys
from .compare import compare_maps, on_keys
from .metrics import FREE, OCCUPIED, _ratio
from .truth import NO_TRUTH, VoxelTruth, world_truth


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
    scan times `times` (s), the regions swept over all of them."""
    keys = np.asarray(keys)
    times = [float(t) for t in times]
    truth = world_truth(world.at(times[-1]), keys, resolution)
    centers = (keys + 0.5) * resolution
    band = np.sqrt(3) / 2 * resolution
    touched, near = np.zeros(len(keys), bool), np.zeros(len(keys), bool)
    for t in times:
        distance, _ = world.movers_at(t).sdf(centers)
        touched |= distance <= band
        near |= distance <= resolution
    now, _ = world.movers_at(times[-1]).sdf(centers)
    static_free = world.static.sdf(centers)[0] > resolution
    return MotionTruth(truth, touched & static_free, (np.abs(now) <= band) & static_free, ~near)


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


def score_dynamic(maps: dict, world, resolution: float, times, baseline: str) -> dict:
    """Every metric of the module's docstring for maps (name → Scored) of a DynamicWorld at the last
    of the scan times; ghosts_removed against the map named `baseline`.

    Returns {"voxels": counts, "time": t, "static_scene": compare_maps on the static voxels, name: {ghosts,
    ghosts_removed, moving_iou (and its TP, FP, FN), static_auc, static_iou, static_miou}}.
    """
    packed = {name: pack_keys(s.keys) for name, s in maps.items()}
    union = np.unique(np.concatenate(list(packed.values())))
    motion = motion_truth(world, unpack_keys(union), resolution, times)
    static_truth = motion.static_truth()

    def truth_of(keys):  # compare_maps asks for the truth of (a subset of) the same union
        index = np.searchsorted(union, pack_keys(keys))
        return VoxelTruth(static_truth.state[index], static_truth.label[index])

    static = compare_maps(maps, truth_of)
    out = {"voxels": {"union": int(len(union)), "swept": int(motion.swept.sum()),
                      "swept_free": int(motion.swept_free.sum()), "moving_now": int(motion.moving_now.sum()),
                      "static": int(motion.static.sum()), "static_scored": static["voxels"]["scored"]},
           "time": float(times[-1]), "static_scene": static}
    ghosts = {}
    for name, scored_map in maps.items():
        _, state, _, _ = on_keys(scored_map, packed[name], union)
        ghosts[name] = ghost_voxels(state, motion.truth.state, motion.swept)
        scored_static = static_truth.state != NO_TRUTH
        out[name] = {"ghosts": int(ghosts[name].sum()),
                     **moving_iou(state, motion.moving_now, motion.swept_free),
                     "static_auc": static[name]["auc"],
                     "static_iou": occupied_iou(state[scored_static], static_truth.state[scored_static]),
                     "static_miou": static[name].get("miou", float("nan"))}
    for name in maps:
        out[name]["ghosts_removed"] = ghosts_removed(ghosts[baseline], ghosts[name]) if baseline in maps \
            else float("nan")
    return out
