"""Scene-flow input (issue 16, item 2): PCD fields vx vy vz, D-BKI's SemanticKITTI flow files, numpy and
torch arrays (scan_input.as_flow), and the refusal of a spatiotemporal run on a dataset without flow."""
import numpy as np
import pytest
from pypcd4 import Encoding

from tibki import MapConfig, ScanError
from tibki.readers import KittiSequence, PcdFolder, Scan, open_dataset
from tibki.core.scan_input import as_flow

from dataset_writers import write_dbki_kitti_sequence, write_pcd
from test_readers import ascii_pcd, rotation_z


# --- PCD folders -------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd_vx_vy_vz_fields_are_the_scan_flow(tmp_path, rng, encoding):
    points = (rng.random((40, 3)) * 4 + 1).astype(np.float32)
    flow = rng.normal(0, 0.3, (40, 3)).astype(np.float32)
    flow[7] = [np.nan, 0.1, 0.2]  # kept: the map drops and counts such points
    labels = np.arange(40) % 3 + 1
    write_pcd(tmp_path / "scan_1.pcd", points, (1, 2, 0.5, 1, 0, 0, 0), labels=labels, flow=flow, encoding=encoding)
    text = (tmp_path / "scan_1.pcd").read_bytes()
    assert b"FIELDS x y z vx vy vz label\n" in text  # D-BKI's point layout (XYZFlowL)
    folder = PcdFolder(tmp_path)
    assert folder.has_flow
    scan = folder[0]
    assert scan.flow.dtype == np.float32 and scan.flow.shape == (40, 3)
    np.testing.assert_array_equal(scan.flow, flow)  # NaN where the file has NaN
    np.testing.assert_array_equal(scan.points, points)
    assert scan.labels.tolist() == labels.tolist()


def test_a_static_map_fuses_scans_with_flow_without_it(tmp_path, rng, make_map):
    write_pcd(tmp_path / "scan_1.pcd", rng.random((30, 3)) + 1, (0, 0, 0, 1, 0, 0, 0), labels=np.full(30, 1),
              flow=np.ones((30, 3)))
    scan = PcdFolder(tmp_path)[0]
    assert "flow" not in scan.map_arguments(make_map(MapConfig(num_class=3)))
    assert scan.insert_into(make_map(MapConfig(num_class=3))).points_in == 30


def test_pcd_without_flow_fields_has_none(tmp_path, rng):
    write_pcd(tmp_path / "scan_1.pcd", rng.random((10, 3)) + 1, (0, 0, 0, 1, 0, 0, 0))
    folder = PcdFolder(tmp_path)
    assert not folder.has_flow and folder[0].flow is None


def test_pcd_flow_with_a_missing_component_names_file_and_fields(tmp_path):
    path = ascii_pcd(tmp_path / "partial.pcd", ["1 2 3 0.1 0.2 1"], fields="x y z vx vy label", types="F F F F F U")
    with pytest.raises(ScanError, match=r"partial.pcd' has flow field\(s\) \['vx', 'vy'\] but lacks \['vz'\]"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "only_vz.pcd", ["1 2 3 0.1"], fields="x y z vz", types="F F F F")
    with pytest.raises(ScanError, match=r"only_vz.pcd' has flow field\(s\) \['vz'\] but lacks \['vx', 'vy'\]"):
        PcdFolder.read(path)


def test_pcd_flow_that_is_not_a_number_names_file_line_and_field(tmp_path):
    rows = ["1 2 3 0.1 0.2 0.3 1", "1 2 3 fast 0.2 0.3 1"]
    path = ascii_pcd(tmp_path / "word.pcd", rows, fields="x y z vx vy vz label", types="F F F F F F U")
    with pytest.raises(ScanError, match=r"word.pcd' line 13: a value is not a number: field 'vx' holds 'fast'"):
        PcdFolder.read(path)
    rows = ["1 2 3 0.1 0.2 0.3 0.4"]
    path = ascii_pcd(tmp_path / "count.pcd", rows, fields="x y z vx vy vz", types="F F F F F F")
    text = path.read_text().replace("COUNT 1 1 1 1 1 1", "COUNT 1 1 1 2 1 1")
    path.write_text(text)
    with pytest.raises(ScanError, match=r"count.pcd': field 'vx' must have COUNT 1, it has 2"):
        PcdFolder.read(path)


