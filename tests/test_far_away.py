"""Maps far from the world origin: a float64 map origin keeps every voxel where it is at the origin."""
import numpy as np
import pytest

import tibki
from tibki import MapConfig
from tibki.core.map import ORIGIN_SNAP_VOXELS
from tibki.sim.synthetic import synthetic_scan


def exact_shift(shift, resolution):
    """A shift that the map can take as its origin exactly (a whole number of snap units)."""
    unit = ORIGIN_SNAP_VOXELS
    keys = np.round(np.asarray(shift) / resolution / unit).astype(np.int64) * unit
    return keys * resolution, keys


@pytest.mark.parametrize("shift", [(1e5, 0.0, 0.0), (5.0e5, 5.0e6, 0.0), (5.0e6, -5.0e6, 120.0)])
def test_same_scan_far_away_gives_the_same_map(make_map, shift):
    """A UTM northing (5·10⁶ m) holds a voxel in float64 but not in float32: the map subtracts its
    origin in float64 first, so the far map has the near map's states on ≥ 99.99 % of voxels."""
    cfg = MapConfig(resolution=0.1, ell=0.3)
    points, labels = synthetic_scan(origin=(0.0, 0.0, 1.5), beams=32, azimuths=512)
    points = points.astype(np.float64)
    near = make_map(cfg)
    near.insert_scan(points, origin=(0.0, 0.0, 1.5))
    shift_m, shift_keys = exact_shift(shift, cfg.resolution)
    far = make_map(cfg.replace(map_center=shift_m.tolist()))
    far.insert_scan(points + shift_m, origin=np.array([0.0, 0.0, 1.5]) + shift_m)
    a, b = near.extract(), far.extract()
    assert len(b) == pytest.approx(len(a), rel=1e-4)
    near_keys = {tuple(k): s for k, s in zip(a.keys.tolist(), a.state.tolist())}
    far_states = [near_keys.get(tuple(k), -1) == s for k, s in zip((b.keys - shift_keys).tolist(), b.state.tolist())]
    assert np.mean(far_states) >= 0.9999
    # queries at world coordinates read the same voxels (at centres: hits on a voxel face may round either way)
    probe = a.centers[::7]
    agree = far.query(probe + shift_m).state == a.state[::7]
    assert agree.mean() >= 0.9999
    # the voxel keys are world keys: floor(x / resolution)
    centre = b.centers[0]
    assert np.all(np.floor(centre / cfg.resolution) == b.keys[0])


def test_far_away_round_trips_through_a_map_file(make_map, tmp_path):
    cfg = MapConfig(map_center=[5.0e5, 5.0e6, 0.0])
    shift = np.array(cfg.map_center)
    m = make_map(cfg)
    points, _ = synthetic_scan(origin=(0.0, 0.0, 1.5), beams=16, azimuths=256)
    m.insert_scan(points.astype(np.float64) + shift, origin=shift + [0.0, 0.0, 1.5])
    m.save(tmp_path / "far.npz")
    loaded = tibki.BKIMap.load(tmp_path / "far.npz")
    try:
        a, b = m.extract().sorted(), loaded.extract().sorted()
        np.testing.assert_array_equal(a.keys, b.keys)
        np.testing.assert_array_equal(a.counts, b.counts)
    finally:
        loaded.destroy()


def test_far_data_without_a_map_center_is_refused_clearly(make_map):
    m = make_map(MapConfig())
    with pytest.raises(tibki.ExtentError, match="map_center"):
        m.insert_scan([[5.0e6, 0.0, 1.0]], origin=(5.0e6 - 5.0, 0.0, 1.0))
    assert m.num_observed() == 0


def test_merge_of_maps_with_other_origins(make_map):
    """Counts move between maps of other origins by world keys, exactly; kept training points by world
    coordinates."""
    points, _ = synthetic_scan(origin=(0.0, 0.0, 1.5), beams=16, azimuths=256)
    points = points.astype(np.float64) + [300.0, 0.0, 0.0]
    b = make_map(MapConfig(keep_training=True, map_center=[300.0, 0.0, 0.0]))
    b.insert_scan(points, origin=(300.0, 0.0, 1.5))
    merged = make_map(MapConfig(keep_training=True, map_center=[-150.0, 0.0, 0.0]))
    assert not np.allclose(merged.origin_m, b.origin_m)
    merged.merge(b)
    merged.merge(b)
    tb, tm = b.extract().sorted(), merged.extract().sorted()
    np.testing.assert_array_equal(tb.keys, tm.keys)
    np.testing.assert_allclose(tm.counts, 2 * tb.counts, rtol=1e-6)
    pb, _ = b.training_points()
    pm, _ = merged.training_points()
    np.testing.assert_allclose(pm, np.concatenate([pb, pb]), atol=1e-4)


def write_float64_pcd(path, points, origin):
    """An ASCII PCD with F 8 coordinates (as a georeferenced export writes them)."""
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(points)}\nHEIGHT 1\n"
              f"VIEWPOINT {float(origin[0])!r} {float(origin[1])!r} {float(origin[2])!r} 1 0 0 0\nPOINTS {len(points)}\nDATA ascii\n")
    path.write_text(header + "\n".join(" ".join(repr(float(v)) for v in row) for row in points) + "\n")


def test_readers_keep_float64_coordinates(tmp_path):
    """A PCD's F 8 coordinates reach the map as float64: float32 would put them 0.5 m apart at 5·10⁶ m."""
    from tibki.readers import PcdFolder

    points = np.array([[500000.123, 5000000.456, 10.25], [500001.987, 5000001.654, 11.5]])
    write_float64_pcd(tmp_path / "scan_1.pcd", points, (500000.0, 5000000.0, 1.5))
    scan = PcdFolder(tmp_path)[0]
    assert scan.points.dtype == np.float64
    np.testing.assert_array_equal(scan.points, points)
    np.testing.assert_array_equal(scan.origin, [500000.0, 5000000.0, 1.5])
