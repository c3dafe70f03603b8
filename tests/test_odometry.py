"""Poses from LiDAR odometry (tibki.odometry, `tibki fuse --odometry`): a simulated drive with known poses
(tibki.sim.town) placed by odometry gives the trajectory and the map that the true poses give; the
odometers' pose convention on exact rigid copies; a track that jumps is refused; a resumed run keeps
its poses; a missing extra is one line."""
import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from tibki.core.errors import TibkiError
from tibki.odometry import OdometrySettings, make_odometer, track_scans
from tibki.readers import Scan
from tibki.run.cli import app

runner = CliRunner()
RESOLUTION = 0.3


def fuse(args):
    result = runner.invoke(app, ["fuse", *map(str, args), "--no-progress"])
    assert result.exit_code == 0, result.output
    return result


class ListReader:
    """Scans from a list, each in its sensor frame (a reader without poses)."""

    dim, has_flow, has_timestamps = 3, False, False

    def __init__(self, clouds):
        self.clouds = clouds

    def __len__(self):
        return len(self.clouds)

    def __getitem__(self, index):
        return Scan(points=self.clouds[index], pose=np.eye(4), world_frame=False, source=f"cloud {index}")

    def source_of(self, index):
        return f"cloud {index}"


def ate(estimated, true) -> float:
    """Root-mean-square position error of poses that start at the same pose."""
    return float(np.sqrt(np.mean(np.sum((estimated[:, :3, 3] - true[:, :3, 3]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def town_drive(tmp_path_factory):
    """The simulated town drive as a bare folder of KITTI .bin scans (sensor frame, no poses), its true
    poses relative to the first scan (the odometry's frame), and the town moved into that frame."""
    import dataclasses

    from tibki.sim import Lidar, World, simulate
    from tibki.sim.town import town, town_drive

    world = town(seed=0, half=22.0)  # 11 m on, the turn, 11 m on: 54 scans at 7 m/s
    poses = np.asarray(town_drive(world))
    scans = simulate(world, Lidar(beams=32, azimuths=1024, max_range=40.0), poses)
    root = tmp_path_factory.mktemp("town")
    folder = root / "scans"
    folder.mkdir()
    for i, (scan, pose) in enumerate(zip(scans, poses)):
        local = (scan.points.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
        np.hstack([local, np.zeros((len(local), 1))]).astype(np.float32).tofile(folder / f"{i:06d}.bin")
    start = np.linalg.inv(poses[0])
    assert np.allclose(start[:3, :3], np.eye(3))  # the drive starts heading along x: the frames differ by a shift
    true = start @ poses
    np.savetxt(root / "true_poses.txt", true[:, :3].reshape(len(true), -1))
    moved = World([dataclasses.replace(p, center=tuple(np.add(p.center, start[:3, 3]))) for p in world.primitives],
                  world.half_size, "town (first scan's frame)", world.seed)
    return folder, true, root / "true_poses.txt", moved


@pytest.mark.slow  # (a 54-scan drive registered and fused twice: kept out of the default run's 10 minutes)
def test_drive_placed_by_odometry_matches_the_true_poses_and_their_map(town_drive, tmp_path):
    pytest.importorskip("small_gicp")
    from tibki import BKIMap
    from tibki.evaluation.compare import compare_maps, scored_bki
    from tibki.evaluation.truth import world_truth

    folder, true, true_file, world = town_drive
    # every third scan fused (the odometry registers them all: poses.txt has a row for each)
    common = ["--resolution", RESOLUTION, "--ell", 2 * RESOLUTION, "--free-resolution", 1.0, "--max-range", 25,
              "--stride", 3]
    fuse([folder, "-o", tmp_path / "odometry", "--odometry", "small-gicp", *common])
    fuse([folder, "-o", tmp_path / "true", "--format", "points", "--poses", true_file, *common])
    placed = np.loadtxt(tmp_path / "odometry" / "poses.txt").reshape(-1, 3, 4)
    last = (len(true) - 1) // 3 * 3  # the last scan fused: the poses run from the first to it
    assert placed.shape == (last + 1, 3, 4)
    true = true[:last + 1]
    estimated = np.tile(np.eye(4), (len(true), 1, 1))
    estimated[:, :3] = placed
    error = ate(estimated, true)
    assert error < 0.15, error
    summary = json.loads((tmp_path / "odometry" / "summary.json").read_text())
    assert summary["odometry"]["library"] == "small_gicp" and summary["odometry"]["scans"] == [0, last]
    assert summary["odometry"]["overlap_min"] >= 0.5
    maps = {name: BKIMap.load(tmp_path / name / "map.npz") for name in ("odometry", "true")}
    try:
        scored = {name: scored_bki(m) for name, m in maps.items()}
        metrics = compare_maps(scored, lambda keys: world_truth(world, keys, RESOLUTION))
        assert metrics["true"]["auc"] > 0.9
        assert abs(metrics["odometry"]["auc"] - metrics["true"]["auc"]) <= 0.02, metrics
        occupied = {name: {tuple(k) for k, s in zip(m.keys, m.state) if s == 1} for name, m in scored.items()}
        recall = len(occupied["true"] & occupied["odometry"]) / len(occupied["true"])
        assert recall >= 0.9, recall
    finally:
        for m in maps.values():
            m.destroy()


@pytest.mark.parametrize("method", ["kiss-icp", "small-gicp"])
def test_odometer_poses_map_the_sensor_frame_into_the_first_scans(method, town_drive):
    """The same points seen from frames that move 0.3 m and 2° a scan: the odometer must give those frames
    (sensor to world, world = the first scan's frame); an inverted or transposed pose fails."""
    pytest.importorskip({"kiss-icp": "kiss_icp", "small-gicp": "small_gicp"}[method])
    from tibki.sim.trajectory import pose_matrix

    folder = town_drive[0]
    cloud = np.fromfile(folder / "000000.bin", np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    true = np.asarray([pose_matrix(0.3 * i, 0.01 * i * i, 0.0, np.radians(2.0 * i)) for i in range(8)])
    clouds = [(cloud - pose[:3, 3]) @ pose[:3, :3] for pose in true]
    track = track_scans(ListReader(clouds), 0, len(clouds) - 1, OdometrySettings(method, 0.5, 40.0))
    assert ate(track.poses, true) < 0.05
    assert min(track.overlap) > 0.8


def test_a_track_that_jumps_is_refused_naming_the_scan(town_drive):
    """Scans 0 … 15 of the drive, then 45 … 60: the scan after the gap must be refused, not fused."""
    pytest.importorskip("small_gicp")
    folder = town_drive[0]
    files = sorted(folder.glob("*.bin"))
    picked = files[:16] + files[45:61]
    clouds = [np.fromfile(f, np.float32).reshape(-1, 4)[:, :3].astype(np.float64) for f in picked]
    with pytest.raises(TibkiError, match="lost track at scan 16"):
        track_scans(ListReader(clouds), 0, len(clouds) - 1, OdometrySettings("small-gicp", max_range=40.0))


def test_a_resumed_run_keeps_the_poses_it_wrote(town_drive, tmp_path, monkeypatch):
    from tibki.odometry import track as track_module
    from tibki.run import fusion

    folder, true, _, _ = town_drive
    outdir = tmp_path / "out"
    outdir.mkdir()
    written = true[:10].copy()
    written[:, 0, 3] += 100.0  # not what a registration would give
    np.savetxt(outdir / "poses.txt", written[:, :3].reshape(10, -1))
    monkeypatch.setattr(track_module, "track_scans", lambda *a, **k: pytest.fail("registered again"))
    monkeypatch.setattr(fusion, "place_by_odometry", fusion.place_by_odometry)
    plan = fusion.plan_run(folder, "points", scans="0:10", outdir=outdir, odometry=OdometrySettings("small-gicp"),
                           resume=True, overrides={"max_range": 30.0})
    assert np.allclose(plan.reader.origins(range(10)), written[:, :3, 3])
    assert np.allclose(plan.reader[3].pose, written[3])
    assert any("the odometry of the run resumed" in note for note in plan.notes)


def test_missing_odometry_library_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "kiss_icp", None)  # import kiss_icp raises ImportError
    with pytest.raises(TibkiError, match=r"kiss_icp package: pip install 'tibki\[odometry\]'"):
        make_odometer(OdometrySettings("kiss-icp", max_range=50.0))


def test_scans_without_poses_are_refused_naming_odometry_and_poses_and_odometry_together(town_drive, tmp_path):
    folder, _, true_file, _ = town_drive
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(tmp_path / "a"), "--no-progress"])
    assert result.exit_code == 2 and "--odometry kiss-icp" in result.output and "Traceback" not in result.output
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(tmp_path / "b"), "--no-progress", "--poses",
                                 str(true_file), "--odometry", "kiss-icp"])
    assert result.exit_code == 2 and "--poses and --odometry" in result.output
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(tmp_path / "c"), "--no-progress", "--odometry", "icp"])
    assert result.exit_code == 2 and "unknown odometry 'icp'" in result.output


def test_a_bag_of_clouds_without_poses_is_placed_and_one_of_world_frame_clouds_refused(town_drive, tmp_path):
    pytest.importorskip("rosbags")
    pytest.importorskip("small_gicp")
    from dataset_writers import write_ros1_bag, write_ros1_cloud_bag
    from tibki.readers import RosBag

    folder, true, _, _ = town_drive
    clouds = [np.fromfile(f, np.float32).reshape(-1, 4)[:, :3] for f in sorted(folder.glob("*.bin"))[:20]]
    bag = write_ros1_cloud_bag(tmp_path / "drive.bag", clouds)
    fuse([bag, "-o", tmp_path / "out", "--odometry", "small-gicp", "--resolution", 0.4, "--ell", 0.8, "--max-range", 20])
    placed = np.tile(np.eye(4), (20, 1, 1))
    placed[:, :3] = np.loadtxt(tmp_path / "out" / "poses.txt").reshape(-1, 3, 4)
    assert ate(placed, true[:20]) < 0.15
    world_frame = write_ros1_bag(tmp_path / "world.bag", [(np.ones((5, 3)), (0.0, 0.0, 0.0))])
    with pytest.raises(TibkiError, match="in the world frame 'map'"):
        RosBag(world_frame, unposed=True)
