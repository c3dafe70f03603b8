"""Training data from a scan: down-sampling, max range, free samples — hand-worked and vs numpy."""
import numpy as np
import pytest

from tibki import MapConfig, preset


def recipe(**changes):
    """The original recipe (free samples up to the hit), as these hand-worked cases assume."""
    return preset("original", **changes)


def beam_samples_reference(hit, origin, free_res):
    """The original recipe for one beam, in numpy float32: r, 2r, … < l, then l − r when l > r."""
    hit, origin = np.float32(hit), np.float32(origin)
    length = np.float32(np.sqrt(np.sum((hit - origin) ** 2, dtype=np.float32)))
    direction = (hit - origin) / length
    out, d = [], np.float32(free_res)
    while d < length:
        out.append(origin + direction * d)
        d = np.float32(d + free_res)
    if length > free_res:
        out.append(origin + direction * (length - np.float32(free_res)))
    return out


def voxel_centroids_reference(points, size):
    keys = np.floor(points.astype(np.float32) * np.float32(1.0 / np.float32(size))).astype(np.int64)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    sums = np.zeros((len(unique), points.shape[1]))
    np.add.at(sums, inverse.reshape(-1), points.astype(np.float64))
    return sums / np.bincount(inverse.reshape(-1))[:, None]


def sort_rows(a):
    return a[np.lexsort(np.round(a, 4).T[::-1])]


def assert_recipe_training(train, hits, origin, free_res: float, ds: float):
    """train holds the recipe's hits (down-sampled, in range) and the down-sampled free samples of
    their beams from origin (each beam's samples and the origin once per beam)."""
    np.testing.assert_allclose(sort_rows(train.points[train.labels == 1]), sort_rows(hits), atol=1e-5)
    free = [origin.astype(np.float32)] * len(hits)
    for h in hits:
        free += beam_samples_reference(h, origin, free_res)
    free = voxel_centroids_reference(np.array(free, np.float32), ds)
    mine = train.points[train.labels == 0]
    assert len(mine) == len(free)
    np.testing.assert_allclose(sort_rows(mine), sort_rows(free), atol=1e-4)


def test_single_beam_without_downsampling(make_map):
    m = make_map(recipe(ds_resolution=-1, free_resolution=0.5))
    train = m.training_from_scan([[2.0, 0.0, 1.0]], origin=[0.0, 0.0, 1.0])
    free = train.points[train.labels == 0]
    # d = 0.5, 1.0, 1.5, then l − r = 1.5 again, plus the origin
    expected = np.array([[0, 0, 1], [0.5, 0, 1], [1.0, 0, 1], [1.5, 0, 1], [1.5, 0, 1]], np.float32)
    np.testing.assert_allclose(sort_rows(free), sort_rows(expected), atol=1e-6)
    assert train.labels.tolist().count(1) == 1 and train.stats.free == 5


def test_downsampling_merges_and_votes(make_map):
    m = make_map(recipe(num_class=5, ds_resolution=0.1, free_resolution=10.0))
    points = np.array([[1.01, 1.01, 1.01], [1.03, 1.05, 1.02], [1.08, 1.02, 1.09], [1.51, 1.0, 1.0]], np.float32)
    train = m.training_from_scan(points, origin=[1.45, 1.05, 1.05], labels=[2, 3, 2, 1])
    hits = train.points[train.labels > 0]
    order = np.argsort(hits[:, 0])
    np.testing.assert_allclose(hits[order], [points[:3].mean(axis=0), points[3]], atol=1e-6)
    assert train.labels[train.labels > 0][order].tolist() == [2, 1]  # majority of 2, 3, 2


