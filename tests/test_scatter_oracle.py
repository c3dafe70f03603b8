"""The engine's pseudocounts against the float64 numpy oracle, and hand-worked cases."""
import numpy as np
import pytest

from conftest import assert_counts_close
from tibki import MapConfig
from tibki.core.oracle import oracle_counts, sparse_kernel_np


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("num_class", [2, 5])
@pytest.mark.parametrize("kernel", ["sparse", "counting"])
@pytest.mark.parametrize("layout", ["auto", "hashed"])  # auto: the backend's own (sparse on CPU and CUDA)
def test_counts_match_oracle(make_map, rng, dim, num_class, kernel, layout):
    cfg = MapConfig(dim=dim, num_class=num_class, kernel=kernel, resolution=0.1, ell=0.25, sf2=1.7, layout=layout)
    m = make_map(cfg)
    points = (rng.random((3000, dim)) * 3.0 - 1.5).astype(np.float32)
    labels = rng.integers(0, num_class, len(points))
    m.insert_training(points, labels)
    table = m.extract()
    keys, counts = oracle_counts(points, labels, cfg.resolution, cfg.ell, cfg.sf2, num_class, kernel)
    compared = assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6 * cfg.sf2)
    assert compared >= len(keys) > 0
    np.testing.assert_allclose(table.alpha, table.counts + np.array(cfg.class_priors, np.float32))


def test_precision_far_from_the_origin(make_map, rng):
    cfg = MapConfig(resolution=0.1, ell=0.2)
    m = make_map(cfg)
    points = (rng.random((500, 3)) + np.array([480.0, -470.0, 25.0])).astype(np.float32)
    labels = rng.integers(0, 2, len(points))
    m.insert_training(points, labels)
    table = m.extract()
    keys, counts = oracle_counts(points, labels, 0.1, 0.2, 1.0, 2)
    assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6)


def test_point_at_voxel_centre(make_map):
    m = make_map(MapConfig(resolution=0.1, ell=0.2, sf2=3.0))
    m.insert_training([[0.05, 0.05, 0.05]], [1])
    table = m.extract()
    by_key = {tuple(k): c for k, c in zip(table.keys, table.counts)}
    assert by_key[(0, 0, 0)][1] == pytest.approx(3.0, rel=1e-6)  # σ0 at its own centre
    assert by_key[(0, 0, 0)][0] == 0.0  # nothing on the free channel
    for face in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]:
        assert by_key[face][1] == pytest.approx(3.0 / 6.0, rel=1e-6)  # k(resolution) = σ0/6 at ℓ = 2·res
    diagonal = by_key[(1, 1, 0)][1]
    assert diagonal == pytest.approx(sparse_kernel_np(0.1 * np.sqrt(2), 0.2, 3.0), rel=1e-5)
    # nothing at d ≥ ℓ: (2, 0, 0) is exactly ℓ away; only the 27 offsets with |o|² < 4 get mass
    assert (2, 0, 0) not in by_key and (1, 1, 2) not in by_key
    assert len(table) == 27


def test_counting_kernel_adds_one_to_its_own_voxel(make_map):
    m = make_map(MapConfig(kernel="counting", resolution=0.5))
    m.insert_training([[0.1, 0.2, 0.3], [0.4, 0.4, 0.4], [0.6, 0.1, 0.1]], [1, 0, 1])
    table = m.extract().sorted()
    assert table.keys.tolist() == [[0, 0, 0], [1, 0, 0]]
    assert table.counts.tolist() == [[1.0, 1.0], [0.0, 1.0]]


def test_2d_hand_worked(make_map):
    m = make_map(MapConfig(dim=2, resolution=1.0, ell=2.0))
    m.insert_training([[0.5, 0.5]], [0])
    table = m.extract()
    by_key = {tuple(k): c for k, c in zip(table.keys, table.counts)}
    assert by_key[(0, 0)][0] == pytest.approx(1.0)
    assert by_key[(0, 1)][0] == pytest.approx(1.0 / 6.0, rel=1e-6)
    assert len(table) == 9  # offsets with i² + j² < 4
