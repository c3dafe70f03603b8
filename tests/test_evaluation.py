"""Ground truth, metrics and map comparison on hand-worked cases."""
import numpy as np
import pytest

from tibki.evaluation import (NO_TRUTH, Scored, class_iou, compare_maps, coverage, roc_auc, roc_curve,
                              state_precision_recall, world_truth)
from tibki.kernels.keys import pack_keys, unpack_keys
from tibki.evaluation.metrics import FREE, OCCUPIED, UNKNOWN
from tibki.sim import Primitive, World
from tibki.sim.world import BOX, WALL


@pytest.fixture(scope="module")
def single_box():
    """A unit cube on [0, 1]³, voxels of 0.25 m (half diagonal 0.2165 m)."""
    return World([Primitive("box", (0.5, 0.5, 0.5), (1.0, 1.0, 1.0), BOX)], 5.0)


@pytest.mark.parametrize("key, state", [
    ((0, 0, 0), OCCUPIED),   # centre (.125, .125, .125): inside, 0.125 m from three faces
    ((3, 1, 1), OCCUPIED),   # (.875, .375, .375): inside, 0.125 m from x = 1
    ((2, 0, 1), OCCUPIED),   # (.625, .125, .375): inside, 0.125 from y = 0
    ((1, 1, 1), NO_TRUTH),   # (.375, .375, .375): inside, ≥ 0.375 m from every face: solid interior, unscored
    ((1, 2, 2), NO_TRUTH),   # (.375, .625, .625)
    ((4, 1, 1), OCCUPIED),   # (1.125, .375, .375): outside, 0.125 from x = 1
    ((5, 1, 1), FREE),       # (1.375, …): 0.375 > one voxel from the surface
    ((1, 1, -2), FREE),      # below the cube, 0.375 m
    ((1, 1, 4), OCCUPIED),   # 0.125 m above the top
    ((5, 5, 5), FREE),       # off the corner, 0.65 m
])
def test_single_box_truth_by_hand(single_box, key, state):
    truth = world_truth(single_box, np.array([key]), 0.25)
    assert truth.state[0] == state
    assert truth.label[0] == (BOX if state == OCCUPIED else 0)


def test_truth_band_between_occupied_and_free_is_unscored(single_box):
    # voxels of 0.5 m (half diagonal 0.433 m), centres 0.75 m and 0.25 m from the face x = 1
    truth = world_truth(single_box, np.array([[3, 0, 0], [2, 0, 0]]), 0.5)   # centres x = 1.75, 1.25
    assert truth.state.tolist() == [FREE, OCCUPIED]
    # at 0.2 m (half diagonal 0.173 m) a centre 0.19 m off the face is neither: within one voxel, not within ½ diagonal
    assert world_truth(single_box, np.array([[5, 2, 2]]), 0.2).state[0] == OCCUPIED   # x = 1.1: 0.1 m
    shifted = World([Primitive("box", (0.41, 0.5, 0.5), (1.0, 1.0, 1.0), BOX)], 5.0)  # face at x = 0.91: 0.19 m
    assert world_truth(shifted, np.array([[5, 2, 2]]), 0.2).state[0] == NO_TRUTH


def test_semantic_truth_is_the_nearest_surface():
    world = World([Primitive("box", (0.5, 0.5, 0.5), (1, 1, 1), BOX),
                   Primitive("box", (1.6, 0.5, 0.5), (0.2, 1, 1), WALL)], 5.0)   # wall face at x = 1.5
    truth = world_truth(world, np.array([[10, 2, 2], [14, 2, 2], [12, 2, 2]]), 0.1)  # x = 1.05, 1.45, 1.25
    assert truth.state.tolist() == [OCCUPIED, OCCUPIED, FREE]
    assert truth.label.tolist() == [BOX, WALL, 0]


def test_auc_and_roc_on_tiny_known_sets():
    scores, positive = [0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]
    assert roc_auc(scores, positive) == pytest.approx(0.75)
    fpr, tpr, thresholds = roc_curve(scores, positive)
    np.testing.assert_allclose(fpr, [0, 0, 0.5, 0.5, 1])
    np.testing.assert_allclose(tpr, [0, 0.5, 0.5, 1, 1])
    np.testing.assert_allclose(thresholds[1:], [0.8, 0.4, 0.35, 0.1])
    assert roc_auc([0.5, 0.5], [1, 0]) == pytest.approx(0.5)          # a tie counts one half
    assert roc_auc([0.9, 0.8, 0.2], [1, 1, 0]) == 1.0
    assert roc_auc([0.1, 0.2, 0.9], [1, 1, 0]) == 0.0
    with pytest.raises(ValueError, match="both occupied and free"):
        roc_auc([0.1, 0.2], [1, 1])


