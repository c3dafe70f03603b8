"""The simulator: exact ray hits, reproducible worlds, sensor effects, and datasets the readers take back."""
import math

import numpy as np
import pytest

from tibki.errors import TibkiError
from tibki.readers import KittiSequence, PcdFolder
from tibki.sim import Lidar, Primitive, World, loop_trajectory, make_world, simulate, simulate_scan
from tibki.sim.trajectory import pose_matrix
from tibki.sim.world import GROUND, MESH_RESOLUTION, SPHERE

CENTER, RADIUS = np.array([5.0, 1.0, 1.5]), 1.2


@pytest.fixture(scope="module")
def plane_and_sphere():
    ground = Primitive("box", (0, 0, -0.5), (60, 60, 1.0), GROUND)  # top face is the plane z = 0
    return World([ground, Primitive("sphere", tuple(CENTER), (RADIUS,) * 3, SPHERE)], 30.0)


def test_ray_hits_equal_analytic_distances_to_plane_and_sphere(plane_and_sphere, rng):
    origin = np.array([0.0, 0.0, 2.0])
    down = rng.normal(size=(500, 3))
    down[:, 2] = -np.abs(down[:, 2]) - 0.3
    down /= np.linalg.norm(down, axis=1, keepdims=True)
    to_sphere = CENTER + rng.normal(scale=0.5, size=(500, 3)) - origin
    to_sphere /= np.linalg.norm(to_sphere, axis=1, keepdims=True)
    directions = np.vstack([down, to_sphere])

    distance, labels = plane_and_sphere.raycast(origin, directions)

    # analytic: plane z = 0, and the nearer root of |o + t·d − c| = r
    t_plane = origin[2] / -directions[:, 2]
    oc = origin - CENTER
    b = directions @ oc
    disc = b * b - (oc @ oc - RADIUS ** 2)
    t_sphere = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_plane = np.where(directions[:, 2] < 0, t_plane, np.inf)
    expected = np.minimum(t_plane, t_sphere)
    on_sphere = t_sphere < t_plane
    grazing = (disc > 0) & (disc < 0.05 * RADIUS ** 2)  # tessellation matters most at the silhouette
    lands = origin[:2] + directions[:, :2] * np.where(np.isfinite(t_plane), t_plane, 0)[:, None]
    plane = ~on_sphere & ~grazing & np.isfinite(t_plane) & np.all(np.abs(lands) < 29.0, axis=1)
    np.testing.assert_allclose(distance[plane], expected[plane], rtol=1e-5, atol=1e-4)
    sagitta = RADIUS * (1 - math.cos(math.pi / MESH_RESOLUTION))  # facets lie inside the sphere by at most this
    sphere = on_sphere & ~grazing
    assert sphere.sum() > 300
    assert np.all(distance[sphere] >= expected[sphere] - 1e-4)
    assert np.all(distance[sphere] <= expected[sphere] + 4 * sagitta)
    assert np.all(labels[plane] == GROUND) and np.all(labels[sphere] == SPHERE)


def test_rays_that_miss_return_inf_and_class_zero(plane_and_sphere):
    distance, labels = plane_and_sphere.raycast((0, 0, 2), [[0, 0, 1.0], [-1.0, 0, 0]])
    assert np.all(np.isinf(distance)) and np.all(labels == 0)


def test_noise_free_scan_points_lie_on_the_world(plane_and_sphere):
    scan = simulate_scan(plane_and_sphere, Lidar(beams=8, azimuths=90, range_noise=0.0), pose_matrix(0, 0, 2, 0.3))
    sdf, nearest = plane_and_sphere.sdf(scan.points)
    assert len(scan.points) > 100
    assert np.abs(sdf).max() < 4 * RADIUS * (1 - math.cos(math.pi / MESH_RESOLUTION)) + 1e-4
    np.testing.assert_array_equal(scan.labels, plane_and_sphere.labels[nearest])


def test_worlds_are_reproducible_and_round_trip_json(tmp_path):
    for name in ("yard", "warehouse", "forest"):
        a, b = make_world(name, seed=3), make_world(name, seed=3)
        assert a.primitives == b.primitives
        assert a.primitives != make_world(name, seed=4).primitives
        a.save(tmp_path / f"{name}.json")
        assert World.load(tmp_path / f"{name}.json").primitives == a.primitives
    with pytest.raises(TibkiError, match="unknown world 'moon'"):
        make_world("moon")
    (tmp_path / "bad.json").write_text("{\"primitives\": [{\"kind\": \"box\"}]}")
    with pytest.raises(TibkiError, match="bad.json"):
        World.load(tmp_path / "bad.json")


def test_trajectory_stays_clear_of_every_solid():
    for name in ("yard", "warehouse", "forest"):
        world = make_world(name, seed=1)
        origins = np.array([p[:3, 3] for p in loop_trajectory(world, 40)])
        sdf, _ = world.sdf(origins)
        assert sdf.min() > 0.5, name


def test_dropout_noise_and_label_confusion(plane_and_sphere, rng):
    pose = pose_matrix(0, 0, 2, 0.0)
    clean = simulate_scan(plane_and_sphere, Lidar(beams=16, azimuths=360, range_noise=0.0), pose, rng)
    noisy = simulate_scan(plane_and_sphere, Lidar(beams=16, azimuths=360, range_noise=0.05, dropout=0.3,
                                                  label_confusion=0.5, report_no_return=True), pose, rng)
    assert 0.6 < len(noisy.points) / len(clean.points) < 0.8
    offsets = noisy.points - pose[:3, 3]
    ranges = np.linalg.norm(offsets, axis=1)
    exact, _ = plane_and_sphere.raycast(pose[:3, 3], offsets / ranges[:, None])
    assert 0.045 < np.std(ranges - exact) < 0.055 and abs(np.mean(ranges - exact)) < 0.005
    _, nearest = plane_and_sphere.sdf(noisy.points)
    wrong = noisy.labels != plane_and_sphere.labels[nearest]
    assert 0.4 < wrong.mean() < 0.6 and noisy.labels.min() >= 1 and noisy.labels.max() <= 6
    assert noisy.free_beams is not None and len(noisy.free_beams) + len(noisy.points) == 16 * 360
    np.testing.assert_allclose(np.linalg.norm(noisy.free_beams - pose[:3, 3], axis=1), 30.0, rtol=1e-5)
    with pytest.raises(TibkiError, match="dropout"):
        Lidar(dropout=1.5)


def test_written_datasets_read_back(tmp_path):
    from tibki.sim import write_kitti, write_pcd_folder

    world = make_world("yard", seed=0)
    scans = simulate(world, Lidar(beams=4, azimuths=64), loop_trajectory(world, 3, fraction=0.3))
    back = list(PcdFolder(write_pcd_folder(scans, tmp_path / "pcd")))
    kitti = list(KittiSequence(write_kitti(scans, tmp_path / "kitti")))
    for scan, pcd, kit in zip(scans, back, kitti):
        np.testing.assert_allclose(pcd.points, scan.points)
        np.testing.assert_array_equal(pcd.labels, scan.labels)
        np.testing.assert_allclose(pcd.pose, scan.pose, atol=1e-9)
        world_points = kit.points @ kit.pose[:3, :3].T + kit.pose[:3, 3]
        np.testing.assert_allclose(world_points, scan.points, atol=1e-4)
