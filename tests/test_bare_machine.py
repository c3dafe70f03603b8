"""A machine where open3d's wheel cannot load (no libusb-1.0): what still works, and the one line
that names the system package where open3d is really needed (PLY scans)."""
import subprocess
import sys

import numpy as np
import pytest

import tibki
from tibki.core.errors import ScanError
from tibki.io.exports import export_map
from tibki.kernels.states import OCCUPIED
from tibki.readers import PointFolder
from tibki.io.ply import write_ply_points
from without_open3d import LIBUSB_ERROR, block_open3d, open3d_or_skip

from conftest import CHILD_CWD


def test_ply_export_needs_no_open3d(make_map, monkeypatch, tmp_path, rng):
    import trimesh

    block_open3d(monkeypatch)
    m = make_map(tibki.MapConfig(resolution=0.1))
    m.insert_training(rng.uniform(0, 2, (400, 3)).astype(np.float32), np.ones(400, np.int64))
    table = m.extract()
    occupied = table.centers[table.state == OCCUPIED]
    assert len(occupied) > 0
    cloud = trimesh.load(export_map(m, "ply", tmp_path / "m.ply", color_by="class"))
    np.testing.assert_allclose(_rows_sorted(np.asarray(cloud.vertices)), _rows_sorted(occupied), atol=1e-5)
    empty = make_map(tibki.MapConfig(resolution=0.1))
    export_map(empty, "ply", tmp_path / "empty.ply")
    assert b"element vertex 0\n" in (tmp_path / "empty.ply").read_bytes()[:200]


def test_ply_points_keep_float64_coordinates_and_read_back(tmp_path):
    import trimesh

    xyz = np.array([[512345.05, 5403210.15, 251.35], [512345.15, 5403210.25, 251.45]])  # UTM-sized
    rgb = np.array([[255, 0, 10], [0, 128, 255]], np.uint8)
    write_ply_points(tmp_path / "p.ply", xyz, rgb)
    cloud = trimesh.load(tmp_path / "p.ply")
    np.testing.assert_array_equal(cloud.vertices, xyz)
    np.testing.assert_array_equal(cloud.colors[:, :3], rgb)
    with pytest.raises(ValueError, match="p.ply': 2 points but 1 colours"):
        write_ply_points(tmp_path / "p.ply", xyz, rgb[:1])


def test_ply_points_read_by_open3d_where_it_imports(tmp_path):
    o3d = open3d_or_skip()
    xyz, rgb = np.array([[1.5, -2.25, 3.0], [4.0, 5.0, 6.125]]), np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    write_ply_points(tmp_path / "p.ply", xyz, rgb)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "p.ply"))
    np.testing.assert_array_equal(np.asarray(cloud.points), xyz)
    np.testing.assert_allclose(np.asarray(cloud.colors), rgb / 255.0)


def _rows_sorted(points):
    return points[np.lexsort(points.T)]


def test_ply_scans_without_open3d_name_the_system_package(monkeypatch, tmp_path):
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "000.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    (tmp_path / "poses.txt").write_text(" ".join(["1 0 0 0 0 1 0 0 0 0 1 0"]) + "\n")
    block_open3d(monkeypatch)
    folder = PointFolder(tmp_path / "scans", tmp_path / "poses.txt")
    with pytest.raises(ScanError) as caught:
        folder[0]
    message = str(caught.value)
    assert "\n" not in message and "000.ply" in message and LIBUSB_ERROR in message
    assert "PLY scans need open3d" in message and "apt-get install libusb-1.0-0" in message


def test_casting_rays_before_taichi_starts_says_so():
    code = "import tibki.sim as sim; sim.make_world('yard').raycast((0, 0, 1), [[1.0, 0, 0]])"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            cwd=CHILD_CWD)
    assert result.returncode != 0
    assert "Taichi is not initialised: call ti.init(arch=...) or tibki.init() before casting rays" in result.stderr
