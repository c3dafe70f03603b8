"""Posterior, states, queries, continuous queries and extraction against the oracle."""
import numpy as np
import pytest

from tibki import FREE, OCCUPIED, UNKNOWN, MapConfig
from tibki.oracle import oracle_continuous, oracle_counts, oracle_posterior


def random_training(rng, n, dim, num_class, span=2.0):
    points = (rng.random((n, dim)) * span - span / 2).astype(np.float32)
    return points, rng.integers(0, num_class, n)


@pytest.mark.parametrize("num_class", [2, 5])
def test_extracted_posterior_matches_oracle(make_map, rng, num_class):
    cfg = MapConfig(num_class=num_class, var_thresh=0.05, free_thresh=0.35, occupied_thresh=0.6)
    m = make_map(cfg)
    points, labels = random_training(rng, 1500, 3, num_class)
    m.insert_training(points, labels)
    table = m.extract().sorted()
    keys, counts = oracle_counts(points, labels, cfg.resolution, cfg.ell, cfg.sf2, num_class)
    reference = oracle_posterior(table.counts, cfg.class_priors, cfg.free_thresh, cfg.occupied_thresh, cfg.var_thresh)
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