def test_pcd_integer_flow_fields_are_read_as_numbers(tmp_path):
    path = ascii_pcd(tmp_path / "ints.pcd", ["1 2 3 1 -2 0"], fields="x y z vx vy vz", types="F F F I I I")
    np.testing.assert_array_equal(PcdFolder.read(path).flow, [[1, -2, 0]])


def test_write_pcd_folder_writes_flow_in_the_world_frame(tmp_path, rng):
    from tibki.sim import write_pcd_folder

    pose = np.eye(4)
    pose[:3, :3] = rotation_z(np.pi / 2)
    pose[:3, 3] = [5.0, -1.0, 0.5]
    points = (rng.random((30, 3)) * 3 + 1).astype(np.float32)
    flow = rng.normal(0, 0.5, (30, 3)).astype(np.float32)
    sensor = Scan(points=points, pose=pose, world_frame=False, flow=flow, labels=np.full(30, 2))
    world = Scan(points=points + 10, pose=pose, flow=flow)
    plain = Scan(points=points + 10, pose=pose)
    folder = write_pcd_folder([sensor, world, plain], tmp_path / "pcd")
    first, second, third = PcdFolder(folder)
    np.testing.assert_allclose(first.points, points @ pose[:3, :3].T + pose[:3, 3], atol=1e-5)
    np.testing.assert_allclose(first.flow, flow @ pose[:3, :3].T, atol=1e-6)  # rotated with the points
    np.testing.assert_allclose(first.flow[:, 0], -flow[:, 1], atol=1e-6)
    assert first.labels.tolist() == [2] * 30
    np.testing.assert_array_equal(second.flow, flow)  # world-frame scans are written as they are
    assert third.flow is None and b"vx" not in (folder / "scan_3.pcd").read_bytes()


# --- SemanticKITTI with D-BKI's flow files -------------------------------------------------------------
def dbki_sequence(tmp_path, rng, count=2, flows=None):
    """A D-BKI-layout sequence of `count` scans (classes 10 → 1, 40 → 2, 0 unlabelled) and its label map."""
    points = [(rng.random((50, 3)) * 5 + 1).astype(np.float32) for _ in range(count)]
    raw = [np.where(np.arange(50) % 5 == 0, 0, np.where(np.arange(50) % 2, 10, 40)) for _ in range(count)]
    flows = [rng.normal(0, 0.4, (50, 3)).astype(np.float32) for _ in range(count)] if flows is None else flows
    poses = np.tile(np.eye(4), (count, 1, 1))
    for i in range(count):  # every scan turned and moved: flow in the wrong frame would show
        poses[i, :3, :3] = rotation_z(0.7 * (i + 1))
        poses[i, :3, 3] = [3.0 * i, 1.0, 0.2 * i]
    folder = write_dbki_kitti_sequence(tmp_path / "04", points, poses, raw, flows)
    label_map = tmp_path / "map.yaml"
    label_map.write_text("learning_map:\n  0: 0\n  10: 1\n  40: 2\n")
    return folder, label_map, points, raw, flows, poses


def test_kitti_flow_files_are_read_in_the_lidar_frame_with_the_labels_filter(tmp_path, rng):
    folder, label_map, points, raw, flows, poses = dbki_sequence(tmp_path, rng)
    flows[1][3, 0] = np.nan
    (folder / "predictions" / "000001.bin").write_bytes(flows[1].tobytes())
    reader = open_dataset(folder, label_map=label_map)  # only predictions/ there: read without naming it
    assert isinstance(reader, KittiSequence) and reader.labels == "predictions" and reader.has_flow
    keep = raw[1] > 0
    scan = reader[1]
    assert not scan.world_frame
    np.testing.assert_array_equal(scan.points, points[1][keep])
    np.testing.assert_array_equal(scan.flow, flows[1][keep])  # not rotated: the map applies the pose to both
    np.testing.assert_allclose(scan.pose, poses[1], atol=1e-9)
    assert scan.labels.tolist() == np.where(raw[1][keep] == 10, 1, 2).tolist()
    assert np.isnan(scan.flow[2]).any() and np.isnan(scan.flow).sum() == 1  # point 3 is the third kept


