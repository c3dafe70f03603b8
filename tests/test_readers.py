"""Readers on small files the test writes itself with the same library."""
import numpy as np
import pytest
from pypcd4 import Encoding, PointCloud

from tibki import MapConfig, ScanError
from tibki.readers import PcdFolder
from tibki.readers.pcd import quaternion_pose


def write_pcd(path, points, viewpoint, labels=None, encoding=Encoding.BINARY):
    if labels is None:
        cloud = PointCloud.from_xyz_points(points)
    else:
        fields, types = ("x", "y", "z", "label"), (np.float32, np.float32, np.float32, np.uint32)
        cloud = PointCloud.from_points([*points.T, labels], fields, types)
    cloud.metadata.viewpoint = tuple(viewpoint)
    cloud.save(path, encoding=encoding)


def test_pcd_folder_in_natural_order_with_pose_and_labels(tmp_path, rng, make_map):
    points = (rng.random((50, 3)) * 4).astype(np.float32)
    write_pcd(tmp_path / "scan_10.pcd", points, (1, 2, 0.5, 1, 0, 0, 0), encoding=Encoding.ASCII)
    write_pcd(tmp_path / "scan_2.pcd", points, (0, 0, 1, 1, 0, 0, 0), labels=np.arange(50) % 3 + 1,
              encoding=Encoding.BINARY_COMPRESSED)
    folder = PcdFolder(tmp_path)
    assert [f.name for f in folder.files] == ["scan_2.pcd", "scan_10.pcd"]
    first, second = folder
    np.testing.assert_allclose(first.points, points, atol=1e-6)
    assert first.labels.tolist() == (np.arange(50) % 3 + 1).tolist() and second.labels is None
    np.testing.assert_allclose(second.origin, [1, 2, 0.5])
    m = make_map(MapConfig(num_class=5))
    assert first.insert_into(m).points_in == 50


def test_viewpoint_quaternion_rotates():
    pose = quaternion_pose((0, 0, 0, np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)))  # 90° about z
    np.testing.assert_allclose(pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_bad_pcd_files_are_named(tmp_path):
    (tmp_path / "broken.pcd").write_text("VERSION 0.7\nFIELDS x y\nnonsense")
    with pytest.raises(ScanError, match="broken.pcd"):
        PcdFolder.read(tmp_path / "broken.pcd")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ScanError, match="no .pcd files"):
        PcdFolder(empty)
    with pytest.raises(ScanError, match="does not exist"):
        PcdFolder(tmp_path / "missing")
