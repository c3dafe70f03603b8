"""A map's centre and extent fitted to the dataset, and the warning for points it drops."""
import numpy as np
import pytest

from tibki import MapConfig
from tibki.core.extent import MAX_GROWTH, dataset_origins, dropped_warning, fit_to_data


def test_a_map_is_centred_on_its_sensor_origins():
    origins = np.array([[5.0e5, 5.0e6, 10.0], [5.0e5 + 40.0, 5.0e6 - 20.0, 12.0]])
    cfg, note = fit_to_data(MapConfig(max_range=30.0), origins)
    assert cfg.map_center == [5.0e5 + 20.0, 5.0e6 - 10.0, 11.0] and note is None
    assert cfg.extent is None  # a 40 m span plus 2 × 30 m of reach fits the default 1024 m


def test_a_long_drive_widens_the_extent_in_whole_blocks():
    """A 1.2 km drive no longer loses its far points: the extent holds span + 2·reach (a drive reaching
    x = 560 m already fits once the map is centred on it)."""
    origins = np.array([[0.0, 0.0, 1.7], [1200.0, 30.0, 1.7]])
    cfg, note = fit_to_data(MapConfig(max_range=80.0), origins)
    assert note is None
    assert cfg.extent[0] >= 1200 + 2 * 80 and cfg.extent[0] / 12.8 == pytest.approx(round(cfg.extent[0] / 12.8))
    assert cfg.extent[1] == MapConfig().extent_m[1] and cfg.extent[2] == MapConfig().extent_m[2]
    assert cfg.map_center == [600.0, 15.0, 1.7]


def test_beyond_the_largest_automatic_extent_is_said():
    cap = MapConfig().extent_m[0] * MAX_GROWTH
    cfg, note = fit_to_data(MapConfig(), np.array([[0.0, 0.0, 0.0], [cap * 2, 0.0, 0.0]]))
    assert cfg.extent[0] == pytest.approx(cap) and "points beyond are dropped" in note and "--extent" in note


def test_what_the_user_set_is_kept():
    cfg, _ = fit_to_data(MapConfig(map_center=[1.0, 2.0, 3.0], extent=[100.0, 100.0, 20.0]),
                         np.array([[900.0, 0.0, 0.0], [1500.0, 0.0, 0.0]]))
    assert cfg.map_center == [1.0, 2.0, 3.0] and cfg.extent == [100.0, 100.0, 20.0]


def test_readers_that_know_their_poses_give_every_origin(tmp_path, rng):
    from dataset_writers import write_carmen_log, write_kitti_sequence
    from tibki.readers import CarmenLog, KittiSequence

    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = [[0.0, 0.0, 0.0], [10.0, 1.0, 0.5], [700.0, -3.0, 1.0]]
    write_kitti_sequence(tmp_path / "00", [(rng.random((20, 3)) * 5).astype(np.float32)] * 3, poses)
    seq = KittiSequence(tmp_path / "00")
    np.testing.assert_allclose(dataset_origins(seq, [0, 2]), [seq[0].origin, seq[2].origin])
    write_carmen_log(tmp_path / "log", [(np.full(180, 3.0), (x, 2.0, 0.1), float(x)) for x in (0.0, 5.0)])
    log = CarmenLog(tmp_path / "log")
    np.testing.assert_allclose(dataset_origins(log, [0, 1]), [log[0].origin, log[1].origin])


def test_other_readers_give_the_first_chosen_scan():
    class TwoScans:
        def __getitem__(self, index):
            from tibki.readers import Scan

            pose = np.eye(4)
            pose[:3, 3] = [index * 100.0, 0.0, 0.0]
            return Scan(points=np.ones((3, 3)), pose=pose)

    np.testing.assert_array_equal(dataset_origins(TwoScans(), [1, 0]), [[100.0, 0.0, 0.0]])


def test_dropped_points_warning_gives_count_and_share():
    assert dropped_warning(1000, 0, MapConfig()) is None
    line = dropped_warning(25000, 9200, MapConfig())
    assert "9200 of 25000 points (36.8%)" in line and "--extent" in line and "\n" not in line


def test_unreadable_first_scans_leave_the_choice_to_a_readable_one():
    from tibki import ScanError
    from tibki.readers import Scan

    class BrokenFirst:
        def __getitem__(self, index):
            if index < 2:
                raise ScanError(f"scan {index} is corrupt")
            pose = np.eye(4)
            pose[:3, 3] = [7.0, 0.0, 0.0]
            return Scan(points=np.ones((3, 3)), pose=pose)

    np.testing.assert_array_equal(dataset_origins(BrokenFirst(), [0, 1, 2]), [[7.0, 0.0, 0.0]])
    assert dataset_origins(BrokenFirst(), [0, 1]) is None
    cfg = MapConfig()
    assert fit_to_data(cfg, None) == (cfg, None)
