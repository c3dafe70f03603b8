"""The simulator: exact ray hits, reproducible worlds, sensor effects, and datasets the readers take back."""

import numpy as np
import pytest

from tibki.core.errors import TibkiError
from tibki.readers import KittiSequence, PcdFolder
from tibki.sim import Lidar, Primitive, World, loop_trajectory, make_world, simulate, simulate_scan
from tibki.sim.trajectory import pose_matrix
from tibki.sim.world import BOX, GROUND, POLE, SPHERE
from without_open3d import open3d_or_skip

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
    lands = origin[:2] + directions[:, :2] * np.where(np.isfinite(t_plane), t_plane, 0)[:, None]
    plane = ~on_sphere & np.isfinite(t_plane) & np.all(np.abs(lands) < 29.0, axis=1)
    assert on_sphere.sum() > 300 and plane.sum() > 300
    # exact surfaces: no tessellation slack, only float32 rounding (at most a few µm at these ranges)
    np.testing.assert_allclose(distance[plane | on_sphere], expected[plane | on_sphere], rtol=0, atol=2e-5)
    assert np.all(labels[plane] == GROUND) and np.all(labels[on_sphere] == SPHERE)


def test_rays_that_miss_return_inf_and_class_zero(plane_and_sphere):
    distance, labels = plane_and_sphere.raycast((0, 0, 2), [[0, 0, 1.0], [-1.0, 0, 0]])
    assert np.all(np.isinf(distance)) and np.all(labels == 0)


def test_noise_free_scan_points_lie_on_the_world(plane_and_sphere):
    scan = simulate_scan(plane_and_sphere, Lidar(beams=8, azimuths=90, range_noise=0.0), pose_matrix(0, 0, 2, 0.3))
    sdf, nearest = plane_and_sphere.sdf(scan.points)
    assert len(scan.points) > 100
    assert np.abs(sdf).max() < 1e-4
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


def test_one_box_in_front_of_the_sensor_by_hand():
    """A 2 m cube whose near face is the plane x = 4, a second cube hidden behind it, and a third
    cube 39 m behind the sensor, beyond the 30 m range. 3 beams (−10°, 0°, +10°) × 4 azimuths
    (0°, 90°, 180°, 270°): only the three beams at azimuth 0 return, on the near face at
    4 / cos(elevation); the one at 180° hits beyond range and the other six hit nothing."""
    world = World([Primitive("box", (5.0, 0.0, 0.0), (2.0, 2.0, 2.0), BOX),
                   Primitive("box", (8.0, 0.0, 0.0), (2.0, 3.0, 3.0), BOX),
                   Primitive("box", (-40.0, 0.0, 0.0), (2.0, 2.0, 2.0), BOX)], 50.0)
    lidar = Lidar(beams=3, azimuths=4, fov_up=10.0, fov_down=-10.0, range_noise=0.0, report_no_return=True)
    scan = simulate_scan(world, lidar, np.eye(4))
    assert len(scan.points) == 3 and len(scan.free_beams) == 9
    np.testing.assert_allclose(scan.points[:, 0], 4.0, atol=1e-5)
    elevation = np.radians([-10.0, 0.0, 10.0])
    np.testing.assert_allclose(np.linalg.norm(scan.points, axis=1), 4.0 / np.cos(elevation), atol=1e-5)
    np.testing.assert_array_equal(scan.labels, BOX)
    distance, labels = world.raycast((0, 0, 0), lidar.directions())
    assert np.isfinite(distance).sum() == 4 and np.isclose(distance[2::4][1], 39.0)  # 180°, 0° elevation
    np.testing.assert_allclose(np.linalg.norm(scan.free_beams, axis=1), 30.0, rtol=1e-6)


