"""Readers on small files the test writes itself with the same library."""
import numpy as np
import pytest
from pypcd4 import Encoding

from tibki import InputWarning, MapConfig, ScanError
from tibki.readers import PcdFolder
from tibki.readers.pcd import quaternion_pose

from dataset_writers import write_pcd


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


def rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_kitti_sequence_brings_camera_poses_to_the_lidar_frame(tmp_path, rng):
    from dataset_writers import write_kitti_sequence
    from tibki.readers import KittiSequence

    tr = np.eye(4)
    tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # LiDAR → camera axes, as in KITTI
    tr[:3, 3] = [0.1, -0.2, 0.3]
    lidar_poses = np.tile(np.eye(4), (2, 1, 1))
    lidar_poses[1, :3, :3] = rotation_z(0.3)
    lidar_poses[1, :3, 3] = [2.0, 1.0, 0.0]
    scans = [(rng.random((30, 3)) * 5).astype(np.float32) for _ in range(2)]
    write_kitti_sequence(tmp_path / "00", scans, lidar_poses, tr)
    seq = KittiSequence(tmp_path / "00")
    assert len(seq) == 2 and not seq[1].world_frame
    np.testing.assert_allclose(seq[1].pose, lidar_poses[1], atol=1e-9)
    np.testing.assert_allclose(seq[0].points, scans[0])
    (tmp_path / "00" / "velodyne" / "000001.bin").write_bytes(b"\0" * 10)
    with pytest.raises(ScanError, match="000001.bin.*truncated"):
        seq[1]


def test_semantic_kitti_maps_labels_and_drops_unlabelled(tmp_path, rng):
    from dataset_writers import write_kitti_sequence
    from tibki.readers import open_dataset

    points = [(rng.random((6, 3)) * 5).astype(np.float32)]
    raw = [np.array([0, 10, 40, 10, 99, 40])]
    write_kitti_sequence(tmp_path / "08", points, np.eye(4)[None], np.eye(4), labels=raw)
    label_map = tmp_path / "semantic-kitti.yaml"
    label_map.write_text("learning_map:\n  0: 0\n  10: 1\n  40: 9\n  99: 0\n")
    seq = open_dataset(tmp_path / "08", label_map=label_map)
    scan = seq[0]
    assert scan.labels.tolist() == [1, 9, 1, 9]  # instance bits ignored, 0 and 99 → unlabelled, dropped
    np.testing.assert_allclose(scan.points, points[0][[1, 2, 3, 5]])
    with pytest.raises(ScanError, match="label-map"):
        open_dataset(tmp_path / "08")


def test_carmen_log_hits_and_no_return_beams(tmp_path):
    from dataset_writers import write_carmen_log
    from tibki.readers import CarmenLog

    ranges = np.full(5, 2.0)
    ranges[2] = 81.83
    records = [(ranges, (1.0, 2.0, np.pi / 2), 10.5), (np.full(5, 3.0), (0.0, 0.0, 0.0), 11.0)]
    for compress in (False, True):
        path = write_carmen_log(tmp_path / ("log.gz" if compress else "log.txt"), records, compress)
        log = CarmenLog(path, no_return=81.0)
        assert len(log) == 2
        scan = log[0]
        assert len(scan.points) == 4 and len(scan.free_beams) == 1 and scan.timestamp == 10.5
        np.testing.assert_allclose(scan.points[0], [1.0 + 2.0, 2.0], atol=1e-6)  # bearing −90° of heading +90°
        np.testing.assert_allclose(scan.free_beams[0], [1.0, 2.0 + 81.83], atol=1e-4)
    (tmp_path / "bad.txt").write_text("FLASER 3 1.0 2.0\n")
    with pytest.raises(ScanError, match="bad.txt' line 1"):
        CarmenLog(tmp_path / "bad.txt")


@pytest.mark.parametrize("layout", ["kitti", "tum"])
def test_point_folder_with_poses(tmp_path, rng, layout):
    from tibki.readers import PointFolder

    pts = (rng.random((20, 3)) * 3).astype(np.float32)
    np.save(tmp_path / "a_1.npy", pts)
    np.save(tmp_path / "a_2.npy", np.column_stack([pts, np.full(20, 2.0)]))
    if layout == "kitti":
        rows = np.tile(np.eye(4)[:3].reshape(-1), (2, 1))
        rows[1, 3] = 5.0
        np.savetxt(tmp_path / "poses.txt", rows)
    else:
        np.savetxt(tmp_path / "poses.txt", [[0.5, 0, 0, 0, 0, 0, 0, 1], [1.5, 5.0, 0, 0, 0, 0, 0, 1]])
    folder = PointFolder(tmp_path)
    assert folder[1].labels.tolist() == [2] * 20 and folder[0].labels is None
    np.testing.assert_allclose(folder[1].origin, [5.0, 0, 0])
    if layout == "tum":
        assert folder[1].timestamp == 1.5


