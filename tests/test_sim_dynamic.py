"""The simulator's moving world: paths, the world at time t, exact scene flow, truth at t, the street."""
import json

import numpy as np
import pytest

from tibki.core.errors import TibkiError
from tibki.evaluation import NO_TRUTH, world_truth
from tibki.evaluation.metrics import FREE, OCCUPIED
from tibki.sim import (CAR, DYNAMIC_NUM_CLASSES, PEDESTRIAN, DynamicWorld, Lidar, Mover, Primitive, Waypoints, World,
                       simulate, simulate_scan, straight, street)
from tibki.sim.trajectory import pose_matrix
from tibki.sim.world import GROUND, WALL

VELOCITY, PERIOD = np.array([2.0, 1.0, 0.0]), 0.25
START = np.array([5.0, -1.0, 1.5])  # the 2 m box's centre at t = 0


@pytest.fixture(scope="module")
def box_passing():
    """Ground (top z = 0), a static wall whose face is x = 12, and a 2 m box moving at (2, 1, 0) m/s,
    scanned every 0.25 s."""
    ground = Primitive("box", (0.0, 0.0, -0.5), (60.0, 60.0, 1.0), GROUND)
    wall = Primitive("box", (12.5, 0.0, 2.0), (1.0, 40.0, 4.0), WALL)
    box = Mover(Primitive("box", (0.0, 0.0, 0.0), (2.0, 2.0, 2.0), CAR), straight(START, VELOCITY))
    return DynamicWorld(World([ground, wall], 30.0), [box], scan_period=PERIOD)


def test_flow_on_the_moving_box_is_velocity_times_the_scan_period_and_zero_on_the_wall(box_passing):
    scan = simulate_scan(box_passing, Lidar(beams=16, azimuths=360, range_noise=0.0), pose_matrix(0, 0, 1, 0),
                         index=2)
    assert scan.timestamp == 0.5 and scan.flow.shape == scan.points.shape and scan.flow.dtype == np.float32
    on_box, on_wall = scan.labels == CAR, scan.labels == WALL
    assert on_box.sum() > 50 and on_wall.sum() > 50
    np.testing.assert_array_equal(scan.flow[on_box], np.tile(np.float32(VELOCITY * PERIOD), (on_box.sum(), 1)))
    np.testing.assert_array_equal(scan.flow[~on_box], 0.0)


def test_the_box_at_t_is_where_its_path_says(box_passing):
    scan = simulate_scan(box_passing, Lidar(beams=16, azimuths=360, range_noise=0.0), pose_matrix(0, 0, 1, 0),
                         index=2)
    expected = Primitive("box", tuple(START + VELOCITY * 0.5), (2.0, 2.0, 2.0), CAR)  # (6, −0.5, 1.5)
    assert box_passing.at(0.5).primitives[2] == expected
    hits = scan.points[scan.labels == CAR]
    assert np.abs(expected.sdf(hits)).max() < 1e-4
    at_start = Primitive("box", tuple(START), (2.0, 2.0, 2.0), CAR)
    assert np.abs(at_start.sdf(hits)).max() > 0.4           # not where it stood at t = 0
    assert np.abs(box_passing.at(0.5).sdf(scan.points)[0]).max() < 1e-4  # every hit on the world at t


def test_truth_at_t_holds_the_box_where_it_is_and_frees_where_it_was(box_passing):
    # 0.25 m voxels, centres at (k + ½)·0.25; all at y −0.875, z 1.625 (inside the box's y and z spans at both times)
    old_face, new_far_face, inside_now = (15, -4, 6), (28, -4, 6), (23, -4, 6)  # x 3.875, 7.125, 5.875
    keys = np.array([old_face, new_far_face, inside_now])
    before = world_truth(box_passing.at(0.0), keys, 0.25)
    after = world_truth(box_passing.at(0.5), keys, 0.25)
    # t = 0: box x ∈ [4, 6]; t = 0.5: x ∈ [5, 7]
    assert before.state.tolist() == [OCCUPIED, FREE, OCCUPIED]
    assert after.state.tolist() == [FREE, OCCUPIED, NO_TRUTH]  # 5.875: 0.875 m deep inside the box now
    assert after.label[1] == CAR and before.label[0] == CAR


def test_piecewise_path_waits_then_moves_and_holds_outside_its_times():
    path = Waypoints((0.0, 1.0, 2.0), ((0, 0, 0), (0, 0, 0), (2.0, 0, 0)))
    np.testing.assert_array_equal(path.at(0.5), [0, 0, 0])
    np.testing.assert_array_equal(path.at(1.5), [1.0, 0, 0])
    np.testing.assert_array_equal(path.at(-3.0), [0, 0, 0])
    np.testing.assert_array_equal(path.at(7.0), [2.0, 0, 0])
    mover = Mover(Primitive("cylinder", (9, 9, 9), (0.3, 0.3, 1.8), PEDESTRIAN), path)
    np.testing.assert_array_equal(mover.displacement(0.75, 1.25), [0.5, 0, 0])  # half of it standing, half walking
    assert mover.at(1.5).center == (1.0, 0.0, 0.0) and mover.at(1.5).size == (0.3, 0.3, 1.8)
    assert straight((0, 0, 0), (0, -1.0, 0)).heading(3.0) == pytest.approx(-np.pi / 2)


