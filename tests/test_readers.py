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
    for size in (10, 18, 16 * 30 - 4):  # 18 bytes is 4 whole floats, yet no whole point
        (tmp_path / "00" / "velodyne" / "000001.bin").write_bytes(b"\0" * size)
        with pytest.raises(ScanError, match=f"000001.bin' is truncated or not a KITTI scan: {size} bytes is not "
                                            "a whole number of 16-byte points"):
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
        log = CarmenLog(path, no_return="free", no_return_value=81.0)
        assert len(log) == 2
        scan = log[0]
        assert len(scan.points) == 4 and len(scan.free_beams) == 1 and scan.timestamp == 10.5
        np.testing.assert_allclose(scan.points[0], [1.0 + 2.0, 2.0], atol=1e-6)  # bearing −90° of heading +90°
        np.testing.assert_allclose(scan.free_beams[0], [1.0, 2.0 + 81.83], atol=1e-4)
        np.testing.assert_allclose(CarmenLog(path, no_return="free:5", no_return_value=81.0)[0].free_beams[0],
                                   [1.0, 2.0 + 5.0], atol=1e-5)
        skipped = CarmenLog(path, no_return="skip", no_return_value=81.0)[0]
        assert len(skipped.points) == 4 and skipped.free_beams is None
    for bad in ("free:0", "free:-3", "free:x", "drop", "skip:4"):
        with pytest.raises(ScanError, match="no-return policy must be skip, free or free:<metres>"):
            CarmenLog(path, no_return=bad)


def log_records(rng, scans, no_return_every=0, beams=180):
    """(ranges, pose, stamp) records of genuine ranges 0.5 … 20 m, every n-th beam at 81.83 when asked."""
    records = []
    for i in range(scans):
        ranges = np.round(rng.uniform(0.5, 20.0, beams), 2)
        if no_return_every:
            ranges[i % no_return_every::no_return_every] = 81.83
        records.append((ranges, (0.1 * i, 0.0, 0.0), float(i)))
    return records


def test_carmen_no_return_value_only_where_the_log_has_one(tmp_path, rng):
    from dataset_writers import write_carmen_log
    from tibki.readers import CarmenLog

    with_code = CarmenLog(write_carmen_log(tmp_path / "code.log", log_records(rng, 10, no_return_every=15)))
    assert with_code.no_return == 81.83
    assert with_code.summary()["no_return"] == {"value": 81.83, "readings": 120, "policy": "skip"}
    assert sum(len(scan.points) for scan in with_code) == 10 * 180 - 120  # no-return beams are not hits
    plain = log_records(rng, 10)
    longest = max(r.max() for r, _, _ in plain)
    log = CarmenLog(write_carmen_log(tmp_path / "plain.log", plain), no_return="free")
    assert log.no_return is None and log.summary()["no_return"]["readings"] == 0
    assert sum(len(scan.points) for scan in log) == 10 * 180  # its longest genuine hits stay hits
    assert all(scan.free_beams is None or len(scan.free_beams) == 0 for scan in log)
    assert np.isclose(max(np.linalg.norm(s.points - s.origin, axis=1).max() for s in log), longest, atol=1e-4)
    standing = log_records(rng, 40)  # a robot standing still reads its longest range at one bearing
    for ranges, _, _ in standing:
        ranges[90] = 25.0
    assert CarmenLog(write_carmen_log(tmp_path / "standing.log", standing)).no_return is None


