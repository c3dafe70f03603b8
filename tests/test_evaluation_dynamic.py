"""Metrics of maps in a world that moves, on hand-worked cases: the truth's regions, ghosts, moving IoU, static IoU."""
import math

import numpy as np
import pytest

from tibki.evaluation import NO_TRUTH, Scored
from tibki.evaluation.dynamic import (ghost_voxels, ghosts_removed, motion_truth, moving_iou, occupied_iou,
                                      score_dynamic)
from tibki.evaluation.metrics import FREE, OCCUPIED, UNKNOWN
from tibki.sim import CAR, DynamicWorld, Mover, Primitive, World, straight
from tibki.sim.world import GROUND, WALL

O, F, U = OCCUPIED, FREE, UNKNOWN


def test_ghost_voxels_by_hand():
    state = [O, O, F, O, U]
    truth = [F, F, F, O, F]
    swept = [True, False, True, True, True]
    # only the first: occupied, free now, and a moving object was there (the second was never swept)
    assert ghost_voxels(state, truth, swept).tolist() == [True, False, False, False, False]


def test_ghosts_removed_is_the_share_of_the_baselines_ghosts_gone():
    assert ghosts_removed([True, True, True, False], [False, True, False, True]) == pytest.approx(2 / 3)
    assert math.isnan(ghosts_removed([False, False], [True, False]))


def test_moving_iou_by_hand():
    state = [O, O, F, O, U, O]
    moving_now = [True, True, True, False, False, False]
    swept_free = [False, False, False, True, True, False]
    # TP: 0, 1; FN: 2; FP: 3 (4 is not called occupied; 5 is occupied but outside the swept region)
    assert moving_iou(state, moving_now, swept_free) == {"moving_iou": 0.5, "moving_tp": 2, "moving_fp": 1,
                                                         "moving_fn": 1}
    assert math.isnan(moving_iou([O], [False], [False])["moving_iou"])


def test_occupied_iou_by_hand():
    state = [O, O, F, U, O, O]
    truth = [O, F, O, O, F, NO_TRUTH]
    # TP 1 (0); FP 2 (1, 4); FN 2 (2, 3); the unscored last voxel counts nowhere
    assert occupied_iou(state, truth) == pytest.approx(1 / 5)


@pytest.fixture(scope="module")
def moving_cube():
    """Ground (top z = 0) and a 1 m cube floating on z ∈ [0.5, 1.5], moving 1 m along x per second from
    x ∈ [1.5, 2.5] at t = 0 to [2.5, 3.5] at t = 1."""
    ground = Primitive("box", (0.0, 0.0, -0.5), (40.0, 40.0, 1.0), GROUND)
    cube = Mover(Primitive("box", (0, 0, 0), (1.0, 1.0, 1.0), CAR), straight((2.0, 0.0, 1.0), (1.0, 0.0, 0.0)))
    return DynamicWorld(World([ground], 20.0), [cube], scan_period=1.0)


# voxels of 0.25 m (half diagonal b = 0.2165 m); centres (k + ½)·0.25; y key 0 → 0.125, z key 4 → 1.125
VOXELS = {"A": (5, 0, 4),    # x 1.375: 0.125 m before the cube's old face; 1.125 m from it at t = 1
          "B": (14, 0, 4),   # x 3.625: 0.125 m past the new face
          "C": (9, 0, 4),    # x 2.375: 0.125 m inside the old cube, 0.125 m before the new one
          "D": (11, 0, 4),   # x 2.875: 0.375 m from the old cube, 0.375 m deep inside the new one
          "E": (30, 0, 4),   # x 7.625: far from everything
          "F": (9, 0, 0)}    # z 0.125: the road under the cube (0.375 m below it)


def test_motion_truth_regions_by_hand(moving_cube):
    keys = np.array(list(VOXELS.values()))
    motion = motion_truth(moving_cube, keys, 0.25, [0.0, 1.0])
    assert motion.truth.state.tolist() == [F, O, O, NO_TRUTH, F, O]
    assert motion.truth.label.tolist() == [0, CAR, CAR, 0, 0, GROUND]
    assert motion.swept.tolist() == [True, True, True, True, False, False]  # F: the road is no moving object's
    assert motion.swept_free.tolist() == [True, False, False, False, False, False]
    assert motion.moving_now.tolist() == [False, True, True, False, False, False]
    assert motion.static.tolist() == [False, False, False, False, True, True]
    static = motion.static_truth()
    assert static.state.tolist() == [NO_TRUTH] * 4 + [F, O]


