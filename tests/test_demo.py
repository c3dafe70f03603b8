"""`tibki demo` end to end at a tiny size (open3d unimportable, as on a bare machine), `tibki eval` on what it wrote, and the baselines it runs."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

import tibki
from tibki.run.cli import app
from tibki.evaluation import compare_maps, octomap_from_scans, scored_bki, scored_octomap, world_truth
from tibki.sim import NUM_CLASSES, Lidar, loop_trajectory, make_world, simulate
from without_open3d import run_cli_without_open3d

runner = CliRunner()


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    """The README's first command at the tiny size, on a bare machine: open3d cannot be imported."""
    out = tmp_path_factory.mktemp("demo")
    result = run_cli_without_open3d(["demo", "--size", "tiny", "--threads", "2", "-o", out])
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "fused tibki" in result.stdout
    return out


def test_demo_without_open3d_writes_everything_and_beats_the_counting_baseline(demo_dir):
    for name in ("metrics.json", "world.json", "world.ply", "tibki.npz", "tibki-semantic.npz", "tibki-occupied.ply",
                 "tibki-semantic-occupied.ply", "roc.png", "topdown.png", "variance.png"):
        assert (demo_dir / name).stat().st_size > 0, name
    results = json.loads((demo_dir / "metrics.json").read_text())["results"]
    assert results["tibki"]["auc"] > results["counting"]["auc"] + 0.1
    assert results["tibki"]["coverage"] > results["counting"]["coverage"]
    assert results["tibki-semantic"]["miou"] > results["counting-semantic"]["miou"]
    assert results["tibki"]["auc"] > results["octomap"]["auc"]
    # the semantic map's occupancy marginal is the occupancy map
    assert results["tibki-semantic"]["auc"] == pytest.approx(results["tibki"]["auc"], abs=1e-4)
    # scores like the tiny run with open3d's meshes (AUC 0.82, AUC∩ 0.97 on exact surfaces)
    assert results["tibki"]["auc"] > 0.75 and results["tibki"]["auc_common"] > 0.93


def test_demo_plys_hold_the_world_and_the_occupied_voxels(demo_dir):
    import trimesh

    world = make_world("yard", seed=0)
    mesh = trimesh.load(demo_dir / "world.ply")
    assert len(mesh.faces) > 1000 and mesh.visual.face_colors.shape == (len(mesh.faces), 4)
    on_surface = np.min([np.abs(primitive.sdf(mesh.vertices)) for primitive in world.primitives], axis=0)
    assert on_surface.max() < 1e-5      # every vertex on some primitive's surface (maybe inside another)
    results = json.loads((demo_dir / "metrics.json").read_text())["results"]
    cloud = trimesh.load(demo_dir / "tibki-occupied.ply")
    assert len(cloud.vertices) == results["tibki"]["occupied_voxels"] > 0


def test_eval_of_demo_maps_against_the_world_file_and_its_seed(demo_dir, tmp_path):
    maps = [str(demo_dir / "tibki.npz"), str(demo_dir / "tibki-semantic.npz")]
    a = runner.invoke(app, ["eval", *maps, "--truth", str(demo_dir / "world.json"), "-o", str(tmp_path / "a.json")])
    b = runner.invoke(app, ["eval", *maps, "--truth", "sim:yard:0", "-o", str(tmp_path / "b.json")])
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    assert "AUC" in a.output and "tibki-semantic" in a.output
    first, second = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    assert first == second   # the world regenerated from its seed is the saved world
    assert 0.6 < first["tibki"]["auc"] <= 1.0 and first["tibki-semantic"]["miou"] > 0


def test_eval_errors_name_the_problem(demo_dir, tmp_path):
    result = runner.invoke(app, ["eval", str(demo_dir / "tibki.npz"), "--truth", str(tmp_path / "none.npy")])
    assert result.exit_code == 2 and "none.npy" in result.output and "does not exist" in result.output
    np.save(tmp_path / "flat.npy", np.zeros((5, 2)))
    result = runner.invoke(app, ["eval", str(demo_dir / "tibki.npz"), "--truth", str(tmp_path / "flat.npy")])
    assert result.exit_code == 2 and "x y z class" in result.output
    result = runner.invoke(app, ["eval", str(demo_dir / "tibki.npz"), "--truth", "sim:moon"])
    assert result.exit_code == 2 and "unknown world 'moon'" in result.output


def test_demo_options_are_checked(tmp_path):
    result = runner.invoke(app, ["demo", "--size", "huge", "-o", str(tmp_path)])
    assert result.exit_code == 2 and "--size must be one of ['full', 'tiny'], got 'huge'" in result.output
    result = runner.invoke(app, ["demo", "--size", "tiny", "--world", "moon", "-o", str(tmp_path)])
    assert result.exit_code == 2 and "unknown world 'moon'" in result.output


