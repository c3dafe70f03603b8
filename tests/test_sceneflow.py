"""Scene flow estimated from the scans (issue 25, point 3; tibki.sceneflow): hand-worked motions of boxes of
points, the fallbacks, the frames, the refusals, `tibki fuse … --flow estimate`, and the estimate against the
simulator's exact flow on a small moving world."""
import json

import numpy as np
import pytest

from tibki import ConfigError, TibkiError
from tibki.readers import Scan, ScanList
from tibki.sceneflow import EstimatedFlowReader, FlowEstimation, with_estimated_flow

CAR, PERSON, WALL = 4, 5, 1
MOVING = (CAR, PERSON)


def box_surface(size, centre, spacing=0.1) -> np.ndarray:
    """Points on the six faces of an axis-aligned box (an object's whole surface, as no real scan sees it:
    registration of the same points moved is exact)."""
    axes = [np.arange(-s / 2, s / 2 + 1e-9, spacing) for s in size]
    faces = []
    for a in range(3):
        b, c = [i for i in range(3) if i != a]
        u, v = np.meshgrid(axes[b], axes[c], indexing="ij")
        for side in (-size[a] / 2, size[a] / 2):
            face = np.zeros((u.size, 3))
            face[:, a], face[:, b], face[:, c] = side, u.ravel(), v.ravel()
            faces.append(face)
    return np.unique(np.round(np.concatenate(faces), 6), axis=0) + np.asarray(centre, float)


def wall(x0=-5.0, x1=15.0, y=-4.0, spacing=0.1) -> np.ndarray:
    x, z = np.meshgrid(np.arange(x0, x1, spacing), np.arange(0.0, 2.0, spacing), indexing="ij")
    return np.column_stack([x.ravel(), np.full(x.size, y), z.ravel()])


def rotation_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def world_scan(parts, index=0, pose=None) -> Scan:
    """A world-frame Scan of (points, label) parts."""
    points = np.concatenate([p for p, _ in parts])
    labels = np.concatenate([np.full(len(p), label) for p, label in parts])
    return Scan(points=points.astype(np.float32), pose=np.eye(4) if pose is None else pose, labels=labels,
                timestamp=0.1 * index, source=f"scan {index}")


def moved(points, rotation, shift, about):
    return (points - about) @ rotation.T + about + shift


def test_a_driving_box_gets_its_motion_and_a_parked_box_none():
    car, parked = box_surface((4.0, 1.8, 1.5), (1, 1, 0.75)), box_surface((4.0, 1.8, 1.5), (3, 6, 0.75))
    step = np.array([0.6, 0.2, 0.0])
    scans = [world_scan([(car + i * step, CAR), (parked, CAR), (wall(), WALL)], i) for i in range(3)]
    estimated = with_estimated_flow(scans, MOVING)
    for scan in estimated:
        flow = scan.flow.astype(np.float64)
        n = len(car)
        np.testing.assert_allclose(flow[:n], np.tile(step, (n, 1)), atol=2e-3)  # the last scan: as it came
        np.testing.assert_allclose(flow[n:2 * n], 0.0, atol=2e-3)  # parked: stays
        assert not flow[2 * n:].any()  # the wall's class never moves


def test_a_run_in_order_reads_each_scan_once():
    """The reader keeps the last three scans with their objects: scan i, and its neighbours i ± 1."""
    car = box_surface((4.0, 1.8, 1.5), (1, 1, 0.75))
    scans = [world_scan([(car + i * np.array([0.6, 0.0, 0.0]), CAR), (wall(), WALL)], i) for i in range(5)]

    class CountingList(ScanList):
        reads = []

        def __getitem__(self, index):
            self.reads.append(index)
            return super().__getitem__(index)

    reader = EstimatedFlowReader(CountingList(scans), FlowEstimation(MOVING))
    flows = [reader[i].flow for i in range(len(reader))]
    assert sorted(CountingList.reads) == list(range(len(scans)))
    np.testing.assert_allclose(flows[2][:len(car)], np.tile([0.6, 0.0, 0.0], (len(car), 1)), atol=2e-3)