def test_score_dynamic_by_hand(moving_cube):
    def scored(occupied, free):
        keys = np.array([VOXELS[v] for v in occupied + free])
        prob = np.r_[np.full(len(occupied), 0.9), np.full(len(free), 0.1)]
        state = np.r_[np.full(len(occupied), O), np.full(len(free), F)].astype(np.int8)
        return Scored(keys, prob, state, (state == O).astype(np.int32))

    maps = {"static": scored(["A", "B", "F"], ["E"]),        # keeps the cube's old place: a ghost at A, misses C
            "moving": scored(["B", "C", "F"], ["A", "E"])}
    results = score_dynamic(maps, moving_cube, 0.25, [0.0, 1.0], baseline="static")
    assert results["voxels"] == {"union": 5, "swept": 3, "swept_free": 1, "moving_now": 2, "static": 2,
                                 "static_scored": 2}
    static, moving = results["static"], results["moving"]
    assert static["ghosts"] == 1 and moving["ghosts"] == 0
    assert static["ghosts_removed"] == 0.0 and moving["ghosts_removed"] == 1.0
    assert static["moving_iou"] == pytest.approx(1 / 3) and moving["moving_iou"] == 1.0  # B; B, C
    assert (static["moving_tp"], static["moving_fp"], static["moving_fn"]) == (1, 1, 1)
    # the static scene: E free, F occupied, both right in both maps
    assert static["static_auc"] == moving["static_auc"] == 1.0
    assert static["static_iou"] == moving["static_iou"] == 1.0
    assert math.isnan(static["static_miou"])  # occupancy maps have no classes


def test_score_dynamic_counts_only_the_moving_voxels_seen_now_and_the_static_classes(moving_cube):
    def semantic(occupied, classes, free):
        keys = np.array([VOXELS[v] for v in occupied + free])
        state = np.r_[np.full(len(occupied), O), np.full(len(free), F)].astype(np.int8)
        return Scored(keys, np.where(state == O, 0.9, 0.1), state, np.r_[classes, np.zeros(len(free))].astype(np.int32),
                      num_class=9)

    maps = {"right": semantic(["A", "B", "F"], [CAR, CAR, GROUND], ["E"]),
            "wrong": semantic(["B", "F"], [CAR, WALL], ["A", "E"])}
    seen = [(3.6, 0.1, 1.1)]   # one point of the last scan, in voxel B
    results = score_dynamic(maps, moving_cube, 0.25, [0.0, 1.0], baseline="right", seen_now=seen)
    assert results["voxels"]["moving_now"] == 1 and results["static_classes"] == [GROUND]
    right, wrong = results["right"], results["wrong"]
    # moving now: B only (C is not seen); "right" has the ghost A
    assert (right["moving_tp"], right["moving_fp"], right["moving_fn"]) == (1, 1, 0) and right["moving_iou"] == 0.5
    assert wrong["moving_iou"] == 1.0 and wrong["ghosts_removed"] == 1.0
    # static classes: ground only; F called ground (IoU 1) or wall (ground IoU 0; wall is no static class here)
    assert right["static_miou"] == 1.0 and wrong["static_miou"] == 0.0
    assert right["static_iou"] == wrong["static_iou"] == 1.0   # occupancy alone is right in both


def test_motion_truth_equals_the_truth_of_the_world_at_t_and_brute_force_regions():
    """On the street: the culled computation against world_truth of world.at(t) and the movers' exact
    distances at every centre and scan time."""
    from tibki.evaluation import world_truth
    from tibki.sim import street

    world = street(0, scan_period=0.5)
    rng = np.random.default_rng(7)
    keys = np.column_stack([rng.integers(-200, 200, 40000), rng.integers(-90, 90, 40000), rng.integers(-3, 25, 40000)])
    times = [0.0, 0.5, 1.0, 1.5, 2.0]
    motion = motion_truth(world, keys, 0.1, times)
    at_t = world_truth(world.at(2.0), keys, 0.1)
    np.testing.assert_array_equal(motion.truth.state, at_t.state)
    np.testing.assert_array_equal(motion.truth.label, at_t.label)
    centers = (keys + 0.5) * 0.1
    distances = np.array([world.movers_at(t).sdf(centers)[0] for t in times])
    static_free = world.static.sdf(centers)[0] > 0.1
    band = np.sqrt(3) / 2 * 0.1
    np.testing.assert_array_equal(motion.swept, (distances <= band).any(axis=0) & static_free)
    np.testing.assert_array_equal(motion.moving_now, (np.abs(distances[-1]) <= band) & static_free)
    np.testing.assert_array_equal(motion.static, ~(distances <= 0.1).any(axis=0))
    assert motion.swept.sum() > 100 and motion.moving_now.sum() > 20 and motion.swept_free.sum() > 50