def test_semantic_kitti_point_protocol_by_hand(make_map, tmp_path):
    m = make_map(tibki.MapConfig(num_class=5, resolution=0.1, ell=0.2))
    m.insert_training(np.array([[1.05, 1.05, 1.05]] * 3, np.float32), np.array([2, 2, 2]))
    path = tmp_path / "m.npz"
    m.save(path)
    # 3 points at the class-2 voxel labelled 2, 1 there labelled 3, 2 unseen points labelled 1, 1 unlabelled (0)
    points = np.array([[1.05, 1.05, 1.05, 2]] * 3 + [[1.05, 1.05, 1.05, 3]] + [[5.0, 5.0, 5.0, 1]] * 2
                      + [[1.05, 1.05, 1.05, 0]])
    np.savetxt(tmp_path / "points.txt", points)
    result = runner.invoke(app, ["eval", str(path), "--truth", str(tmp_path / "points.txt"), "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    iou = json.loads((tmp_path / "r.json").read_text())["m"]["iou"]
    # class 2: TP 3, FP 1 (the point labelled 3) → 3/4; class 1: FN 2 → 0; class 3: FN 1 → 0; class 4 absent
    np.testing.assert_allclose(iou[1:4], [0.0, 0.75, 0.0])
    assert iou[4] is None  # an absent class: null in the JSON (not NaN)


def test_octomap_leaves_expand_to_the_voxels_octomap_answers_for(rng):
    pytest.importorskip("pyoctomap")
    world = make_world("yard", seed=2)
    scans = simulate(world, Lidar(beams=8, azimuths=120), loop_trajectory(world, 2, fraction=0.2))
    tree, _ = octomap_from_scans(scans, 0.2, 20.0)
    scored = scored_octomap(tree)
    assert len(np.unique(scored.keys, axis=0)) == len(scored.keys)
    pick = rng.choice(len(scored.keys), 3000, replace=False)
    answers = [tree.search((k + 0.5) * 0.2).getOccupancy() for k in scored.keys[pick]]
    np.testing.assert_allclose(scored.prob[pick], answers, rtol=1e-6)
    assert np.any(scored.prob > 0.5) and np.any(scored.prob < 0.5)


def test_kernel_inference_beats_counting_on_every_world(make_map):
    """The claim of the demo on worlds it was not built for, at a small size."""
    for name in ("warehouse", "forest"):
        world = make_world(name, seed=5)
        scans = simulate(world, Lidar(beams=12, azimuths=240), loop_trajectory(world, 3))
        maps = {}
        for kernel in ("sparse", "counting"):
            m = make_map(tibki.MapConfig(kernel=kernel, max_range=30.0))
            for scan in scans:
                scan.insert_into(m)
            maps[kernel] = scored_bki(m)
        results = compare_maps(maps, lambda keys: world_truth(world, keys, 0.1))
        assert results["sparse"]["auc"] > results["counting"]["auc"] + 0.1, name


def test_semantic_occupancy_marginal_equals_the_occupancy_map(make_map):
    world = make_world("yard", seed=1)
    scans = simulate(world, Lidar(beams=8, azimuths=120, label_confusion=0.2), loop_trajectory(world, 2))
    occupancy = make_map(tibki.MapConfig())
    semantic = make_map(tibki.MapConfig(num_class=NUM_CLASSES))  # semantic BKI's state rule, largest α
    marginal = make_map(tibki.MapConfig(num_class=NUM_CLASSES, state_rule="thresholds"))
    for scan in scans:
        for m in (occupancy, semantic, marginal):
            scan.insert_into(m)
    a, b, c = occupancy.extract().sorted(), semantic.extract().sorted(), marginal.extract().sorted()
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_allclose(b.counts[:, 1:].sum(axis=1), a.counts[:, 1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b.prob, a.prob, atol=1e-5)
    # with the thresholds rule asked for, the semantic map's states are the occupancy map's
    assert np.mean(a.state == c.state) > 0.9999
    # by largest α, a voxel is occupied exactly where some class outweighs free space
    alpha = b.counts + np.asarray(semantic.config.class_priors)
    np.testing.assert_array_equal(b.state == tibki.OCCUPIED, alpha.argmax(axis=1) != 0)


def test_eval_against_an_octomap_file(demo_dir, tmp_path):
    pyoctomap = pytest.importorskip("pyoctomap")
    from tibki.evaluation import octomap_truth

    world = make_world("yard", seed=0)
    scans = simulate(world, Lidar(beams=12, azimuths=240), loop_trajectory(world, 3), seed=0)
    tree, _ = octomap_from_scans(scans, 0.1, 30.0)
    assert tree.writeBinary(str(tmp_path / "truth.bt"))
    result = runner.invoke(app, ["eval", str(demo_dir / "tibki.npz"), "--truth", str(tmp_path / "truth.bt"),
                                 "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    assert 0.5 < json.loads((tmp_path / "r.json").read_text())["tibki"]["auc"] <= 1.0
    keys = scored_octomap(tree).keys[::5000]
    truth = octomap_truth(tmp_path / "truth.bt", keys, 0.1)
    loaded = pyoctomap.OcTree(0.1)
    loaded.readBinary(str(tmp_path / "truth.bt"))
    expected = [1 if loaded.search((k + 0.5) * 0.1).getOccupancy() > 0.5 else 0 for k in keys]
    np.testing.assert_array_equal(truth.state, expected)
    result = runner.invoke(app, ["eval", str(demo_dir / "tibki.npz"), "--truth", str(tmp_path / "none.bt")])
    assert result.exit_code == 2 and "none.bt" in result.output