def test_a_turning_box_gets_each_points_rigid_motion():
    car = box_surface((4.0, 1.8, 1.5), (1, 1, 0.75))  # (clear of the sensor origin, which a Scan drops)
    turn, shift, about = rotation_z(8.0), np.array([0.8, 0.3, 0.0]), np.array([1.0, 1.0, 0.75])
    scans = [world_scan([(car, CAR), (wall(), WALL)], 0),
             world_scan([(moved(car, turn, shift, about), CAR), (wall(), WALL)], 1)]
    flow = with_estimated_flow(scans, MOVING)[0].flow[:len(car)].astype(np.float64)
    expected = moved(car, turn, shift, about) - car  # T·p − p: the points far from the centre move more
    np.testing.assert_allclose(flow, expected, atol=5e-3)
    assert np.ptp(np.linalg.norm(expected, axis=1)) > 0.2  # (so a translation alone would fail)


def test_an_object_gone_from_the_next_scan_moves_on_as_it_came_and_one_seen_once_stays():
    person = box_surface((0.5, 0.5, 1.7), (1, 1, 0.85))
    step = np.array([0.0, 0.3, 0.0])
    lone = box_surface((0.5, 0.5, 1.7), (8, 0, 0.85))
    scans = [world_scan([(person, PERSON), (wall(), WALL)], 0),
             world_scan([(person + step, PERSON), (lone, PERSON), (wall(), WALL)], 1),  # lone: only here
             world_scan([(wall(), WALL)], 2)]  # the person is hidden
    estimated = with_estimated_flow(scans, MOVING)
    n = len(person)
    np.testing.assert_allclose(estimated[1].flow[:n], np.tile(step, (n, 1)), atol=2e-3)  # from scan 0
    assert not estimated[1].flow[n:n + len(lone)].any()  # matched in neither neighbour: no flow
    np.testing.assert_allclose(estimated[0].flow[:n], np.tile(step, (n, 1)), atol=2e-3)


def test_mislabelled_points_on_a_wall_stay_although_like_points_lie_along_it():
    """A segmentation's stray car labels on a wall: the cluster fits the next scan's wall where it is, while
    a cluster of the same shape shifted along the wall would fit the stray labels there just as well."""
    surface = wall()
    stray = (surface[:, 0] > 2.0) & (surface[:, 0] < 2.5) & (surface[:, 2] < 0.5)
    shifted = (surface[:, 0] > 3.5) & (surface[:, 0] < 4.0) & (surface[:, 2] < 0.5)
    scans = []
    for i, cars in enumerate((stray, shifted)):
        labels = np.where(cars, CAR, WALL)
        scans.append(Scan(points=surface.astype(np.float32), pose=np.eye(4), labels=labels, source=f"scan {i}"))
    flow = with_estimated_flow(scans, MOVING)[0].flow
    assert np.abs(flow).max() < 1e-3


def test_flow_of_sensor_frame_scans_is_in_the_sensor_frame():
    car = box_surface((4.0, 1.8, 1.5), (5, 0, 0.75))
    step = np.array([0.5, 0.0, 0.0])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation_z(90.0), (1.0, 2.0, 0.0)
    inverse = np.linalg.inv(pose)
    scans = []
    for i in range(2):
        world = np.concatenate([car + i * step, wall()])
        sensor = world @ inverse[:3, :3].T + inverse[:3, 3]
        labels = np.r_[np.full(len(car), CAR), np.full(len(world) - len(car), WALL)]
        scans.append(Scan(points=sensor.astype(np.float32), pose=pose, labels=labels, world_frame=False))
    flow = with_estimated_flow(scans, MOVING)[0].flow[:len(car)].astype(np.float64)
    np.testing.assert_allclose(flow @ pose[:3, :3].T, np.tile(step, (len(car), 1)), atol=2e-3)


def test_moves_farther_than_max_step_are_no_match():
    car = box_surface((4.0, 1.8, 1.5), (1, 1, 0.75))
    scans = [world_scan([(car + i * np.array([3.0, 0, 0]), CAR)], i) for i in range(2)]
    assert np.abs(with_estimated_flow(scans, MOVING)[0].flow).max() > 2.9
    assert not with_estimated_flow(scans, MOVING, max_step=2.0)[0].flow.any()


