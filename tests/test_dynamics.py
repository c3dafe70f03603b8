"""D-BKI's scene-flow model, forgetting and clamping against the float64 oracle and hand-worked cases.

Spatiotemporal maps build flow grids of 3K channels, new Taichi trees; this file runs in a child
pytest (test_dynamics_runner.py) so that the main test process stays within its tree budget."""
import math
import warnings

import numpy as np
import pytest

from conftest import assert_counts_close
from tibki import MapConfig
from tibki.models import TIME_JITTER_S
from tibki.core.errors import ConfigError, InputWarning, ScanError
from tibki.core.oracle import OracleTemporalMap, matern32_np
from tibki.readers import KittiSequence

from dataset_writers import write_pcd
from test_flow_input import dbki_sequence

if __import__("os").environ.get("TIBKI_CHILD_SUITE") != "dynamics":
    pytest.skip("runs in a child process: tests/test_dynamics_runner.py", allow_module_level=True)


def moving_scene(rng, dim, step, num_class, velocity):
    """A static cloud (class 1) and a moving cluster (the last class) shifted by step·velocity, with flow."""
    static = rng.uniform(-1.0, 1.0, (400, dim))
    cluster = rng.normal(0.0, 0.12, (150, dim)) + np.array([0.3] * dim) + step * np.asarray(velocity)
    points = np.concatenate([static, cluster]).astype(np.float32)
    labels = np.concatenate([np.ones(len(static)), np.full(len(cluster), num_class - 1)]).astype(np.int64)
    flow = np.zeros_like(points)
    flow[len(static):] = velocity
    return points, labels, flow


def assert_matches_oracle(bki_map, oracle, rtol=2e-4):
    keys, alpha, flow = oracle.tables()
    table = bki_map.extract()
    compared = assert_counts_close(keys, alpha, table.keys, table.counts, rtol=rtol, atol=1e-5)
    assert compared >= len(keys) > 0  # (the engine may hold a few voxels of float32-rounding mass, within atol)
    centres = (keys + 0.5) * bki_map.resolution
    np.testing.assert_allclose(bki_map.flow_of(centres), flow, rtol=rtol, atol=1e-5)


DYNAMIC = dict(resolution=0.1, ell=0.25, sf2=1.3, spatiotemporal=True, flow_ell=0.3, flow_sf2=0.8, flow_reach=0.35,
               ds_resolution=0.05, free_resolution=0.2, extent=None)


@pytest.mark.parametrize("dim, num_class, layout, options", [
    (3, 4, "auto", dict(moving_classes=[0, 3], propagate=True)),
    (3, 4, "hashed", dict(moving_classes=[0, 3], propagate=True)),
    (2, 3, "auto", dict(moving_classes=[2], free_sample=False, propagate=True)),
    (3, 4, "dense", dict(moving_classes=[3], extent=[6.0, 6.0, 6.0])),
    (3, 4, "auto", dict(moving_classes=[0, 3], propagate=False, forget_half_life=4.0, max_mass=6.0)),
])
def test_scene_flow_model_matches_oracle_over_scans(make_map, rng, dim, num_class, layout, options):
    cfg = MapConfig(dim=dim, num_class=num_class, layout=layout, **{**DYNAMIC, **options})
    m = make_map(cfg)
    oracle = OracleTemporalMap(cfg)
    origin = np.zeros(dim)
    velocity = [0.12, -0.05, 0.0][:dim]
    for step in range(4):
        points, labels, flow = moving_scene(rng, dim, step, num_class, velocity)
        training = m.training_from_scan(points, origin=origin, labels=labels, flow=flow)
        m.insert_scan(points, origin=origin, labels=labels, flow=flow)
        oracle.step(training.points, training.labels, training.flow)
        assert_matches_oracle(m, oracle)
    assert oracle.flow and max(f.max() for f in oracle.flow.values()) > 0.01  # the flow is not trivially 0


