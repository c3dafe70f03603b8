"""Bad input raises a clear error that names the problem, and leaves the map unchanged."""
import numpy as np
import pytest

from tibki import ExtentError, MapConfig, ScanError


@pytest.fixture
def seeded_map(make_map):
    m = make_map(MapConfig(num_class=5))
    m.insert_scan([[1.0, 1.0, 1.0], [2.0, 0.5, 1.0]], origin=[0.0, 0.0, 1.0], labels=[1, 2])
    return m


def snapshot(m):
    table = m.extract().sorted()
    return table.keys.copy(), table.counts.copy()


@pytest.mark.parametrize("call, match", [
    (lambda m: m.insert_scan([[1.0, 1.0, 1.0]], origin=[np.nan, 0.0, 0.0], labels=[1]), "origin must be finite"),
    (lambda m: m.insert_scan([[1.0, 1.0, 1.0]], origin=[0.0, 0.0], labels=[1]), "origin must have 3"),
    (lambda m: m.insert_scan(np.ones((5, 2)), origin=[0, 0, 0], labels=[1] * 5), r"shape \(N, 3\)"),
    (lambda m: m.insert_scan(np.array([["a", "b", "c"]]), origin=[0, 0, 0], labels=[1]), "numeric"),
    (lambda m: m.insert_scan(np.ones((2, 3)), origin=[0, 0, 0], labels=[1, 5]), r"labels must lie in 1 … 4.*got 5"),
    (lambda m: m.insert_scan(np.ones((2, 3)), origin=[0, 0, 0], labels=[0, 1]), "got 0"),
    (lambda m: m.insert_scan(np.ones((2, 3)), origin=[0, 0, 0], labels=[1.5, 1]), "integers"),
    (lambda m: m.insert_scan(np.ones((2, 3)), origin=[0, 0, 0], labels=[1]), r"shape \(2,\)"),
    (lambda m: m.insert_scan(np.ones((2, 3)), origin=[0, 0, 0]), "needs labels"),
    (lambda m: m.insert_scan(np.empty((0, 3)), origin=[0, 0, 0], labels=[]), "empty"),
    (lambda m: m.insert_scan(np.ones((1, 3)), labels=[1]), "exactly one of origin"),
    (lambda m: m.insert_scan(np.ones((1, 3)), pose=np.eye(3), labels=[1]), "pose must be 4×4"),
    (lambda m: m.insert_scan(np.ones((1, 3)), origin=[0, 0, 0], labels=[1], out_of_extent="x"), "out_of_extent"),
    (lambda m: m.insert_training(np.ones((1, 3)), [7]), "got 7"),
    (lambda m: m.insert_training([[np.nan, 0, 0]], [1]), "finite"),
    (lambda m: m.add_counts(np.zeros((1, 3), int), -np.ones((1, 5))), "non-negative"),
])
def test_bad_input_names_the_problem_and_leaves_map_unchanged(seeded_map, call, match):
    before = snapshot(seeded_map)
    with pytest.raises((ScanError, ValueError), match=match):
        call(seeded_map)
    after = snapshot(seeded_map)
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_points_outside_the_extent(make_map):
    m = make_map(MapConfig(extent=[20.0, 20.0, 8.0]))
    points = np.array([[1.0, 1.0, 1.0], [50.0, 0.0, 0.0]], np.float32)
    with pytest.raises(ExtentError, match="outside the map extent"):
        m.insert_scan(points, origin=[0.0, 0.0, 1.0])
    assert m.num_observed() == 0
    stats = m.insert_scan(points, origin=[0.0, 0.0, 1.0], out_of_extent="drop")
    assert stats.dropped_out_of_extent == 1 and stats.hits == 1
    with pytest.raises(ExtentError, match="sensor origin"):
        m.insert_scan(points[:1], origin=[0.0, 0.0, 30.0])


def test_default_extent_covers_a_square_kilometre(make_map):
    m = make_map(MapConfig(ell=0.2))  # the hand-worked key bounds below assume ℓ = 0.2
    corners = np.array([[-511.0, -511.0, -31.0], [511.0, 511.0, 31.0], [500.0, -500.0, 0.0]], np.float32)
    assert m.insert_training(corners, [1, 0, 1]) == 3
    table = m.extract()
    assert table.keys.min(axis=0).tolist()[:2] == [-5112, -5112] and table.keys.max(axis=0)[0] == 5111
    coarse = make_map(MapConfig(resolution=0.4, ell=0.8))
    assert coarse.insert_training([[2000.0, -2000.0, 100.0]], [1]) == 1