def test_kitti_flow_stays_with_its_points_when_sensor_origin_returns_are_dropped(tmp_path, rng):
    folder, label_map, points, raw, flows, _ = dbki_sequence(tmp_path, rng, count=1)
    points[0][[1, 2]] = 0.0  # invalid returns; both labelled (1 and 2 are not multiples of 5)
    (folder / "velodyne" / "000000.bin").write_bytes(
        np.column_stack([points[0], np.ones(50)]).astype(np.float32).tobytes())
    scan = KittiSequence(folder, labels="predictions", label_map=label_map)[0]
    keep = raw[0] > 0
    keep[[1, 2]] = False
    assert scan.dropped_sensor_origin == 2
    np.testing.assert_array_equal(scan.points, points[0][keep])
    np.testing.assert_array_equal(scan.flow, flows[0][keep])


def test_kitti_flow_option_and_plain_labels(tmp_path, rng):
    folder, label_map, *_ = dbki_sequence(tmp_path, rng)
    off = KittiSequence(folder, labels="predictions", label_map=label_map, flow=False)
    assert not off.has_flow and off[0].flow is None
    assert KittiSequence(folder, labels="predictions", label_map=label_map, flow=True).has_flow
    assert not KittiSequence(folder).has_flow  # plain KITTI: no label folder, no flow
    for name in (folder / "predictions").glob("*.bin"):
        name.unlink()
    auto = KittiSequence(folder, labels="predictions", label_map=label_map)
    assert not auto.has_flow and auto[0].flow is None and auto[0].labels is not None
    with pytest.raises(ScanError, match=r"'.*04/predictions' holds no flow files \(NNNNNN.bin, 3 float32"):
        KittiSequence(folder, labels="predictions", label_map=label_map, flow=True)
    with pytest.raises(ScanError, match=r"KITTI sequence '.*04': flow files are read from the label folder"):
        KittiSequence(folder, flow=True)


def test_kitti_flow_file_of_the_wrong_size_names_file_and_both_counts(tmp_path, rng):
    flows = [np.zeros((50, 3), np.float32), np.zeros((49, 3), np.float32)]
    folder, label_map, *_ = dbki_sequence(tmp_path, rng, flows=flows)
    reader = KittiSequence(folder, labels="predictions", label_map=label_map)
    assert reader[0].flow.shape == (40, 3)
    with pytest.raises(ScanError, match=r"flow file '.*predictions/000001.bin' holds 49 flow vectors \(588 bytes\) "
                                        r"where scan '.*velodyne/000001.bin' has 50 points"):
        reader[1]
    (folder / "predictions" / "000001.bin").write_bytes(bytes(50 * 8))  # 2 floats per point, as x y only
    with pytest.raises(ScanError, match=r"000001.bin' holds 33.3333 flow vectors \(400 bytes\) where scan "
                                        r"'.*000001.bin' has 50 points: it needs 3 float32 \(vx vy vz\) per point"):
        reader[1]


def test_kitti_flow_file_missing_for_one_scan_is_named(tmp_path, rng):
    folder, label_map, *_ = dbki_sequence(tmp_path, rng, flows=[np.zeros((50, 3)), None])
    reader = KittiSequence(folder, labels="predictions", label_map=label_map)
    with pytest.raises(ScanError, match=r"flow file '.*predictions/000001.bin' is missing"):
        reader[1]


# --- numpy and torch arrays -----------------------------------------------------------------------------
def test_as_flow_takes_numeric_arrays_of_the_scan_shape():
    flow = np.array([[0.1, 0.2, 0.3], [np.nan, 0, 1]], np.float32)
    out = as_flow(flow, 2, 3)
    assert out.shape == (2, 3) and out.dtype.kind == "f"
    np.testing.assert_array_equal(out, flow)  # NaN kept for the map to count
    np.testing.assert_array_equal(as_flow([[1, 2], [3, 4]], 2, 2), [[1, 2], [3, 4]])
    np.testing.assert_array_equal(as_flow(np.ones((3, 2), np.int16), 3, 2), np.ones((3, 2)))


@pytest.mark.parametrize("flow, message", [
    (np.zeros((5, 3)), r"flow must have shape \(4, 3\): one 3-D vector per point of the scan, got \(5, 3\)"),
    (np.zeros((4, 2)), r"flow must have shape \(4, 3\): one 3-D vector per point of the scan, got \(4, 2\)"),
    (np.zeros(12), r"flow must have shape \(4, 3\): .* got \(12,\)"),
    (np.array([["a", "b", "c"]] * 4), r"flow must be numeric, got dtype <U1"),
    (np.zeros((4, 3), bool), r"flow must be numeric, got dtype bool"),
])
def test_as_flow_refuses_other_shapes_and_dtypes(flow, message):
    with pytest.raises(ScanError, match=message):
        as_flow(flow, 4, 3)