def test_hand_worked_flow_decay_and_relaxation(make_map):
    cfg = MapConfig(num_class=3, **{**DYNAMIC, "ds_resolution": 0.0}, moving_classes=[2], flow_gamma=0.75,
                    propagate=True)
    m = make_map(cfg)
    point, v = np.array([[0.05, 0.05, 0.05]]), np.array([[0.3, 0.0, 0.4]])  # |v| = 0.5, at a voxel centre
    m.insert_training(point, [2])  # mass before the scene-flow scans: α_2 = σ0 at the centre
    centre = point
    m.insert_scan(point, origin=[1.0, 0.0, 0.0], labels=[2], flow=v)
    f1 = 0.75 * 0.8 * 1.0 * 0.5  # γ·σf·m(0)·|v| / 1 point
    assert m.flow_of(centre)[0, 2] == pytest.approx(f1, rel=1e-5)
    table = m.extract()
    mass_2 = table.counts[np.all(table.keys == [0, 0, 0], axis=1)][0, 2]
    # next scan: a static point elsewhere; the voxel decays by exp(−f1²), its flow relaxes by 1 − γ
    m.insert_scan(np.array([[2.0, 2.0, 0.05]]), origin=[1.0, 0.0, 0.0], labels=[1], flow=np.zeros((1, 3)))
    table = m.extract()
    row = np.all(table.keys == [0, 0, 0], axis=1)
    expected = mass_2 * math.exp(-f1 ** 2)
    # propagation: the point moved to (0.35, 0.05, 0.45) is 0.5 m away: beyond ℓ, adds nothing here
    assert table.counts[row][0, 2] == pytest.approx(expected, rel=1e-5)
    assert m.flow_of(centre)[0, 2] == pytest.approx(0.25 * f1, rel=1e-5)
    assert matern32_np(0.0, 0.3, 0.8) == pytest.approx(0.8)


def test_static_classes_take_the_moving_speed_when_free_space_moves(make_map):
    cfg = MapConfig(num_class=3, **{**DYNAMIC, "ds_resolution": 0.0}, moving_classes=[0, 2])
    m = make_map(cfg)
    point = np.array([[0.05, 0.05, 0.05]])
    m.insert_scan(point, origin=[1.0, 0.0, 0.0], labels=[2], flow=[[0.5, 0.0, 0.0]])
    f = m.flow_of(point)[0]
    assert f[0] == pytest.approx(f[2], rel=1e-6) and f[1] == pytest.approx(f[2], rel=1e-6) and f[2] > 0
    quiet = make_map(cfg.replace(moving_classes=[2]))
    quiet.insert_scan(point, origin=[1.0, 0.0, 0.0], labels=[2], flow=[[0.5, 0.0, 0.0]])
    f = quiet.flow_of(point)[0]
    assert f[0] == 0 and f[1] == 0 and f[2] > 0


