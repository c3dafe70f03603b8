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


def needs_scratch_grid():
    """Skip on backends without pointer SNodes: there cells are reduced in numpy (no scratch grid)."""
    from tibki.core.runtime import pointer_snodes_supported

    if not pointer_snodes_supported():
        pytest.skip("this backend reduces cells in numpy: it has no scratch grid")


def scratch_slot_blocks(dim: int = 3) -> int:
    """Leaf blocks held by the slot of the down-sampling scratch arena that the last build gave back
    (slots are taken last in, first out)."""
    from tibki.kernels import extract
    from tibki.kernels import grid as grids

    arena = next(a for a in grids._arenas if a.tree is not None and a.channels == 0 and a.dim == dim
                 and a.layout == "pointer")
    lo = arena.free_slots[-1] * arena.slot_shape[0]
    return int(extract.count_blocks(arena.levels[-1], arena.leaf, lo, lo + arena.slot_shape[0]))


def test_cells_left_by_earlier_scans_change_nothing(make_map, rng):
    # The scratch grid is not cleared after every scan: each pass marks its cells with a mark of its
    # own. Overlapping scans whose boxes (and so the grid's key offset) differ must each still give
    # the numpy recipe's training set, and a clear comes once the stale blocks outnumber a scan's.
    needs_scratch_grid()
    cfg = recipe(ds_resolution=0.1, free_resolution=0.3)
    m = make_map(cfg)
    origins = [np.array([0.3, -0.2, 1.1]), np.array([0.85, 0.4, 1.1]), np.array([0.3, -0.2, 1.1])]
    for i, origin in enumerate(origins):
        directions = rng.normal(size=(600, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        points = (origin + directions * rng.uniform(0.5, 3.0 + i, (600, 1))).astype(np.float32)
        train = m.training_from_scan(points, origin=origin)
        assert_recipe_training(train, voxel_centroids_reference(points, 0.1).astype(np.float32), origin,
                               free_res=0.3, ds=0.1)
    kept = scratch_slot_blocks()
    assert kept > 0  # overlapping scans of one map: the stale cells stayed
    m.training_from_scan([[5.0, 5.0, 1.0]], origin=[5.0, 4.5, 1.0])  # a tiny scan: the stale blocks dominate
    assert scratch_slot_blocks() == 0 < kept


def test_another_map_takes_a_scratch_slot_cleared(make_map, rng):
    # Stale cells only serve the consecutive builds of one map: a map that takes a slot another map
    # gave back marked clears it first, and then keeps just its own cells.
    needs_scratch_grid()
    cfg = recipe(ds_resolution=0.1, free_resolution=0.3)
    first, second = make_map(cfg), make_map(cfg)
    directions = rng.normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    first.training_from_scan((directions * rng.uniform(1.0, 6.0, (2000, 1))).astype(np.float32), origin=[0, 0, 0])
    left = scratch_slot_blocks()
    second.training_from_scan((directions[:50] * 0.5).astype(np.float32), origin=[0, 0, 0])
    assert 0 < scratch_slot_blocks() < left


def test_small_point_sets_are_downsampled_in_numpy_with_the_same_result(make_map, rng, monkeypatch):
    """Up to HOST_DOWNSAMPLING_POINTS a scan's points are reduced by host_cell_centroids, not on the
    scratch grid; the training set is the same set of points and labels either way (the passes' twin)."""
    from tibki.core import training

    cfg = recipe(num_class=4, ds_resolution=0.1, free_resolution=0.3, max_range=6.0)
    m = make_map(cfg)
    if m.storage.downsamples_on_host:
        pytest.skip("this backend's layout has no scratch grid: every scan is down-sampled in numpy")
    origin = np.array([0.3, -0.2, 1.1])
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = (origin + directions * rng.uniform(0.2, 5.0, (3000, 1))).astype(np.float32)
    labels = rng.integers(1, 4, 3000)
    calls = []
    host = training.host_cell_centroids
    monkeypatch.setattr(training, "host_cell_centroids", lambda *a, **k: calls.append(len(a[0])) or host(*a, **k))
    on_grid = m.training_from_scan(points, origin=origin, labels=labels)  # HOST_DOWNSAMPLING_POINTS 0 (conftest)
    assert calls == []
    monkeypatch.setattr(training, "HOST_DOWNSAMPLING_POINTS", 262144)
    in_numpy = m.training_from_scan(points, origin=origin, labels=labels)
    assert calls and calls[0] == len(points)  # the hits, then the free samples (fewer than the limit here)

    def rows(train):
        table = np.column_stack([train.points, train.labels])
        return table[np.lexsort(table.T[::-1])]

    assert len(in_numpy.points) == len(on_grid.points) > len(points) // 2
    np.testing.assert_array_equal(rows(in_numpy), rows(on_grid))