def test_as_flow_takes_torch_tensors():
    torch = pytest.importorskip("torch")
    flow = torch.tensor([[0.5, -0.5, 0.0], [1.0, 2.0, 3.0]], dtype=torch.float64)
    np.testing.assert_array_equal(as_flow(flow, 2, 3), [[0.5, -0.5, 0], [1, 2, 3]])
    with pytest.raises(ScanError, match=r"flow must have shape \(3, 3\).*got \(2, 3\)"):
        as_flow(flow, 3, 3)


# --- the CLI refuses a spatiotemporal run without flow -------------------------------------------------------
def test_spatiotemporal_fuse_of_a_dataset_without_flow_is_refused_before_fusing(tmp_path, rng):
    from test_readers import run_fuse

    (tmp_path / "pcd").mkdir()
    write_pcd(tmp_path / "pcd" / "scan_1.pcd", rng.random((20, 3)) + 1, (0, 0, 0, 1, 0, 0, 0))
    out = tmp_path / "out"
    result = run_fuse(tmp_path / "pcd", "-o", out, "--spatiotemporal", "--num-class", "3")
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: '") and "pcd' (pcd) carries no scene flow" in lines[0]
    assert "vx vy vz" in lines[0] and "predictions" in lines[0]
    assert not out.exists()  # refused before the run made anything


def test_forgetting_per_second_on_a_dataset_without_times_is_refused_before_fusing(tmp_path, rng):
    from test_readers import run_fuse

    (tmp_path / "pcd").mkdir()
    write_pcd(tmp_path / "pcd" / "scan_1.pcd", rng.random((20, 3)) + 1, (0, 0, 0, 1, 0, 0, 0))
    out = tmp_path / "out"
    result = run_fuse(tmp_path / "pcd", "-o", out, "--forget-half-life", "2", "--forget-unit", "seconds")
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "has no scan times in seconds" in lines[0] and "--forget-unit scans" in lines[0]
    assert not out.exists()


def test_plan_accepts_a_spatiotemporal_run_on_datasets_with_flow(tmp_path, rng):
    from tibki.core.errors import TibkiError
    from tibki.run.fusion import plan_run

    folder, label_map, *_ = dbki_sequence(tmp_path, rng)
    spatiotemporal = dict(spatiotemporal=True, num_class=3, moving_classes=[1])
    plan = plan_run(folder, "semantickitti", dict(labels="predictions", label_map=label_map),
                    overrides=spatiotemporal, outdir=tmp_path / "o")
    assert plan.reader.has_flow and plan.config.spatiotemporal
    with pytest.raises(TibkiError, match=r"04' \(semantickitti\) carries no scene flow"):
        plan_run(folder, "semantickitti", dict(labels="predictions", label_map=label_map, flow=False),
                 overrides=spatiotemporal, outdir=tmp_path / "o")
    pcd = tmp_path / "pcd"
    pcd.mkdir()
    write_pcd(pcd / "scan_1.pcd", rng.random((20, 3)) + 1, (0, 0, 0, 1, 0, 0, 0), flow=np.zeros((20, 3)))
    assert plan_run(pcd, overrides=spatiotemporal, outdir=tmp_path / "p").reader.has_flow
    assert not plan_run(pcd, overrides=dict(num_class=3), outdir=tmp_path / "q").config.spatiotemporal


def test_a_stride_with_scene_flow_is_noted(tmp_path, rng):
    # a scan's flow spans one scan interval: with --stride the fused scans are several intervals apart
    from tibki.run.fusion import plan_run

    for i in range(4):
        write_pcd(tmp_path / f"scan_{i + 1}.pcd", rng.random((20, 3)) + 1, (i * 0.1, 0, 0.5, 1, 0, 0, 0),
                  labels=np.full(20, 1), flow=np.full((20, 3), 0.1))
    overrides = dict(spatiotemporal=True, num_class=3, moving_classes=[1])
    noted = plan_run(tmp_path, overrides=overrides, stride=2).notes
    assert any("--stride 2 with scene flow" in line for line in noted), noted
    assert not any("--stride" in line for line in plan_run(tmp_path, overrides=overrides).notes)
    assert not any("--stride" in line for line in plan_run(tmp_path, stride=2).notes)  # a static map ignores flow