def test_flow_turns_with_the_pose(make_map, rng):
    cfg = MapConfig(num_class=3, **DYNAMIC, moving_classes=[2])
    world, sensor = make_map(cfg), make_map(cfg)
    yaw = 0.7
    pose = np.eye(4)
    pose[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    pose[:3, 3] = [0.2, -0.1, 0.0]
    local = rng.uniform(-0.8, 0.8, (200, 3)).astype(np.float32)
    local_flow = np.tile([0.2, 0.0, 0.0], (200, 1))
    labels = np.full(200, 2)
    for _ in range(2):
        sensor.insert_scan(local, pose=pose, labels=labels, flow=local_flow)
        world.insert_scan(local @ pose[:3, :3].T + pose[:3, 3], origin=pose[:3, 3], labels=labels,
                          flow=local_flow @ pose[:3, :3].T)
    a, b = world.extract(), sensor.extract()
    assert_counts_close(a.keys, a.counts, b.keys, b.counts, rtol=1e-4, atol=1e-5)
    centres = (a.keys + 0.5) * 0.1
    np.testing.assert_allclose(world.flow_of(centres), sensor.flow_of(centres), rtol=1e-4, atol=1e-5)


def test_forgetting_per_scan_and_per_second(make_map, rng):
    points = rng.uniform(-1, 1, (300, 3)).astype(np.float32)
    once = make_map(MapConfig(ds_resolution=0.0))
    once.insert_scan(points, origin=[0, 0, 0])
    base = once.extract()
    per_scan = make_map(MapConfig(ds_resolution=0.0, forget_half_life=2.0))
    for _ in range(2):
        per_scan.insert_scan(points, origin=[0, 0, 0])
    a = per_scan.extract()
    # second scan: the first's mass halves by 2^(−1/2) before the same mass is added again
    assert_counts_close(base.keys, base.counts * (1 + 0.5 ** 0.5), a.keys, a.counts, rtol=1e-5, atol=1e-7)
    per_second = make_map(MapConfig(ds_resolution=0.0, forget_half_life=3.0, forget_unit="seconds"))
    per_second.insert_scan(points, origin=[0, 0, 0], time=10.0)
    per_second.insert_scan(points, origin=[0, 0, 0], time=16.0)  # two half-lives later
    b = per_second.extract()
    assert_counts_close(base.keys, base.counts * 1.25, b.keys, b.counts, rtol=1e-5, atol=1e-7)
    with pytest.raises(ScanError, match="before the last scan"):  # further back than clock jitter
        per_second.insert_scan(points, origin=[0, 0, 0], time=16.0 - TIME_JITTER_S - 0.5)
    with pytest.raises(ScanError, match="time="):
        per_second.insert_scan(points, origin=[0, 0, 0])
    unchanged = per_second.extract()
    assert_counts_close(b.keys, b.counts, unchanged.keys, unchanged.counts, rtol=0, atol=0)


def test_a_small_step_back_in_time_forgets_nothing_and_warns_once(make_map, rng):
    # Real logs jitter (the Intel CARMEN log steps back 0.11 s once): such a scan is taken as 0 s after
    # the last, and the clock stays at the latest time.
    points = rng.uniform(-1, 1, (300, 3)).astype(np.float32)
    once = make_map(MapConfig(ds_resolution=0.0))
    once.insert_scan(points, origin=[0, 0, 0])
    base = once.extract()
    m = make_map(MapConfig(ds_resolution=0.0, forget_half_life=3.0, forget_unit="seconds"))
    m.insert_scan(points, origin=[0, 0, 0], time=10.0)
    with pytest.warns(InputWarning, match="0.5 s before the last scan's"):
        m.insert_scan(points, origin=[0, 0, 0], time=9.5)  # no decay: 2 × the mass
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second step back is only counted
        m.insert_scan(points, origin=[0, 0, 0], time=9.8)  # still before 10 s: 3 × the mass
    m.insert_scan(points, origin=[0, 0, 0], time=13.0)  # one half-life after 10 s, not after 9.8 s
    got = m.extract()
    assert_counts_close(base.keys, base.counts * (3 * 0.5 + 1), got.keys, got.counts, rtol=1e-4, atol=1e-6)
    assert m._models.clock.steps_back == 2


def test_clamping_caps_the_mass_and_keeps_proportions(make_map, rng):
    points = rng.uniform(-0.5, 0.5, (400, 3)).astype(np.float32)
    labels = rng.integers(1, 3, len(points))
    plain, clamped = make_map(MapConfig(num_class=3)), make_map(MapConfig(num_class=3, max_mass=2.0))
    for m in (plain, clamped):
        m.insert_scan(points, origin=[0, 0, 0], labels=labels)
    a, b = plain.extract(), clamped.extract()
    order_a, order_b = np.lexsort(a.keys.T), np.lexsort(b.keys.T)
    counts_a, counts_b = a.counts[order_a], b.counts[order_b]
    expected = counts_a * np.minimum(1.0, 2.0 / counts_a.sum(axis=1))[:, None]
    np.testing.assert_allclose(counts_b, expected, rtol=1e-5, atol=1e-7)
    assert (counts_a.sum(axis=1) > 2.0).any()


def test_bad_flow_is_refused_or_dropped_and_the_map_is_unchanged(make_map, rng):
    cfg = MapConfig(num_class=3, **DYNAMIC, moving_classes=[2])
    m = make_map(cfg)
    points = rng.uniform(-0.5, 0.5, (50, 3)).astype(np.float32)
    labels = np.full(50, 2)
    with pytest.raises(ScanError, match=r"flow must have shape \(50, 3\).*\(50, 2\)"):
        m.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=np.zeros((50, 2)))
    with pytest.raises(ScanError, match="needs the scene flow"):
        m.insert_scan(points, origin=[0, 0, 0], labels=labels)
    with pytest.raises(ScanError, match="numeric"):
        m.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=np.full((50, 3), "a"))
    assert m.num_observed() == 0 and m.scans_inserted == 0
    flow = np.zeros((50, 3))
    flow[:7, 1] = np.nan
    stats = m.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=flow)
    assert stats.dropped_nonfinite == 7
    reference = make_map(cfg)
    reference.insert_scan(points[7:], origin=[0, 0, 0], labels=labels[7:], flow=flow[7:])
    a, b = m.extract(), reference.extract()
    assert_counts_close(a.keys, a.counts, b.keys, b.counts, rtol=1e-6, atol=1e-7)
    static = make_map(MapConfig(num_class=3))
    with pytest.raises(ScanError, match="not spatiotemporal"):
        static.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=np.zeros((50, 3)))
    assert static.num_observed() == 0