def test_ply_folder(tmp_path, rng):
    import open3d as o3d

    from tibki.readers import PointFolder

    pts = rng.random((15, 3))
    o3d.io.write_point_cloud(str(tmp_path / "s0.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    np.savetxt(tmp_path / "poses.txt", [np.eye(4)[:3].reshape(-1)])
    np.testing.assert_allclose(PointFolder(tmp_path)[0].points, pts, atol=1e-6)


def test_ros1_bag_round_trip(tmp_path):
    from dataset_writers import room_scans, write_ros1_bag
    from tibki.readers import RosBag, detect_format

    scans = room_scans(2)
    path = write_ros1_bag(tmp_path / "drive.bag", scans)
    assert detect_format(path) == "bag"
    bag = RosBag(path)
    assert len(bag) == 2 and bag[1].world_frame
    np.testing.assert_array_equal(bag[1].points, scans[1][0])
    np.testing.assert_allclose(bag[1].origin, scans[1][1], atol=1e-9)


def test_detect_format(tmp_path):
    from tibki.readers import detect_format

    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "x.pcd").write_text("")
    assert detect_format(tmp_path / "p") == "pcd"
    (tmp_path / "log.gz").write_bytes(b"")
    assert detect_format(tmp_path / "log.gz") == "carmen"
    with pytest.raises(ScanError, match="--format"):
        detect_format(tmp_path)


def test_shared_bag_equals_the_pcd_scans():
    from conftest import require_data
    from tibki.readers import RosBag

    bag = RosBag(require_data("sim_structured", "sim_structured.bag"))
    pcd = PcdFolder(require_data("sim_structured"))
    assert len(bag) == len(pcd) == 12
    for i in (0, 11):
        np.testing.assert_allclose(bag[i].origin, pcd[i].origin, atol=1e-4)
        np.testing.assert_array_equal(np.sort(bag[i].points, axis=0), np.sort(pcd[i].points, axis=0))


def test_shared_intel_log():
    from conftest import require_data
    from tibki.readers import CarmenLog

    log = CarmenLog(require_data("intel", "intel-corrected.log.gz"))
    assert len(log) == 910
    assert sum(len(scan.free_beams) for scan in log) == 4172


def test_ros2_bag_with_odometry(tmp_path):
    from dataset_writers import room_scans, write_ros2_bag
    from tibki.readers import RosBag, detect_format

    scans = room_scans(2)
    path = write_ros2_bag(tmp_path / "drive2", scans)
    assert detect_format(path) == "bag"
    bag = RosBag(path)
    assert len(bag) == 2 and bag.pose_topic == "/odom" and bag[0].world_frame
    np.testing.assert_array_equal(bag[1].points, scans[1][0])
    np.testing.assert_allclose(bag[1].origin, scans[1][1], atol=1e-9)


def test_ros1_bag_with_tf_poses_and_sensor_frame_clouds(tmp_path, rng):
    from dataset_writers import write_ros1_bag_with_tf
    from tibki.readers import RosBag

    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, :3] = rotation_z(0.4)
    poses[1, :3, 3] = [3.0, -1.0, 0.5]
    clouds = [(rng.random((25, 3)) * 4).astype(np.float32) for _ in range(2)]
    bag = RosBag(write_ros1_bag_with_tf(tmp_path / "tf.bag", clouds, poses))
    assert bag.pose_topic == "/tf" and not bag[1].world_frame
    np.testing.assert_allclose(bag[1].pose, poses[1], atol=1e-9)
    np.testing.assert_array_equal(bag[1].points, clouds[1])


def test_pcd_cut_at_a_whole_point_is_still_an_error(tmp_path):
    points = np.random.default_rng(0).uniform(-5, 5, (100, 3)).astype(np.float32)
    write_pcd(tmp_path / "scan.pcd", points, (0, 0, 0, 1, 0, 0, 0))
    data = (tmp_path / "scan.pcd").read_bytes()
    header = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    (tmp_path / "scan.pcd").write_bytes(data[:header + 12 * 40])  # 40 whole points of 100
    with pytest.raises(ScanError, match="holds 40 points where its header says 100"):
        PcdFolder.read(tmp_path / "scan.pcd")


def ascii_pcd(path, rows, fields="x y z label", types="F F F U", points=None, viewpoint="0 0 0 1 0 0 0"):
    """An ASCII PCD file with the given data lines (strings) and header, as other writers make them."""
    count = len(fields.split())
    points = len(rows) if points is None else points
    header = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {' '.join(['4'] * count)}\nTYPE {types}\n"
              f"COUNT {' '.join(['1'] * count)}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT {viewpoint}\n"
              f"POINTS {points}\nDATA ascii\n")
    path.write_text(header + "".join(row + "\n" for row in rows))
    return path