def test_a_far_object_of_few_points_moves_and_stray_labels_on_a_wall_stay():
    """Three returns of a far car are registered like any cluster; four stray car labels on a wall, which any
    shift would fit as well, lie on a surface both neighbouring scans see and keep flow 0 (on_surfaces)."""
    far = np.array([[20.0, 5.0, 0.5], [20.1, 5.0, 0.9], [20.0, 5.1, 1.3]])
    step = np.array([1.5, 0.0, 0.0])
    surface = wall(y=-6.0)
    stray = surface[:4]
    scans = [world_scan([(far + i * step, CAR), (stray, CAR), (surface[4:], WALL)], i) for i in range(4)]
    for scan in with_estimated_flow(scans, MOVING):
        np.testing.assert_allclose(scan.flow[:3], np.tile(step, (3, 1)), atol=1e-3)
        assert not scan.flow[3:].any()


def test_refusals_name_what_is_missing():
    with pytest.raises(ConfigError, match="moving classes ≥ 1"):
        FlowEstimation((0,))
    with pytest.raises(ConfigError, match="max_step must be > 0"):
        FlowEstimation(MOVING, max_step=0)
    unlabelled = [Scan(points=np.ones((5, 3), np.float32), pose=np.eye(4), source="a.pcd")]
    with pytest.raises(TibkiError, match="a.pcd: --flow estimate finds moving objects by their labels"):
        with_estimated_flow(unlabelled, MOVING)
    flat = ScanList([Scan(points=np.ones((5, 2), np.float32), pose=np.eye(3), labels=np.ones(5))], dim=2)
    with pytest.raises(TibkiError, match="in 3-D"):
        EstimatedFlowReader(flat, FlowEstimation(MOVING))


# --- the CLI (a run that fuses builds spatiotemporal trees: it is in test_dynamics.py's child process) -----
@pytest.fixture(scope="module")
def moving_folder(tmp_path_factory):
    """A PCD folder of a small moving street (16 × 512 beams, 6 scans) without flow fields."""
    from tibki import sim
    from tibki.sim.writers import write_pcd

    world = sim.moving_scene("street", 0, "moving", scans=6)
    lidar = sim.Lidar(beams=16, azimuths=512, max_range=20.0)
    scans = sim.simulate(world, lidar, world.sensor_poses(6), seed=0)
    return write_unflowed_folder(scans, tmp_path_factory.mktemp("street")), scans, world


def write_unflowed_folder(scans, folder):
    """The scans as a PCD folder with labels and no flow fields."""
    from tibki.sim.writers import viewpoint_of, write_pcd

    folder.mkdir(parents=True, exist_ok=True)
    for i, scan in enumerate(scans, 1):
        write_pcd(folder / f"scan_{i}.pcd", scan.points, viewpoint_of(scan.pose), scan.labels)
    return folder


@pytest.mark.parametrize("options, message", [
    (["--num-class", "6", "--moving-classes", "4,5"], "add --spatiotemporal"),
    (["--spatiotemporal", "--num-class", "2", "--moving-classes", "1"], "needs --num-class > 2"),
    (["--spatiotemporal", "--num-class", "6", "--moving-classes", "0"], "naming classes ≥ 1"),
    (["--spatiotemporal", "--num-class", "6", "--moving-classes", "4", "--flow", "guess"], "--flow must be one of"),
])
def test_fuse_refuses_flow_estimation_it_cannot_do(tmp_path, moving_folder, options, message):
    from test_readers import run_fuse

    folder = moving_folder[0]
    flow = [] if "--flow" in options else ["--flow", "estimate"]
    result = run_fuse(folder, "-o", tmp_path / "out", *options, *flow)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.output
    assert not (tmp_path / "out").exists()


def test_estimated_flow_is_near_the_exact_flow_on_a_moving_street(moving_folder):
    """The simulator's exact flow is the truth: on the points of moving classes that move, the median
    end-point error is a fraction of the mean speed, and parked or mislabelled points mostly stay."""
    from tibki import sim

    _, scans, _ = moving_folder
    estimated = with_estimated_flow(scans, sim.MOVING_CLASSES)
    exact = np.concatenate([s.flow[np.isin(s.labels, sim.MOVING_CLASSES)] for s in scans]).astype(np.float64)
    guess = np.concatenate([e.flow[np.isin(s.labels, sim.MOVING_CLASSES)] for s, e in zip(scans, estimated)])
    speed, error = np.linalg.norm(exact, axis=1), np.linalg.norm(guess - exact, axis=1)
    moves = speed > 0.01
    assert moves.sum() > 500
    assert np.median(error[moves]) < 0.25 * speed[moves].mean()
    assert np.mean(error[~moves] < 0.1) > 0.8