@pytest.mark.parametrize("changes, match", [
    (dict(moving_classes=[5]), r"moving_classes.*0 … 2"),
    (dict(moving_classes="car"), "list of class ids"),
    (dict(flow_gamma=0.0), "flow_gamma"),
    (dict(flow_reach=0.0), "flow_reach"),
    (dict(forget_unit="hours"), "forget_unit"),
    (dict(max_mass=-1.0), "max_mass"),
    (dict(kernel="counting"), "spatiotemporal.*sparse"),
    (dict(keep_training=True), "keep_training.*temporal"),
])
def test_bad_dynamic_config_names_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        MapConfig(num_class=3, spatiotemporal=True, **changes)


def test_a_saved_temporal_map_goes_on_as_if_never_saved(make_map, rng, tmp_path):
    from tibki import BKIMap

    cfg = MapConfig(num_class=4, **{**DYNAMIC, "moving_classes": [0, 3], "forget_half_life": 5.0,
                                    "forget_unit": "seconds", "propagate": True})
    kept = make_map(cfg)
    scans = [moving_scene(rng, 3, step, 4, [0.1, 0.05, 0.0]) for step in range(3)]
    for step, (points, labels, flow) in enumerate(scans[:2]):
        kept.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=flow, time=0.5 * step)
    kept.save(tmp_path / "m.npz")
    loaded = BKIMap.load(tmp_path / "m.npz")
    try:
        for m in (kept, loaded):
            points, labels, flow = scans[2]
            m.insert_scan(points, origin=[0, 0, 0], labels=labels, flow=flow, time=1.0)
        a, b = kept.extract(), loaded.extract()
        assert_counts_close(a.keys, a.counts, b.keys, b.counts, rtol=1e-6, atol=1e-7)
        centres = (a.keys + 0.5) * 0.1
        np.testing.assert_allclose(loaded.flow_of(centres), kept.flow_of(centres), rtol=1e-6, atol=1e-7)
        assert kept.flow_of(centres).max() > 0
        with pytest.raises(ValueError, match="cannot be merged"):
            kept.merge(loaded)
    finally:
        loaded.destroy()


# --- flow input end to end (readers in test_flow_input.py) -----------------------------------------------------------------------
def test_cli_fuses_flow_datasets_into_a_spatiotemporal_map(tmp_path, rng):
    import json

    from test_readers import run_fuse

    folder, label_map, *_ = dbki_sequence(tmp_path, rng, count=3)
    args = ["--spatiotemporal", "--num-class", "3", "--moving-classes", "1", "--resolution", "0.5", "--ell", "0.6"]
    result = run_fuse(folder, "-o", tmp_path / "kitti", "--label-map", label_map, *args)
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "kitti" / "summary.json").read_text())
    assert summary["scans_fused"] == 3
    pcd = tmp_path / "pcd"
    pcd.mkdir()
    for i in range(3):
        flow = np.zeros((60, 3))
        flow[0] = np.nan  # dropped and counted by the map
        write_pcd(pcd / f"scan_{i + 1}.pcd", rng.random((60, 3)) * 4 + 1, (0, 0, 0, 1, 0, 0, 0),
                  labels=np.arange(60) % 2 + 1, flow=flow)
    result = run_fuse(pcd, "-o", tmp_path / "pcd_out", *args)
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "pcd_out" / "summary.json").read_text())
    assert summary["scans_fused"] == 3 and summary["points_dropped"]["nonfinite"] == 3