def test_tilted_solids_and_rays_from_inside():
    """Rotated boxes and a tilted cylinder: every hit on the exact surface of the primitive whose
    class it reports; a ray from inside a solid stops at its exit, as from inside a closed mesh."""
    world = World([Primitive("box", (6.0, 1.0, 1.0), (1.0, 2.0, 3.0), BOX, yaw=0.6, pitch=0.4),
                   Primitive("cylinder", (-5.0, 2.0, 1.0), (0.5, 0.5, 3.0), POLE, yaw=1.0, pitch=0.7),
                   Primitive("sphere", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), SPHERE)], 20.0)
    rng = np.random.default_rng(3)
    origin = np.array([0.0, -6.0, 1.0])
    targets = np.vstack([prim.center + rng.uniform(-1.5, 1.5, (400, 3)) for prim in world.primitives])
    directions = targets - origin
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    distance, labels = world.raycast(origin, directions)
    hit = np.isfinite(distance)
    assert 0.3 < hit.mean() < 0.95 and set(labels[hit]) == {BOX, POLE, SPHERE}
    points = origin + directions[hit] * distance[hit, None]
    sdf, nearest = world.sdf(points)
    assert np.abs(sdf).max() < 2e-5
    np.testing.assert_array_equal(labels[hit], world.labels[nearest])
    # no surface before the first hit: the union's distance stays positive along every ray up to it
    along = origin + directions[hit, None, :] * (distance[hit, None, None] * np.linspace(0, 0.999, 200)[:, None])
    assert world.sdf(along.reshape(-1, 3))[0].min() > 0
    inside, _ = world.raycast((0.3, 0.0, 0.0), [[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(inside, [0.7, 1.3, np.sqrt(1 - 0.09)], atol=1e-6)


@pytest.mark.parametrize("name", ["yard", "warehouse", "forest"])
def test_scans_of_the_built_in_worlds_lie_on_their_exact_surfaces(name):
    world = make_world(name, seed=2)
    lidar = Lidar(beams=16, azimuths=360, range_noise=0.0)
    scans = simulate(world, lidar, loop_trajectory(world, 2))
    points = np.vstack([s.points for s in scans])
    sdf, nearest = world.sdf(points)
    assert len(points) > 0.5 * 2 * 16 * 360
    assert np.abs(sdf).max() < 1e-4
    assert np.mean(np.concatenate([s.labels for s in scans]) == world.labels[nearest]) > 0.999


def test_exact_casting_agrees_with_open3d_on_the_world_mesh():
    """Where open3d imports: its RaycastingScene on the viewing mesh (64 segments) finds the same
    surfaces; boxes agree exactly, curved ones within the tessellation's sagitta."""
    o3d = open3d_or_skip()
    world = make_world("forest", seed=0)
    scene = o3d.t.geometry.RaycastingScene()
    for primitive in world.primitives:
        mesh = primitive.mesh()
        scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    pose = loop_trajectory(world, 1)[0]
    directions = Lidar(beams=16, azimuths=512).directions() @ pose[:3, :3].T
    rays = np.hstack([np.broadcast_to(pose[:3, 3], directions.shape), directions]).astype(np.float32)
    mesh_hits = scene.cast_rays(o3d.core.Tensor(rays))
    mesh_distance = mesh_hits["t_hit"].numpy().astype(np.float64)
    mesh_id = mesh_hits["geometry_ids"].numpy().astype(np.int64)
    distance, labels = world.raycast(pose[:3, 3], directions)
    both = np.isfinite(distance) & np.isfinite(mesh_distance)
    assert np.mean(np.isfinite(distance) == np.isfinite(mesh_distance)) > 0.995
    same = both & (world.labels[np.minimum(mesh_id, len(world.primitives) - 1)] == labels)
    assert same.sum() > 0.99 * both.sum()
    flat = same & np.isin(labels, [GROUND, BOX])
    np.testing.assert_allclose(mesh_distance[flat], distance[flat], atol=2e-4)
    assert np.median(np.abs(mesh_distance[same] - distance[same])) < 1e-3


def test_a_world_without_primitives_returns_nothing():
    distance, labels = World([], 10.0).raycast((0, 0, 1), [[1.0, 0, 0], [0, 0, -1.0]])
    assert np.all(np.isinf(distance)) and np.all(labels == 0)
