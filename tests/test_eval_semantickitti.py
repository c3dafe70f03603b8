"""`tibki eval` with a SemanticKITTI sequence as truth: the semantic BKI authors' protocol on a drive
whose answers are known, and the errors of a bad sequence or label map."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

import tibki
from tibki.run.cli import app
from tibki.evaluation.metrics import confusion
from tibki.sim.writers import write_kitti_sequence

runner = CliRunner()
RES = 0.5
# raw SemanticKITTI classes and the training ids the label map gives them
LABEL_MAP = """labels:
  0: unlabeled
  1: outlier
  10: car
  40: road
  50: building
learning_map:
  0: 0
  1: 0
  10: 1
  40: 2
  50: 3
learning_map_inv:
  0: 0
  1: 10
  2: 40
  3: 50
"""
RAW_OF_TRAIN = {0: 0, 1: 10, 2: 40, 3: 50}
# voxel key → counts (free, car, road, building): each voxel's class of largest α is chosen, and so is
# its state under either state rule (α far from a tie, occupancy marginal far from the thresholds)
VOXELS = {(2, 0, 0): [0.0, 20.0, 1.0, 0.0],     # car
          (3, 0, 0): [0.0, 1.0, 20.0, 0.0],     # road
          (4, 0, 0): [0.0, 0.0, 1.0, 20.0],     # building
          (5, 0, 0): [20.0, 0.0, 0.0, 0.0]}     # free: predicts 0
UNSEEN = (9, 0, 0)                              # no counts: predicts 0


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(x, angle):
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = _rotation_z(angle), [x, 1.0, 0.5]
    return pose


def _drive(rng):
    """Two scans of world points in the chosen voxels (and one unseen), truth classes mixed so that every
    case happens: right, wrong, predicted 0 on a labelled point, class-0 truth."""
    voxel_truth = [((2, 0, 0), [1] * 6 + [2] * 2 + [0] * 3),   # car voxel: 6 right, 2 road wrong, 3 unlabelled
                   ((3, 0, 0), [2] * 5 + [1]),                # road voxel: 5 right, 1 car wrong
                   ((4, 0, 0), [3] * 4 + [2] * 1),            # building voxel
                   ((5, 0, 0), [1] * 2 + [3]),                # free voxel: all labelled points get 0
                   (UNSEEN, [2] * 3)]                        # unseen: 0
    points, labels = [], []
    for key, classes in voxel_truth:
        for c in classes:
            points.append((np.array(key) + rng.uniform(0.1, 0.9, 3)) * RES)
            labels.append(c)
    points, labels = np.array(points), np.array(labels)
    order = rng.permutation(len(points))
    points, labels = points[order], labels[order]
    half = len(points) // 2
    return [(points[:half], labels[:half]), (points[half:], labels[half:])]


def _write_sequence(folder, scans, label_files=True):
    poses = [_pose(0.3, 0.2), _pose(-0.7, -1.1)]
    tr = np.eye(4)
    tr[:3, :3] = _rotation_z(0.5)  # a LiDAR-to-camera rotation: the reader must undo it
    tr[:3, 3] = [0.1, -0.2, 0.05]
    sensor = [(points - pose[:3, 3]) @ pose[:3, :3] for (points, _), pose in zip(scans, poses)]
    raw = [np.vectorize(RAW_OF_TRAIN.get)(labels) for _, labels in scans] if label_files else None
    return write_kitti_sequence(folder, sensor, np.stack(poses), tr=tr, labels=raw)


@pytest.fixture
def known_map(make_map, tmp_path):
    m = make_map(tibki.MapConfig(num_class=4, resolution=RES, ell=2 * RES))
    m.add_counts(np.array(list(VOXELS)), np.array(list(VOXELS.values())))
    path = tmp_path / "known.npz"
    m.save(path)
    return path


def _predicted(points):
    keys = np.floor(points / RES).astype(int)
    return np.array([int(np.argmax(VOXELS[tuple(k)])) if tuple(k) in VOXELS else 0 for k in keys])


def test_sequence_truth_gives_the_authors_table(known_map, tmp_path, rng):
    scans = _drive(rng)
    sequence = _write_sequence(tmp_path / "08", scans)
    (tmp_path / "labels.yaml").write_text(LABEL_MAP)
    result = runner.invoke(app, ["eval", str(known_map), "--truth", str(sequence), "--label-map",
                                 str(tmp_path / "labels.yaml"), "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    out = json.loads((tmp_path / "r.json").read_text())
    # by hand: one confusion matrix over both scans, truth 0 dropped
    truth = np.concatenate([labels for _, labels in scans])
    predicted = np.concatenate([_predicted(points) for points, _ in scans])
    keep = truth != 0
    conf = confusion(predicted[keep], truth[keep], 4)
    tp = np.diag(conf)
    iou = tp / (conf.sum(0) + conf.sum(1) - tp)
    np.testing.assert_allclose(out["known"]["iou"][1:], iou[1:])
    assert out["known"]["miou"] == pytest.approx(iou[1:].mean())
    assert out["known"]["accuracy"] == pytest.approx(tp[1:].sum() / keep.sum())
    assert out["points"] == keep.sum() and out["scans"] == 2
    assert out["classes"] == ["unlabeled", "car", "road", "building"]
    assert out["truth_points"][1:] == [int(np.sum(truth == c)) for c in (1, 2, 3)]
    # the numbers of the case: car 6 / (6 + 1 + 2 + 2) etc. (a hand check of the hand check)
    np.testing.assert_allclose(iou[1:], [6 / 11, 5 / 12, 4 / 6])
    assert "2 road" in result.output and "mIoU" in result.output and "accuracy" in result.output


def test_labelled_points_get_names_from_the_label_map(known_map, tmp_path, rng):
    points, labels = np.concatenate([s[0] for s in _drive(rng)]), np.concatenate([s[1] for s in _drive(rng)])
    np.savetxt(tmp_path / "points.txt", np.column_stack([points, labels]))
    (tmp_path / "labels.yaml").write_text(LABEL_MAP)
    result = runner.invoke(app, ["eval", str(known_map), "--truth", str(tmp_path / "points.txt"),
                                 "--label-map", str(tmp_path / "labels.yaml")])
    assert result.exit_code == 0, result.output
    assert "1 car" in result.output and "3 building" in result.output


def test_a_class_in_neither_truth_nor_prediction_is_na_and_left_out_of_the_mean(make_map, tmp_path):
    m = make_map(tibki.MapConfig(num_class=4, resolution=RES, ell=2 * RES))
    m.add_counts(np.array([[2, 0, 0]]), np.array([[0.0, 20.0, 0.0, 0.0]]))
    m.save(tmp_path / "m.npz")
    np.savetxt(tmp_path / "p.txt", [[1.25, 0.25, 0.25, 1], [1.25, 0.25, 0.25, 2]])
    result = runner.invoke(app, ["eval", str(tmp_path / "m.npz"), "--truth", str(tmp_path / "p.txt"),
                                 "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    out = json.loads((tmp_path / "r.json").read_text())["m"]
    assert out["iou"][1:3] == [0.5, 0.0] and out["iou"][3] is None  # JSON has no NaN: null
    assert out["miou"] == pytest.approx(0.25) and out["accuracy"] == pytest.approx(0.5)
    assert "n/a" in result.output


def test_bad_sequence_or_label_map_is_one_line_naming_the_file(known_map, tmp_path, rng):
    scans = _drive(rng)
    (tmp_path / "labels.yaml").write_text(LABEL_MAP)
    label_map = str(tmp_path / "labels.yaml")

    def run(truth, *extra):
        result = runner.invoke(app, ["eval", str(known_map), "--truth", str(truth), *extra])
        assert result.exit_code == 2 and result.output.startswith("error: "), result.output
        assert len(result.output.strip().splitlines()) == 1, result.output
        return result.output

    bare = _write_sequence(tmp_path / "bare", scans, label_files=False)
    assert f"'{bare}' has no labels/ folder" in run(bare, "--label-map", label_map)
    assert "needs a label map (--label-map" in run(bare)
    labelled = _write_sequence(tmp_path / "seq", scans)
    (labelled / "labels" / "000001.label").unlink()
    assert "000001.label' does not exist" in run(labelled, "--label-map", label_map)
    labelled = _write_sequence(tmp_path / "short", scans)
    (labelled / "labels" / "000000.label").write_bytes(np.zeros(2, np.uint32).tobytes())
    assert "000000.label' has 2 labels for the" in run(labelled, "--label-map", label_map)
    labelled = _write_sequence(tmp_path / "raw", scans)
    (labelled / "labels" / "000000.label").write_bytes(np.full(len(scans[0][1]), 30, np.uint32).tobytes())
    message = run(labelled, "--label-map", label_map)
    assert "000000.label' has raw class 30" in message and "labels.yaml' lacks" in message
    (tmp_path / "three.yaml").write_text(LABEL_MAP.replace("  50: 3\n", "  50: 0\n").replace("  3: 50\n", ""))
    message = run(_write_sequence(tmp_path / "ok", scans), "--label-map", str(tmp_path / "three.yaml"))
    assert "three.yaml' has no class 3" in message
    (tmp_path / "nonames.yaml").write_text(LABEL_MAP.split("learning_map:")[0].replace("labels:", "colors:")
                                           + "learning_map:" + LABEL_MAP.split("learning_map:")[1])
    message = run(tmp_path / "ok", "--label-map", str(tmp_path / "nonames.yaml"))
    assert "nonames.yaml' has no 'labels' mapping" in message
    assert "missing.yaml' does not exist" in run(tmp_path / "ok", "--label-map", str(tmp_path / "missing.yaml"))
    (tmp_path / "five.yaml").write_text(LABEL_MAP.replace("  50: 3\n", "  50: 5\n"))
    message = run(tmp_path / "ok", "--label-map", str(tmp_path / "five.yaml"))
    assert ".label: class 5 does not exist in the map (num_class 4)" in message
    (tmp_path / "ok" / "poses.txt").unlink()
    assert "has no poses.txt" in run(tmp_path / "ok", "--label-map", label_map)


def test_prediction_is_the_class_where_the_map_says_occupied_else_0(make_map, tmp_path):
    """The protocol takes state and class from the map's own query, whatever its state rule: a voxel
    with a class but near a tie with free space predicts its class only if the map calls it occupied."""
    m = make_map(tibki.MapConfig(num_class=4, resolution=RES, ell=2 * RES))
    keys = np.array([[2, 0, 0], [3, 0, 0]])
    m.add_counts(keys, np.array([[0.0, 20.0, 0.0, 0.0], [8.0, 10.0, 0.0, 0.0]]))
    m.save(tmp_path / "m.npz")
    points = (keys + 0.5) * RES
    np.savetxt(tmp_path / "p.txt", np.column_stack([points, [1, 1]]))
    post = m.query(points)
    assert list(post.label) == [1, 1]
    expected_hits = int(np.sum(post.state == 1))
    result = runner.invoke(app, ["eval", str(tmp_path / "m.npz"), "--truth", str(tmp_path / "p.txt"),
                                 "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    out = json.loads((tmp_path / "r.json").read_text())["m"]
    assert out["accuracy"] == pytest.approx(expected_hits / 2) and out["iou"][1] == pytest.approx(expected_hits / 2)