def test_kitti_flow_in_the_lidar_frame_makes_the_map_of_world_frame_flow(tmp_path, rng, make_map):
    """The reader leaves flow in the LiDAR frame with the pose; the map turns it with the pose's rotation,
    so the scans fuse to the same map as world-frame points with their flow rotated by hand."""
    folder, label_map, points, raw, flows, poses = dbki_sequence(tmp_path, rng, count=3)
    reader = KittiSequence(folder, labels="predictions", label_map=label_map)
    config = MapConfig(num_class=3, spatiotemporal=True, moving_classes=[1], resolution=0.5, ell=0.6,
                       flow_ell=0.6, map_center=[3.0, 3.0, 3.0], extent=[20.0, 20.0, 20.0])
    from_reader, by_hand = make_map(config), make_map(config)
    for i, scan in enumerate(reader):
        scan.insert_into(from_reader)
        keep = raw[i] > 0
        rotation = poses[i][:3, :3]
        by_hand.insert_scan(points[i][keep].astype(np.float64) @ rotation.T + poses[i][:3, 3], origin=poses[i][:3, 3],
                            labels=np.where(raw[i][keep] == 10, 1, 2), flow=flows[i][keep] @ rotation.T)
    probe = np.vstack([p[r > 0].astype(np.float64) @ q[:3, :3].T + q[:3, 3] for p, r, q in zip(points, raw, poses)])
    speeds = from_reader.flow_of(probe)
    assert speeds.max() > 0
    np.testing.assert_allclose(speeds, by_hand.flow_of(probe), rtol=1e-5, atol=1e-6)
    # the flow's direction matters where the last scan's moving points are propagated to x + v
    got, want = from_reader.extract(), by_hand.extract()
    np.testing.assert_array_equal(got.keys, want.keys)
    np.testing.assert_allclose(got.counts, want.counts, rtol=1e-4, atol=1e-5)


def test_fuse_with_estimated_flow_writes_a_map_and_says_how(tmp_path):
    """`tibki fuse … --spatiotemporal --flow estimate` on a PCD folder without flow fields (issue 25, point 3)."""
    import json

    from tibki import sim
    from test_readers import run_fuse
    from test_sceneflow import write_unflowed_folder

    world = sim.moving_scene("street", 0, "moving", scans=6)
    scans = sim.simulate(world, sim.Lidar(beams=16, azimuths=512, max_range=20.0), world.sensor_poses(6), seed=0)
    folder = write_unflowed_folder(scans, tmp_path / "street")
    out = tmp_path / "out"
    result = run_fuse(folder, "-o", out, "--spatiotemporal", "--num-class", str(world.num_classes),
                      "--moving-classes", f"0,{sim.CAR},{sim.PEDESTRIAN}", "--flow", "estimate", "--max-range", "20")
    assert result.exit_code == 0, result.output
    assert "scene flow estimated from the scans" in result.output
    summary = json.loads((out / "summary.json").read_text())
    from dataclasses import asdict

    from tibki.sceneflow import FlowEstimation

    def flow_entry(d):  # the reader's "flow" entry, wherever the summary nests it
        if isinstance(d, dict):
            if "estimated" in d.get("flow", {}):
                return d["flow"]
            return next((e for e in map(flow_entry, d.values()) if e is not None), None)
        return None

    expected = asdict(FlowEstimation((sim.CAR, sim.PEDESTRIAN)))
    assert flow_entry(summary) == {"estimated": True, **expected, "moving_classes": [sim.CAR, sim.PEDESTRIAN]}
    with np.load(out / "map.npz") as saved:
        assert saved["temporal_flow"].max() > 0.5  # the cars' estimated speed reached the flow grid