def test_auc_is_the_area_under_the_roc_curve_with_ties(rng):
    scores = np.round(rng.uniform(size=2000), 1)  # many ties
    positive = rng.uniform(size=2000) < scores
    fpr, tpr, _ = roc_curve(scores, positive)
    assert roc_auc(scores, positive) == pytest.approx(np.trapezoid(tpr, fpr), rel=1e-12)
    pos, neg = scores[positive], scores[~positive]
    pairs = (pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean()
    assert roc_auc(scores, positive) == pytest.approx(pairs, rel=1e-12)


def test_state_precision_recall_and_coverage_by_hand():
    predicted = np.array([FREE, FREE, OCCUPIED, UNKNOWN, OCCUPIED])
    truth = np.array([FREE, OCCUPIED, OCCUPIED, FREE, FREE])
    values = state_precision_recall(predicted, truth)
    assert values == pytest.approx({"free_precision": 0.5, "free_recall": 1 / 3,
                                    "occupied_precision": 0.5, "occupied_recall": 0.5})
    assert coverage(predicted) == pytest.approx(0.8)


def test_class_iou_by_hand_semantic_kitti_convention():
    predicted = np.array([1, 1, 2, 0, 2, 1])
    truth = np.array([1, 2, 2, 1, 0, 0])  # the last two are unlabelled: ignored
    result = class_iou(predicted, truth, 4)
    # class 1: TP 1, FP 1 (on a 2), FN 1 (predicted 0) → 1/3; class 2: TP 1, FN 1 → 1/2; class 3 absent → NaN
    np.testing.assert_allclose(result["iou"][1:3], [1 / 3, 1 / 2])
    assert np.isnan(result["iou"][0]) and np.isnan(result["iou"][3])
    assert result["miou"] == pytest.approx((1 / 3 + 1 / 2) / 2)
    with pytest.raises(ValueError, match="0 … 3"):
        class_iou([4], [1], 4)


def test_compare_maps_scores_the_union_with_missing_voxels_at_one_half():
    keys = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    truth_state = {0: OCCUPIED, 1: FREE, 2: NO_TRUTH, 3: FREE}

    def truth_of(k):
        from tibki.evaluation import VoxelTruth

        state = np.array([truth_state[int(x)] for x in k[:, 0]], np.int8)
        return VoxelTruth(state, np.where(state == OCCUPIED, 3, 0))

    a = Scored(keys[[0, 2]], np.array([0.9, 0.2]), np.array([OCCUPIED, FREE], np.int8), np.array([1, 0]))
    b = Scored(keys[[1, 3]], np.array([0.6, 0.7]), np.array([UNKNOWN, OCCUPIED], np.int8), np.array([1, 1]))
    results = compare_maps({"a": a, "b": b}, truth_of)
    assert results["voxels"] == {"union": 4, "scored": 3, "occupied": 1, "free": 2, "common": 0}
    assert np.isnan(results["a"]["auc_common"])
    # a: occupied 0.9 vs free 0.5, 0.5 → AUC 1; b: occupied 0.5 vs free 0.6, 0.7 → AUC 0
    assert results["a"]["auc"] == 1.0 and results["b"]["auc"] == 0.0
    assert results["a"]["coverage"] == pytest.approx(1 / 3) and results["b"]["coverage"] == pytest.approx(1 / 3)
    assert results["b"]["occupied_precision"] == 0.0


def test_key_packing_round_trips(rng):
    for dim, bits in ((3, 21), (2, 31)):
        keys = rng.integers(-(1 << (bits - 1)), 1 << (bits - 1), (1000, dim))
        np.testing.assert_array_equal(unpack_keys(pack_keys(keys), dim), keys)
        order = np.lexsort(keys.T[::-1])
        assert np.all(np.diff(pack_keys(keys[order])) > 0)
    with pytest.raises(ValueError, match="beyond"):
        pack_keys(np.array([[1 << 21, 0, 0]]))
