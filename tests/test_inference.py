"""Posterior, states, queries, continuous queries and extraction against the oracle."""
import numpy as np
import pytest

from tibki import FREE, OCCUPIED, UNKNOWN, MapConfig
from tibki.core.oracle import oracle_continuous, oracle_counts, oracle_posterior


def random_training(rng, n, dim, num_class, span=2.0):
    points = (rng.random((n, dim)) * span - span / 2).astype(np.float32)
    return points, rng.integers(0, num_class, n)


@pytest.mark.parametrize("num_class, state_rule", [(2, "auto"), (5, "auto"), (5, "thresholds"),
                                                   (2, "largest_alpha")])
def test_extracted_posterior_matches_oracle(make_map, rng, num_class, state_rule):
    cfg = MapConfig(num_class=num_class, var_thresh=0.05, free_thresh=0.35, occupied_thresh=0.6,
                    state_rule=state_rule)
    m = make_map(cfg)
    points, labels = random_training(rng, 1500, 3, num_class)
    m.insert_training(points, labels)
    table = m.extract().sorted()
    keys, counts = oracle_counts(points, labels, cfg.resolution, cfg.ell, cfg.sf2, num_class)
    reference = oracle_posterior(table.counts, cfg.class_priors, cfg.free_thresh, cfg.occupied_thresh, cfg.var_thresh,
                                 cfg.resolved_state_rule)
    for name in ("prob", "var", "label_prob", "label_var"):
        np.testing.assert_allclose(getattr(table, name), reference[name], rtol=1e-4, atol=1e-6, err_msg=name)
    # states may differ only where a value sits on a threshold within float32 rounding
    agree = table.state == reference["state"]
    assert agree.mean() > 0.999
    assert np.all(table.label[table.label_prob > 0.501] == reference["label"][table.label_prob > 0.501])
    assert set(np.unique(table.state)) <= {FREE, OCCUPIED, UNKNOWN}
    np.testing.assert_allclose(table.centers, (table.keys + 0.5) * cfg.resolution)


def test_state_thresholds_hand_worked(make_map):
    m = make_map(MapConfig(kernel="counting", resolution=1.0, prior_A=1.0, prior_B=1.0, var_thresh=0.02))
    # voxel (0,0,0): 9 free → β = 10, α = 1: p = 1/11, var = 10/(121·12) < 0.02 → free
    # voxel (1,0,0): 9 occupied → occupied; voxel (2,0,0): 1 occupied → p = 2/3, unknown
    # voxel (3,0,0): 2 free → p = 0.25 but var = 0.0375 ≥ 0.02 → unknown
    points = [[0.5, 0.5, 0.5]] * 9 + [[1.5, 0.5, 0.5]] * 9 + [[2.5, 0.5, 0.5]] + [[3.5, 0.5, 0.5]] * 2
    labels = [0] * 9 + [1] * 9 + [1] + [0] * 2
    m.insert_training(points, labels)
    table = m.extract().sorted()
    assert table.state.tolist() == [FREE, OCCUPIED, UNKNOWN, UNKNOWN]
    assert table.prob[0] == pytest.approx(1 / 11, rel=1e-6)
    assert table.var[0] == pytest.approx(10 / (121 * 12), rel=1e-5)


def test_auto_state_rule_follows_the_original_codes():
    assert MapConfig(num_class=2).resolved_state_rule == "thresholds"  # BGKOctoMap
    assert MapConfig(num_class=4).resolved_state_rule == "largest_alpha"  # semantic BKI
    assert MapConfig(num_class=4, state_rule="thresholds").resolved_state_rule == "thresholds"


def test_largest_alpha_rule_hand_worked(make_map):
    """Semantic BKI's rule: the class of largest α decides; a grazed ground voxel whose occupancy
    marginal p sits at 0.56 (unknown by the thresholds) is occupied ground."""
    cfg = MapConfig(kernel="counting", resolution=1.0, num_class=4, priors=[0.001] * 4)
    m = make_map(cfg)
    # (0): 44 free, 56 ground → α = (44, 56, 0, 0): p = 0.56, largest class 1 → OCCUPIED, class 1
    # (1): 40 free, 30 class 2, 30 class 3 → p = 0.6 but largest α is free → FREE
    # (2): 1 class 3 → OCCUPIED, class 3;  (3): 2 free, 2 class 1: a tie goes to the lower class, free
    rows = [(0, 0, 44), (0, 1, 56), (1, 0, 40), (1, 2, 30), (1, 3, 30), (2, 3, 1), (3, 0, 2), (3, 1, 2)]
    points = [[x + 0.5, 0.5, 0.5] for x, _, n in rows for _ in range(n)]
    labels = [c for _, c, n in rows for _ in range(n)]
    m.insert_training(points, labels)
    table = m.extract().sorted()
    assert table.state.tolist() == [OCCUPIED, FREE, OCCUPIED, FREE]
    assert table.label.tolist() == [1, 0, 3, 0]
    assert table.prob[0] == pytest.approx(0.56, abs=1e-4)
    # the same voxels by query, and an unobserved voxel, which is UNKNOWN (not the prior's class 0)
    result = m.query([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [2.5, 0.5, 0.5], [3.5, 0.5, 0.5], [9.5, 0.5, 0.5]])
    assert result.state.tolist() == [OCCUPIED, FREE, OCCUPIED, FREE, UNKNOWN]
    # the thresholds rule, asked for, calls voxel 0 unknown (p = 0.56 < occupied_thresh 0.7)
    thresholds = make_map(cfg.replace(state_rule="thresholds"))
    thresholds.insert_training(points, labels)
    assert thresholds.extract().sorted().state.tolist() == [UNKNOWN, UNKNOWN, OCCUPIED, UNKNOWN]