def test_bad_paths_and_worlds_name_the_problem():
    with pytest.raises(TibkiError, match="strictly increasing"):
        Waypoints((0.0, 0.0), ((0, 0, 0), (1, 0, 0)))
    with pytest.raises(TibkiError, match="one \\(x, y, z\\) position per time"):
        Waypoints((0.0, 1.0), ((0, 0, 0),))
    with pytest.raises(TibkiError, match="scan_period"):
        DynamicWorld(World([], 5.0), [], scan_period=0.0)
    with pytest.raises(TibkiError, match="classes must lie in 1 … 8"):
        DynamicWorld(World([], 5.0), [Mover(Primitive("box", (0, 0, 0), (1, 1, 1), 9), straight((0, 0, 0), (1, 0, 0)))])
    with pytest.raises(TibkiError, match="no sensor path"):
        DynamicWorld(World([], 5.0), []).sensor_poses(2)


def test_label_confusion_draws_from_the_moving_classes_too(box_passing):
    scan = simulate_scan(box_passing, Lidar(beams=16, azimuths=360, label_confusion=0.5), pose_matrix(0, 0, 1, 0),
                         index=1)
    assert scan.labels.min() >= 1 and scan.labels.max() <= DYNAMIC_NUM_CLASSES - 1
    assert PEDESTRIAN in scan.labels  # there is no pedestrian: only a confused label names it


def _inside(primitive, n: int = 6) -> np.ndarray:
    """Points filling a box or cylinder (a grid in its own frame)."""
    u = np.stack(np.meshgrid(*[np.linspace(-0.48, 0.48, n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    local = u * np.asarray(primitive.size) * (2.0 if primitive.kind == "cylinder" else 1.0)
    if primitive.kind == "cylinder":
        local[:, 2] = u[:, 2] * primitive.size[2]
        local = local[np.hypot(local[:, 0], local[:, 1]) <= primitive.size[0]]
    return local @ primitive.rotation.T + np.asarray(primitive.center)


@pytest.mark.parametrize("seed", [0, 1])
def test_street_traffic_never_overlaps_and_keeps_clear_of_the_sensor(seed):
    world = street(seed, scan_period=0.1)
    statics = len(world.static.primitives)
    for i, pose in enumerate(world.sensor_poses(41)):
        frame = world.at(world.scan_time(i))
        assert frame.sdf(pose[:3, 3][None])[0][0] > 1.0
        for m in range(statics, len(frame.primitives)):
            inside = _inside(frame.primitives[m])
            others = [p for j, p in enumerate(frame.primitives) if j != m and p.label != GROUND]
            assert min(p.sdf(inside).min() for p in others) > 0, (seed, i, m - statics)


def test_street_scans_carry_each_movers_exact_flow(tmp_path):
    world = street(0, scan_period=0.2)
    scans = simulate(world, Lidar(beams=16, azimuths=360, range_noise=0.0), world.sensor_poses(4))
    for scan in scans:
        moving = np.isin(scan.labels, [CAR, PEDESTRIAN])
        assert moving.sum() > 20
        np.testing.assert_array_equal(scan.flow[~moving], 0.0)
        moves = np.float32([m.displacement(scan.timestamp, scan.timestamp + 0.2) for m in world.movers])
        assert np.all(np.any(np.all(scan.flow[moving, None, :] == moves[None], axis=2), axis=1))
    # the overtaking car drives at 10 m/s: 2 m per scan; the parked car stands still until 0.4 s
    first = scans[0]
    assert np.any(np.all(first.flow == np.float32([2.0, 0, 0]), axis=1))
    assert np.sum(np.all(first.flow == 0, axis=1) & (first.labels == CAR)) > 5
    np.testing.assert_allclose([s.timestamp for s in scans], [0.0, 0.2, 0.4, 0.6])
    np.testing.assert_allclose(scans[3].origin, [-14.0 + 4.0 * 0.6, -3.0, 1.7])
    world.save(tmp_path / "street.json")
    saved = json.loads((tmp_path / "street.json").read_text())
    assert len(saved["movers"]) == 7 and saved["scan_period"] == 0.2 and saved["static"]["name"] == "street"
    with pytest.raises(TibkiError, match="street.json' is a moving world"):
        World.load(tmp_path / "street.json")   # (tibki eval --truth takes static worlds only)


def test_moving_scans_write_their_flow_as_pcd_fields(box_passing, tmp_path):
    from pypcd4 import PointCloud

    from tibki.sim import write_pcd_folder

    scans = simulate(box_passing, Lidar(beams=8, azimuths=90, range_noise=0.0), [pose_matrix(0, 0, 1, 0)] * 2)
    folder = write_pcd_folder(scans, tmp_path / "pcd")
    cloud = PointCloud.from_path(folder / "scan_2.pcd")
    assert cloud.fields == ("x", "y", "z", "vx", "vy", "vz", "label")   # D-BKI's layout
    data = cloud.numpy()
    np.testing.assert_array_equal(data[:, 3:6], scans[1].flow)
    np.testing.assert_array_equal(data[:, 6], scans[1].labels)
    assert np.any(data[:, 3] == np.float32(0.5))   # the box: 2 m/s for 0.25 s