def test_carmen_bad_records_raise_or_are_left_out(tmp_path, rng):
    from dataset_writers import write_carmen_log
    from tibki.readers import CarmenLog

    path = write_carmen_log(tmp_path / "bad.log", log_records(rng, 6, beams=10))
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace("FLASER 10", "FLASER 12", 1)  # more readings announced than follow
    lines[5] = "FLASER 10 1 2 3"
    lines[6] = lines[6].replace(" 0.0 0.0 ", " nan 0.0 ", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScanError, match="bad.log' line 4: malformed FLASER record: a value is not a number"):
        CarmenLog(path)
    with pytest.warns(InputWarning, match="bad.log': left out 3 bad laser record.s., the first at line 4"):
        log = CarmenLog(path, on_bad_record="skip")
    assert len(log) == 3 and log.summary()["bad_records"] == {"count": 3, "first_line": 4}
    assert [scan.timestamp for scan in log] == [0.0, 2.0, 5.0]
    path.write_text("FLASER 3 1.0 2.0\nFLASER x\n")
    with pytest.raises(ScanError, match="bad.log' has no usable FLASER/RLASER record; 2 bad .first: line 1."):
        CarmenLog(path, on_bad_record="skip")
    with pytest.raises(ScanError, match="bad.log' line 1"):
        CarmenLog(path)
    with pytest.raises(ScanError, match="on_bad_record"):
        CarmenLog(path, on_bad_record="ignore")


def test_carmen_truncated_gzip_keeps_the_records_before_the_cut(tmp_path, rng):
    import gzip

    from dataset_writers import write_carmen_log
    from tibki.readers import CarmenLog

    records = log_records(rng, 200, beams=30)
    path = write_carmen_log(tmp_path / "log.gz", records, compress=True)
    data = path.read_bytes()
    cut = tmp_path / "cut.gz"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(ScanError, match="cut.gz' is cut short or damaged after line"):
        CarmenLog(cut)
    with pytest.warns(InputWarning, match="cut.gz' is cut short or damaged after line .*; using the .* records"):
        log = CarmenLog(cut, on_bad_record="skip")
    assert 0 < len(log) < 200
    whole = gzip.decompress(data).decode().splitlines()[2:]  # the records the cut file still holds whole
    for index in (0, len(log) - 1):
        assert log.records[index][2] == records[index][2]
        np.testing.assert_allclose(log.records[index][0], records[index][0], atol=1e-3)
    assert whole[len(log) - 1].startswith("FLASER")
    tiny = tmp_path / "tiny.gz"
    tiny.write_bytes(data[:30])
    with pytest.raises(ScanError, match="tiny.gz' has no usable FLASER/RLASER record"):
        CarmenLog(tiny, on_bad_record="skip")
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


def test_a_bare_folder_of_kitti_bin_scans_is_a_point_folder(tmp_path, rng):
    """KITTI .bin scans (float32 x y z intensity) in a folder of their own are read as sensor-frame scans
    with the folder's poses file or --poses; without one, one line says how to give it."""
    from tibki.readers import PointFolder, detect_format, open_dataset

    scans = [rng.uniform(-20, 20, (n, 4)).astype(np.float32) for n in (50, 70)]
    for i, scan in enumerate(scans):
        scan.tofile(tmp_path / f"{i:06d}.bin")
    assert detect_format(tmp_path) == "points"
    with pytest.raises(ScanError, match="needs a poses file.*--poses FILE"):
        open_dataset(tmp_path)
    rows = np.tile(np.eye(4)[:3].reshape(-1), (2, 1))
    rows[1, 3] = 7.0
    np.savetxt(tmp_path.parent / "odometry.txt", rows)
    folder = open_dataset(tmp_path, poses=tmp_path.parent / "odometry.txt")
    assert isinstance(folder, PointFolder) and len(folder) == 2
    np.testing.assert_array_equal(folder[1].points, scans[1][:, :3].astype(np.float64))
    np.testing.assert_allclose(folder[1].origin, [7.0, 0, 0])


def test_a_kitti_sequence_without_calib_says_what_calib_is_for(tmp_path, rng):
    from tibki.readers import KittiSequence

    (tmp_path / "velodyne").mkdir()
    rng.random((10, 4)).astype(np.float32).tofile(tmp_path / "velodyne" / "000000.bin")
    np.savetxt(tmp_path / "poses.txt", [np.eye(4)[:3].reshape(-1)])
    with pytest.raises(ScanError, match=r"has no calib.txt: its Tr row") as caught:
        KittiSequence(tmp_path)
    assert "Errno" not in str(caught.value) and "--format points --poses" in str(caught.value)


