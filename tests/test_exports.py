"""Exports read back with the libraries that other tools use."""
import numpy as np
import pytest

from tibki import OCCUPIED, MapConfig
from tibki.io.exports import export_map


@pytest.fixture
def small_map(make_map):
    from dataset_writers import room_scans

    m = make_map(MapConfig(resolution=0.2, ell=0.4, max_range=25.0))
    for points, origin in room_scans(2):
        m.insert_scan(points, origin=origin)
    return m


def test_octomap_files_hold_the_map(small_map, tmp_path):
    import pyoctomap

    table = small_map.extract()
    occupied = table.centers[table.state == OCCUPIED]
    path = export_map(small_map, "bt", tmp_path / "m.bt")
    tree = pyoctomap.OcTree(0.1)
    assert tree.readBinary(str(path))
    assert tree.getResolution() == pytest.approx(0.2)
    sample = occupied[:: max(1, len(occupied) // 50)]
    nodes = [tree.search(c) for c in sample]
    assert all(node is not None and tree.isNodeOccupied(node) for node in nodes)
    full = export_map(small_map, "ot", tmp_path / "m.ot").read_bytes()
    assert full.startswith(b"# Octomap OcTree file") and b"id OcTree" in full[:200]


def test_bt_holds_the_states_of_the_map_s_state_rule(make_map, tmp_path):
    """A .bt leaf is free or occupied as the map's state rule says, not as OctoMap's 0.5 threshold on p
    would: a semantic voxel whose largest α is free space but whose p is 0.6 is a free leaf, and an
    occupancy voxel at p = 0.56 (unknown by the thresholds) is not in the tree."""
    import pyoctomap

    from tibki import FREE, UNKNOWN

    rows = {2: [(0, 44), (1, 56)], 4: [(0, 40), (2, 30), (3, 30)]}
    for num_class, counts in rows.items():
        m = make_map(MapConfig(kernel="counting", num_class=num_class, priors=[0.001] * num_class))
        points = [[0.05, 0.05, 0.05]] * sum(n for _, n in counts) + [[1.05, 0.05, 0.05]] * 9
        labels = [c for c, n in counts for _ in range(n)] + [1] * 9
        m.insert_training(points, labels)
        table = m.extract().sorted()
        assert table.prob[0] == pytest.approx(0.56 if num_class == 2 else 0.6, abs=1e-4)
        assert table.state.tolist() == [UNKNOWN if num_class == 2 else FREE, OCCUPIED]
        path = export_map(m, "bt", tmp_path / f"k{num_class}.bt")
        tree = pyoctomap.OcTree(0.1)
        assert tree.readBinary(str(path))
        node = tree.search(np.array([0.05, 0.05, 0.05]))
        if num_class == 2:
            assert node is None
        else:
            assert node is not None and not tree.isNodeOccupied(node)
        assert tree.isNodeOccupied(tree.search(np.array([1.05, 0.05, 0.05])))


def test_ply_has_every_occupied_voxel(small_map, tmp_path):
    import trimesh

    table = small_map.extract()
    for color_by in ("height", "variance", "class"):
        path = export_map(small_map, "ply", tmp_path / f"{color_by}.ply", color_by=color_by)
        cloud = trimesh.load(path)
        assert len(cloud.vertices) == int(np.sum(table.state == OCCUPIED)) and cloud.colors.shape == (len(cloud.vertices), 4)


def test_csv_rows_match_the_table(small_map, tmp_path):
    path = export_map(small_map, "csv", tmp_path / "m.csv")
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding=None)
    table = small_map.extract().sorted()
    np.testing.assert_allclose(np.column_stack([data["x"], data["y"], data["z"]]), table.centers, atol=1e-4)
    np.testing.assert_allclose(data["prob"], table.prob, rtol=1e-5)
    assert set(data["state"]) <= {"free", "occupied", "unknown"}


def test_unknown_format_is_named(small_map, tmp_path):
    with pytest.raises(ValueError, match="xyz"):
        export_map(small_map, "xyz", tmp_path / "m.xyz")


def test_octomap_export_of_a_2d_map_is_refused_before_writing(make_map, tmp_path):
    from tibki.core.errors import ExportError
    from tibki.io.exports import check_export

    with pytest.raises(ExportError, match="bt export .* needs a 3-D map; this map is 2-D"):
        check_export("bt", dim=2)
    check_export("png", dim=2)
    flat = make_map(MapConfig(dim=2))
    with pytest.raises(ExportError, match="3-D"):
        export_map(flat, "ot", tmp_path / "m.ot")
    assert not list(tmp_path.iterdir())


def outdoor_map(make_map, rng):
    """Ground columns whose highest occupied voxel lies 0.6 … 2 m up (z keys 0 … 9 at 0.2 m), and three
    outliers far above and below."""
    m = make_map(MapConfig(resolution=0.2))
    columns = np.array([(x, y) for x in range(20) for y in range(20)])
    tops = rng.integers(3, 10, len(columns))
    keys = [(x, y, z) for (x, y), top in zip(columns, tops) for z in range(top + 1)]
    keys += [(30, 30, 100), (31, 30, 120), (32, 30, -50)]  # at 20 m, 24 m and -10 m
    keys = np.array(keys, np.int32)
    counts = np.column_stack([np.zeros(len(keys)), np.full(len(keys), 50.0)]).astype(np.float32)
    m.add_counts(keys, counts)
    return m, tops


def test_png_slices_and_height_colours_follow_the_occupied_band(make_map, rng, tmp_path):
    from tibki.io.exports import height_limits, slice_levels

    m, tops = outdoor_map(make_map, rng)
    table = m.extract()
    occupied = table.state == OCCUPIED
    assert occupied.sum() == len(table)
    levels = slice_levels(table.keys[:, 2], occupied)
    assert len(levels) == 3 and np.all((levels >= 0) & (levels <= 9))  # inside the band, not in empty air
    assert list(levels) == sorted(levels) and levels[0] < levels[-1]
    top_heights = [(t + 0.5) * 0.2 for t in tops] + [20.1, 24.1, -9.9]  # what the top-down panel shows
    low, high = height_limits(top_heights)
    assert 0.7 - 1e-6 <= low < high <= 1.9 + 1e-6  # the outliers at 24 m and -10 m set no limit
    path = export_map(m, "png", tmp_path / "m.png")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_height_colours_of_a_map_without_occupied_voxels(make_map):
    from tibki.io.exports import height_limits, slice_levels

    assert height_limits([]) == (0.0, 1.0)
    assert list(slice_levels(np.array([4, 5, 6]), np.zeros(3, bool))) == [4, 5, 6]
    assert list(slice_levels(np.zeros(0, int), np.zeros(0, bool))) == [0, 0, 0]


def test_height_map_stands_columns_on_the_ground_around_them():
    """Hand-worked: at 0.2 m, ground at z key 0 on x < 20 and at z key 10 (a 2 m terrace) on x ≥ 20 (tiles
    of 4 m = 20 columns); a pole of z keys 0 … 9 at (5, 5); a sign seen only at z keys 5 … 7 at (8, 8), no ground under it; a
    free voxel far out, left outside the crop; and an observed column with nothing occupied."""
    from tibki.io.height_map import MARGIN_M, height_map

    ground = [(x, y, 0 if x < 20 else 10) for x in range(40) for y in range(20) if (x, y) != (8, 8)]
    pole = [(5, 5, z) for z in range(10)]
    sign = [(8, 8, z) for z in range(5, 8)]
    occupied = ground + pole + sign
    keys = np.array(occupied + [(300, 0, 0), (2, 2, 4)])
    state = np.r_[np.full(len(occupied), OCCUPIED), 0, 0]
    result = height_map(keys, state, 0.2)
    margin = int(np.ceil(MARGIN_M / 0.2))
    assert list(result.lo) == [-margin, -margin] and result.heights.shape == (20 + 2 * margin, 40 + 2 * margin)
    at = lambda x, y: result.heights[y + margin, x + margin]  # noqa: E731
    assert at(5, 5) == pytest.approx(9 * 0.2) and at(8, 8) == pytest.approx(7 * 0.2)
    assert at(0, 0) == pytest.approx(0.0) and at(30, 10) == pytest.approx(0.0)  # each tile on its own ground
    assert np.isnan(result.heights[0, 0]) and not result.observed[0, 0]  # the margin: nothing observed
    assert result.observed[2 + margin, 2 + margin] and result.extent == [-2.0, 10.0, -2.0, 6.0]