def test_random_scan_matches_numpy_recipe(make_map, rng):
    cfg = recipe(ds_resolution=0.1, free_resolution=0.3, max_range=6.0)
    m = make_map(cfg)
    origin = np.array([0.3, -0.2, 1.1])
    directions = rng.normal(size=(800, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = (origin + directions * rng.uniform(0.2, 8.0, (800, 1))).astype(np.float32)
    train = m.training_from_scan(points, origin=origin)
    hits = voxel_centroids_reference(points, 0.1).astype(np.float32)
    far = np.linalg.norm(hits - origin.astype(np.float32), axis=1) > 6.0
    assert train.stats.dropped_max_range == int(far.sum()) > 0
    assert_recipe_training(train, hits[~far], origin, free_res=0.3, ds=0.1)


def test_nonfinite_points_are_dropped_and_counted(make_map):
    m = make_map(recipe())
    points = np.array([[1, 1, 1], [np.nan, 0, 0], [np.inf, 1, 1], [1.5, 1, 1]], np.float32)
    stats = m.insert_scan(points, origin=[0, 0, 1])
    assert stats.points_in == 4 and stats.dropped_nonfinite == 2 and stats.hits == 2


def test_max_range_free_keeps_far_beams_as_free_space(make_map):
    base = dict(max_range=2.0, ds_resolution=-1, free_resolution=0.5)
    far_hit = [[5.0, 0.0, 0.0]]
    dropped = make_map(recipe(**base)).training_from_scan(far_hit, origin=[0, 0, 0])
    assert dropped.stats.dropped_max_range == 1 and len(dropped.points) == 0
    kept = make_map(recipe(max_range_free=True, **base)).training_from_scan(far_hit, origin=[0, 0, 0])
    assert kept.stats.hits == 0 and np.all(kept.labels == 0)
    assert np.max(kept.points[:, 0]) == pytest.approx(1.5) and len(kept.points) == 5  # 0, .5, 1, 1.5, 1.5


def test_sensor_frame_points_with_pose(make_map):
    m = make_map(recipe(ds_resolution=-1))
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z
    pose[:3, 3] = [1.0, 2.0, 0.5]
    train = m.training_from_scan([[1.0, 0.0, 0.0]], pose=pose)
    np.testing.assert_allclose(train.points[train.labels == 1], [[1.0, 3.0, 0.5]], atol=1e-6)
    assert [1.0, 2.0, 0.5] in train.points.tolist()  # the origin is a free sample


def test_2d_scan_with_pose(make_map):
    m = make_map(recipe(dim=2, ds_resolution=-1, free_resolution=1.0))
    pose = np.array([[1.0, 0, 3.0], [0, 1.0, 4.0], [0, 0, 1.0]])
    train = m.training_from_scan([[2.5, 0.0]], pose=pose)
    np.testing.assert_allclose(train.points[train.labels == 1], [[5.5, 4.0]])
    assert train.stats.free == 4  # origin, d = 1, 2, and l − r = 1.5


def test_free_beams_carve_free_space_only(make_map):
    m = make_map(recipe(ds_resolution=-1, free_resolution=0.5, max_range=2.0))
    train = m.training_from_scan(np.empty((0, 3)), origin=[0, 0, 0], free_beams=[[0.0, 5.0, 0.0]])
    assert train.stats.free_beams == 1 and train.stats.hits == 0 and np.all(train.labels == 0)
    assert np.max(train.points[:, 1]) == pytest.approx(1.5)  # cut at max_range 2: 0.5, 1, 1.5, 1.5
    with pytest.raises(Exception, match="empty"):
        m.training_from_scan(np.empty((0, 3)), origin=[0, 0, 0])


def test_free_margin_stops_short_of_the_hit(make_map):
    m = make_map(recipe(ds_resolution=-1, free_resolution=0.5, free_margin=0.6))
    train = m.training_from_scan([[3.0, 0.0, 0.0]], origin=[0.0, 0.0, 0.0])
    free = np.sort(train.points[train.labels == 0][:, 0])
    # beam shortened to 2.4: samples at 0.5 … 2.0, one at 2.4 − 0.5 = 1.9, and the origin
    np.testing.assert_allclose(free, [0.0, 0.5, 1.0, 1.5, 1.9, 2.0], atol=1e-6)


def test_free_span_keeps_only_samples_near_the_hit(make_map):
    m = make_map(recipe(ds_resolution=-1, free_resolution=0.5, free_span=1.2))
    train = m.training_from_scan([[3.0, 0.0, 0.0], [0.0, 1.0, 0.0]], origin=[0.0, 0.0, 0.0])
    free = train.points[train.labels == 0]
    # beam 1 (3 m): lattice samples within 1.2 m of its end, 2.0 and 2.5, plus 3 − 0.5 = 2.5; no origin
    along_x = np.sort(free[free[:, 1] == 0][:, 0])
    np.testing.assert_allclose(along_x[along_x > 0], [2.0, 2.5, 2.5], atol=1e-6)
    # beam 2 (1 m ≤ span): the whole beam, origin included: 0, 0.5, and 1 − 0.5
    along_y = np.sort(free[free[:, 0] == 0][:, 1])
    np.testing.assert_allclose(along_y, [0.0, 0.5, 0.5], atol=1e-6)
    with pytest.raises(Exception, match="free_span"):
        MapConfig(free_span=0.0)


def training_rows(train):
    """A training set's (x, y[, z], label) rows, sorted."""
    table = np.column_stack([train.points, train.labels])
    return table[np.lexsort(table.T[::-1])]


def needs_cell_table():
    """Skip on backends without f64 atomics: there cells are reduced in numpy (no cell table)."""
    from tibki.kernels import cell_table

    if not cell_table.supported():
        pytest.skip("this backend reduces cells in numpy: it has no cell table")


def cell_table_case(rng, n: int = 20000, dim: int = 3):
    """Points of a few clusters (many per cell, cells on block edges and box faces) with labels 0 … 3,
    and the cell box that the training builder would cover them with at ds 0.1."""
    centres = rng.uniform(-3.0, 3.0, (12, dim))
    points = (centres[rng.integers(0, len(centres), n)] + rng.normal(0.0, 0.15, (n, dim))).astype(np.float32)
    points[:200] = np.round(points[:200] / 0.1) * 0.1  # on cell faces
    inv_ds = np.float32(1.0) / np.float32(0.1)
    cell_lo = np.floor(points.min(0) * inv_ds)
    cell_hi = np.floor(points.max(0) * inv_ds)
    return points, rng.integers(0, 4, n).astype(np.int32), inv_ds, (cell_lo - 1).astype(np.int32), \
        (cell_hi - cell_lo + 3).astype(np.int64)


@pytest.mark.parametrize("dim", [2, 3])
def test_cell_table_gives_the_numpy_twins_cells_in_a_fixed_order(make_map, rng, dim):
    """downsample_cells: the same centroids (bit for bit) and majority labels as host_cell_centroids, with
    a lead weight; the same arrays, in the same order, however often it runs."""
    from tibki.core.training import host_cell_centroids
    from tibki.kernels import cell_table

    make_map(MapConfig(dim=dim))  # (Taichi initialised by the fixture)
    needs_cell_table()
    points, labels, inv_ds, key_lo, extent = cell_table_case(rng, dim=dim)
    centroids, majority, failed = cell_table.downsample_cells(points, labels, inv_ds, key_lo, extent, 4, 7)
    assert failed == {}
    weights = np.ones(len(points), np.int64)
    weights[0] = 7
    twin_centroids, twin_majority = host_cell_centroids(points, labels, inv_ds, 4, weights=weights)
    assert 100 < len(centroids) < len(points) // 2  # cells hold many points
    mine = np.column_stack([centroids, majority])
    twin = np.column_stack([twin_centroids, twin_majority])
    np.testing.assert_array_equal(mine[np.lexsort(mine.T[::-1])], twin[np.lexsort(twin.T[::-1])])
    again = cell_table.downsample_cells(points, labels, inv_ds, key_lo, extent, 4, 7)
    np.testing.assert_array_equal(again[0], centroids)
    np.testing.assert_array_equal(again[1], majority)


def test_a_scan_too_large_for_the_cell_table_is_reduced_in_numpy(make_map, rng, monkeypatch):
    """Past MAX_TABLE_BLOCKS (the scan's box), MAX_POOL_CELLS (its touched blocks) or POOL_CELLS_PER_POINT
    (sparse points) downsample_cells declines, and the builder reduces the cells in numpy: the same training set."""
    from tibki.core import training
    from tibki.kernels import cell_table

    m = make_map(recipe(ds_resolution=0.1, free_resolution=0.3, max_range=6.0))
    needs_cell_table()
    origin = np.array([0.3, -0.2, 1.1])
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = (origin + directions * rng.uniform(0.2, 5.0, (3000, 1))).astype(np.float32)
    on_table = m.training_from_scan(points, origin=origin)
    calls = []
    host = training.host_cell_centroids
    monkeypatch.setattr(training, "host_cell_centroids", lambda *a, **k: calls.append(len(a[0])) or host(*a, **k))
    for limit, value in (("MAX_TABLE_BLOCKS", 10), ("MAX_POOL_CELLS", 10), ("POOL_CELLS_PER_POINT", 0.01)):
        calls.clear()
        with monkeypatch.context() as patch:
            patch.setattr(cell_table, limit, value)
            in_numpy = m.training_from_scan(points, origin=origin)
        assert calls[0] == len(points) and len(calls) == 2  # the hits, then the free samples
        np.testing.assert_array_equal(training_rows(in_numpy), training_rows(on_table))


def test_small_point_sets_are_downsampled_in_numpy_with_the_same_result(make_map, rng, monkeypatch):
    """Up to HOST_DOWNSAMPLING_POINTS a scan's points are reduced by host_cell_centroids, not by the
    cell table; the training set is the same set of points and labels either way (the kernels' twin)."""
    from tibki.core import training

    cfg = recipe(num_class=4, ds_resolution=0.1, free_resolution=0.3, max_range=6.0)
    m = make_map(cfg)
    needs_cell_table()
    origin = np.array([0.3, -0.2, 1.1])
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = (origin + directions * rng.uniform(0.2, 5.0, (3000, 1))).astype(np.float32)
    labels = rng.integers(1, 4, 3000)
    calls = []
    host = training.host_cell_centroids
    monkeypatch.setattr(training, "host_cell_centroids", lambda *a, **k: calls.append(len(a[0])) or host(*a, **k))
    on_table = m.training_from_scan(points, origin=origin, labels=labels)  # HOST_DOWNSAMPLING_POINTS 0 (conftest)
    assert calls == []
    monkeypatch.setattr(training, "HOST_DOWNSAMPLING_POINTS", 262144)
    in_numpy = m.training_from_scan(points, origin=origin, labels=labels)
    assert calls and calls[0] == len(points)  # the hits, then the free samples (fewer than the limit here)

    assert len(in_numpy.points) == len(on_table.points) > len(points) // 2
    np.testing.assert_array_equal(training_rows(in_numpy), training_rows(on_table))