def test_pcd_lines_with_undeclared_tokens_are_read_by_the_header_with_one_warning(tmp_path):
    rows = ["1 2 3 1 -1", "4 5 6 2", "7 8 9 3 -1 extra", "1.5 2.5 3.5 1 -1"]
    path = ascii_pcd(tmp_path / "extra.pcd", rows)
    with pytest.warns(InputWarning) as caught:
        scan = PcdFolder.read(path)
    assert len(caught) == 1
    assert "extra.pcd" in str(caught[0].message) and "3 of 4 data lines" in str(caught[0].message)
    np.testing.assert_array_equal(scan.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9], [1.5, 2.5, 3.5]])
    assert scan.labels.tolist() == [1, 2, 3, 1]


def test_pcd_line_with_too_few_tokens_names_file_and_line(tmp_path):
    path = ascii_pcd(tmp_path / "short.pcd", ["1 2 3 1", "4 5 6 2", "7 8 3"])
    with pytest.raises(ScanError, match=r"short.pcd' line 14: 3 values where the header declares 4"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "word.pcd", ["1 2 3 1", "4 five 6 2"])
    with pytest.raises(ScanError, match=r"word.pcd' line 13: a value is not a number"):
        PcdFolder.read(path)


def test_bad_pcd_headers_and_fields_are_named(tmp_path):
    (tmp_path / "empty.pcd").write_bytes(b"")
    with pytest.raises(ScanError, match="empty.pcd' is empty"):
        PcdFolder.read(tmp_path / "empty.pcd")
    path = ascii_pcd(tmp_path / "nan_view.pcd", ["1 2 3 1"], viewpoint="nan 0 0 1 0 0 0")
    with pytest.raises(ScanError, match="nan_view.pcd': VIEWPOINT must be finite"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "float_label.pcd", ["1 2 3 1", "1 2 3 2.5"], types="F F F F")
    with pytest.raises(ScanError, match="float_label.pcd': field 'label' must hold integers ≥ 0, point 1 has 2.5"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "negative_label.pcd", ["1 2 3 -2"], types="F F F I")
    with pytest.raises(ScanError, match="negative_label.pcd': field 'label' must hold integers ≥ 0"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "no_z.pcd", ["1 2 1"], fields="x y label", types="F F U")
    with pytest.raises(ScanError, match=r"no_z.pcd' lacks field\(s\) \['z'\]"):
        PcdFolder.read(path)
    (tmp_path / "types.pcd").write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F\nPOINTS 0\nDATA ascii\n")
    with pytest.raises(ScanError, match="types.pcd': TYPE has 2 entries for the 3 FIELDS"):
        PcdFolder.read(tmp_path / "types.pcd")
    (tmp_path / "nodata.pcd").write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 0\n")
    with pytest.raises(ScanError, match="nodata.pcd' has no DATA line"):
        PcdFolder.read(tmp_path / "nodata.pcd")


def test_pcd_with_more_points_than_its_header_is_not_called_truncated(tmp_path):
    path = ascii_pcd(tmp_path / "more.pcd", ["1 2 3 1", "4 5 6 2", "7 8 9 3"], points=2)
    with pytest.raises(ScanError, match="more.pcd' holds more data than its header declares: 3 data lines "
                                        "where POINTS says 2") as error:
        PcdFolder.read(path)
    assert "truncated" not in str(error.value)
    path = ascii_pcd(tmp_path / "fewer.pcd", ["1 2 3 1"], points=2)
    with pytest.raises(ScanError, match="fewer.pcd' holds 1 points where its header says 2: the file is truncated"):
        PcdFolder.read(path)
    points = np.arange(30, dtype=np.float32).reshape(10, 3)
    write_pcd(tmp_path / "binary.pcd", points, (0, 0, 0, 1, 0, 0, 0))
    data = (tmp_path / "binary.pcd").read_bytes()
    (tmp_path / "padded.pcd").write_bytes(data + bytes(4096))  # PCL pads its binary files with zeros
    np.testing.assert_array_equal(PcdFolder.read(tmp_path / "padded.pcd").points, points)
    (tmp_path / "longer.pcd").write_bytes(data + points[:2].tobytes())
    with pytest.raises(ScanError, match="longer.pcd' holds more data than its header declares: 144 bytes") as error:
        PcdFolder.read(tmp_path / "longer.pcd")
    assert "truncated" not in str(error.value)


def test_shared_semantic_bki_pcds_read_with_their_fifth_token():
    import re

    from conftest import require_data

    folder = PcdFolder(require_data("sim_unstructured_annotated"))
    assert len(folder) == 12
    seen = set()
    for path in folder.files:
        declared = int(re.search(rb"^POINTS (\d+)", path.read_bytes(), re.M).group(1))
        with pytest.warns(InputWarning, match=f"{path.name}': {declared} of {declared} data lines"):
            scan = PcdFolder.read(path)
        assert len(scan.points) == len(scan.labels) == declared
        assert np.isfinite(scan.points).all() and set(scan.labels.tolist()) <= {1, 2, 3}
        seen |= set(scan.labels.tolist())
    assert seen == {1, 2, 3}