def test_ply_folder(tmp_path, rng):
    from tibki.readers import PointFolder
    from without_open3d import open3d_or_skip

    o3d = open3d_or_skip()  # PLY scans are read with open3d, which a machine without libusb-1.0 cannot import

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

    path = require_data("intel", "intel-corrected.log.gz")
    log = CarmenLog(path)
    assert len(log) == 910 and log.no_return == 81.83
    assert log.summary()["no_return"] == {"value": 81.83, "readings": 4172, "policy": "skip"}
    assert sum(len(scan.points) for scan in log) == 910 * 180 - 4172
    assert sum(len(scan.free_beams) for scan in CarmenLog(path, no_return="free")) == 4172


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
    with pytest.warns(InputWarning, match="padded.pcd': 4096 bytes after the 10 points"):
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


def test_returns_at_the_sensor_origin_are_dropped_and_counted(tmp_path, rng, make_map):
    from dataset_writers import write_kitti_sequence
    from tibki.readers import PointFolder, Scan, open_dataset

    points = (rng.random((40, 3)) * 5 + 1).astype(np.float32)
    points[[3, 17, 18]] = 0.0  # invalid returns as many drivers write them
    points[5] = [0.0, 0.0, 2.0]  # on an axis, a real return
    raw = np.arange(40) % 2 * 30 + 10  # classes 10 and 40
    pose = np.eye(4)
    pose[:3, 3] = [4.0, -2.0, 1.0]
    write_kitti_sequence(tmp_path / "08", [points], pose[None], np.eye(4), labels=[raw])
    label_map = tmp_path / "map.yaml"
    label_map.write_text("learning_map:\n  10: 1\n  40: 2\n")
    scan = open_dataset(tmp_path / "08", label_map=label_map)[0]
    keep = np.ones(40, bool)
    keep[[3, 17, 18]] = False
    assert scan.dropped_sensor_origin == 3
    np.testing.assert_array_equal(scan.points, points[keep])
    assert scan.labels.tolist() == (raw[keep] // 30 + 1).tolist()  # labels stay with their points
    stats = scan.insert_into(make_map(MapConfig(num_class=3)))
    assert stats.points_in == 40 and stats.dropped_sensor_origin == 3 and stats.hits > 0
    folder = tmp_path / "npy"
    folder.mkdir()
    np.save(folder / "s_1.npy", points)
    np.savetxt(folder / "poses.txt", [pose[:3].reshape(-1)])
    assert PointFolder(folder)[0].dropped_sensor_origin == 3
    world = Scan(points=points + pose[:3, 3].astype(np.float32), pose=pose)  # world frame: at the origin itself
    assert world.dropped_sensor_origin == 3 and len(world.points) == 37


def test_scan_errors_name_their_source(make_map):
    from tibki.readers import Scan

    scan = Scan(points=np.ones((4, 3), np.float32), pose=np.eye(4), labels=np.array([1, 2, 9, 1]),
                source="scans/scan_7.pcd")
    with pytest.raises(ScanError, match=r"^scans/scan_7.pcd: labels must lie in 1 … 3"):
        scan.insert_into(make_map(MapConfig(num_class=4)))
    only_invalid = Scan(points=np.zeros((5, 3), np.float32), pose=np.eye(4), world_frame=False, source="000042.bin")
    with pytest.raises(ScanError, match="^000042.bin: points is empty"):
        only_invalid.insert_into(make_map(MapConfig()))


def run_fuse(*args):
    from typer.testing import CliRunner

    from tibki.run.cli import app

    return CliRunner().invoke(app, ["fuse", *map(str, args), "--no-progress"])


def test_cli_no_return_switch_and_bad_carmen_records(tmp_path, rng):
    import json

    from dataset_writers import write_carmen_log

    path = write_carmen_log(tmp_path / "log.txt", log_records(rng, 4, no_return_every=6, beams=120))
    summaries = {}
    for policy in ("skip", "free", "free:2"):
        result = run_fuse(path, "-o", tmp_path / policy, "--resolution", "0.5", "--ell", "0.6", "--no-return", policy)
        assert result.exit_code == 0, result.output
        summaries[policy] = json.loads((tmp_path / policy / "summary.json").read_text())
        assert summaries[policy]["no_return"] == {"value": 81.83, "readings": 80, "policy": policy}
    samples = {p: s["training_points"] for p, s in summaries.items()}  # 80 beams: none, 2 m, 81.83 m of free space
    assert samples["skip"] < samples["free:2"] < samples["free"]
    assert summaries["skip"]["voxels_by_state"]["free"] < summaries["free"]["voxels_by_state"]["free"]
    result = run_fuse(path, "-o", tmp_path / "x", "--no-return", "free:far")
    assert result.exit_code == 2 and "error: no-return policy must be skip, free or free:<metres>" in result.output
    (tmp_path / "pcd").mkdir()
    result = run_fuse(tmp_path / "pcd", "-o", tmp_path / "y", "--format", "pcd", "--no-return", "free")
    assert result.exit_code == 2 and "error: --no-return is for CARMEN logs" in result.output
    lines = path.read_text().splitlines()
    lines[3] = "FLASER 120 1 2 3"
    path.write_text("\n".join(lines) + "\n")
    result = run_fuse(path, "-o", tmp_path / "raise")
    assert result.exit_code == 2 and "log.txt' line 4:" in result.output and "--on-error skip" in result.output
    result = run_fuse(path, "-o", tmp_path / "skip", "--on-error", "skip")
    assert result.exit_code == 0, result.output
    assert "warning: CARMEN log" in result.output and "left out 1 bad laser record(s), the first at line 4" \
        in result.output
    summary = json.loads((tmp_path / "skip" / "summary.json").read_text())
    assert summary["scans_fused"] == 3 and summary["bad_records"] == {"count": 1, "first_line": 4}


def test_cli_counts_sensor_origin_returns(tmp_path, rng):
    import json

    from dataset_writers import write_kitti_sequence

    scans = [(rng.random((300, 3)) * 6 - 3).astype(np.float32) for _ in range(2)]
    scans[1][:25] = 0.0
    write_kitti_sequence(tmp_path / "00", scans, np.tile(np.eye(4), (2, 1, 1)))
    result = run_fuse(tmp_path / "00", "-o", tmp_path / "out", "--resolution", "0.5", "--ell", "0.6")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["points_in"] == 600 and summary["points_dropped"]["sensor_origin"] == 25


def test_the_reader_registry_detects_opens_and_documents_every_format(tmp_path, monkeypatch):
    """READERS is what detect_format tries, what open_dataset opens, and what `tibki fuse --help` lists;
    a format added as one ReaderFormat line is found by all three."""
    import subprocess
    import sys

    import tibki.readers as readers
    from conftest import CHILD_CWD
    from tibki.readers import READERS, ReaderFormat, detect_format, formats_taking, open_dataset

    assert set(READERS) == {"pcd", "kitti", "semantickitti", "carmen", "bag", "points"}
    assert formats_taking("poses") == "points" and formats_taking("no_return") == "carmen"
    assert formats_taking("labels") == "semantickitti"
    help_text = subprocess.run([sys.executable, "-m", "tibki", "fuse", "--help"], cwd=CHILD_CWD, capture_output=True,
                               text=True, env={**__import__("os").environ, "COLUMNS": "400"}).stdout
    assert all(f"{name}: " in help_text for name in READERS), help_text

    class Lines:
        """One scan per line of a .xyz file: x y z triples, sensor at the origin."""

        def __init__(self, path, scale=1.0):
            self.path, self.scale = path, scale

    folder = tmp_path / "lines"
    folder.mkdir()
    (folder / "a.xyz").write_text("1 2 3\n")
    monkeypatch.setattr(readers, "Lines", Lines, raising=False)
    monkeypatch.setitem(READERS, "xyz", ReaderFormat("xyz", "xyz lines", "Lines",
                                                      lambda p: p.is_dir() and any(p.glob("*.xyz")), ("scale",)))
    assert detect_format(folder) == "xyz"
    reader = open_dataset(folder, scale=2.0, poses="ignored: points only")
    assert isinstance(reader, Lines) and reader.scale == 2.0