def test_largest_alpha_rule_with_var_thresh(make_map):
    """A var_thresh the user sets makes voxels whose winning class is uncertain UNKNOWN."""
    cfg = MapConfig(kernel="counting", resolution=1.0, num_class=3, priors=[0.001] * 3, var_thresh=0.05)
    m = make_map(cfg)
    # (0): 1 class 2 → α ≈ (0, 0, 1): var of class 2 = 1·0.002/(1.002²·2.002) ≈ 0.001 → OCCUPIED
    # (1): 1 class 1 and 1 class 2 → largest α class 1 (tie, lower), var = 0.5·0.5/3 ≈ 0.083 → UNKNOWN
    # (2): 20 free, 5 class 1 → free, var = 0.8·0.2/26 ≈ 0.006 → FREE
    points = [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [1.5, 0.5, 0.5]] + [[2.5, 0.5, 0.5]] * 25
    labels = [2, 1, 2] + [0] * 20 + [1] * 5
    m.insert_training(points, labels)
    table = m.extract().sorted()
    assert table.state.tolist() == [OCCUPIED, UNKNOWN, FREE]
    assert table.label_var[1] == pytest.approx(0.5 * 0.5 / 3, rel=1e-3)


def test_query_reads_voxels_and_never_activates(make_map, rng):
    m = make_map(MapConfig())
    points, labels = random_training(rng, 500, 3, 2)
    m.insert_training(points, labels)
    table = m.extract()
    before = m.stats()["active_blocks"]
    result = m.query(table.centers.astype(np.float32))
    np.testing.assert_array_equal(result.prob, table.prob)
    np.testing.assert_array_equal(result.state, table.state)
    assert result.observed.all()
    far = m.query([[100.0, 100.0, 5.0], [1e6, 0.0, 0.0]])
    assert not far.observed.any() and np.all(far.state == UNKNOWN) and np.allclose(far.prob, 0.5)
    assert m.stats()["active_blocks"] == before


@pytest.mark.parametrize("dim", [2, 3])
def test_continuous_query_at_centres_equals_voxels(make_map, rng, dim):
    m = make_map(MapConfig(dim=dim, num_class=5, keep_training=True, ell=0.3))
    points, labels = random_training(rng, 800, dim, 5)
    m.insert_training(points[:400], labels[:400])
    m.insert_training(points[400:], labels[400:])
    table = m.extract()
    continuous = m.query_continuous(table.centers.astype(np.float32))
    np.testing.assert_allclose(continuous.prob, table.prob, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(continuous.label_prob, table.label_prob, rtol=1e-4, atol=1e-6)
    # the same state rule (largest α for K = 5) wherever the winner is clear
    clear = table.label_prob > 0.501
    np.testing.assert_array_equal(continuous.state[clear], table.state[clear])


def test_continuous_query_matches_brute_force_oracle(make_map, rng):
    cfg = MapConfig(num_class=2, keep_training=True, ell=0.25, sf2=2.0)
    m = make_map(cfg)
    points, labels = random_training(rng, 600, 3, 2)
    m.insert_training(points, labels)
    queries = (rng.random((300, 3)) * 2.2 - 1.1).astype(np.float32)  # off-grid, finer than voxels
    mass = oracle_continuous(queries, points, labels, cfg.ell, cfg.sf2, 2)
    expected = oracle_posterior(mass, cfg.class_priors, cfg.free_thresh, cfg.occupied_thresh, cfg.var_thresh)
    result = m.query_continuous(queries)
    np.testing.assert_allclose(result.prob, expected["prob"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(result.var, expected["var"], rtol=1e-4, atol=1e-7)


def test_continuous_query_needs_training_points(make_map):
    with pytest.raises(ValueError, match="keep_training"):
        make_map(MapConfig()).query_continuous([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="sparse"):
        make_map(MapConfig(kernel="counting", keep_training=True)).query_continuous([[0.0, 0.0, 0.0]])
