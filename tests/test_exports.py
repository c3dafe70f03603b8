"""Exports read back with the libraries that other tools use."""
import numpy as np
import pytest

from tibki import OCCUPIED, MapConfig
from tibki.exports import export_map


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
