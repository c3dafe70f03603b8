"""Layout-agreement cases of tests/test_memory_safety.py, run in a child process by that test: each
group builds arenas of kinds the main test process does not use (2-D, K = 4 and 20, a larger scratch
grid), and Taichi 1.7.4 crashes once a process has built too many pointer trees (kernels/grid.py).
A heap corruption then kills the child, and the test names the group.

    python tests/scripts/memory_cases.py GROUP [--debug]     # --debug: ti.init(debug=True), bounds-checked
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # conftest's helpers (the tests folder)
from tibki import MapConfig  # noqa: E402


class Maps:
    """make_map for a plain script: the maps it made, destroyed by close()."""

    def __init__(self):
        self.maps = []

    def __call__(self, config):
        import tibki

        self.maps.append(tibki.BKIMap(config))
        return self.maps[-1]

    def close(self):
        for m in self.maps:
            m.destroy()


def _sorted_rows(points, labels):
    rows = np.column_stack([points.astype(np.float64), labels])
    return rows[np.lexsort(rows.T[::-1])]


def _beams(rng, n, reach, dim, origin):
    az = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(1.0, reach, n)
    if dim == 2:
        return np.c_[r * np.cos(az), r * np.sin(az)] + origin
    el = rng.uniform(-0.4, 0.05, n)
    return np.c_[r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)] + origin


def _both_layouts(make_map, points, origin, labels=None, **cfg):
    """(training set, extracted counts) of the sparse and of the hashed layout."""
    out = []
    for layout in ("pointer", "hashed"):
        m = make_map(MapConfig(layout=layout, **cfg))
        training = m.training_from_scan(points, origin=origin, labels=labels, out_of_extent="drop")
        m.insert_training(training.points, training.labels)
        out.append((training, m.extract_counts()))
    return out


def _assert_layouts_agree(result):
    (ts, (ks, cs)), (th, (kh, ch)) = result
    np.testing.assert_array_equal(_sorted_rows(ts.points, ts.labels), _sorted_rows(th.points, th.labels))
    assert len(ks) == len(kh) > 0
    # the same voxels (packed keys: a sort of int64, fast on millions of voxels) with the same counts
    from tibki.kernels.keys import pack_keys

    order_s, order_h = np.argsort(pack_keys(ks)), np.argsort(pack_keys(kh))
    np.testing.assert_array_equal(ks[order_s], kh[order_h])
    np.testing.assert_allclose(cs[order_s], ch[order_h], rtol=1e-5, atol=1e-6)


def long_random_beams(make_map, rng):
    """Random beams out to 26.5, 60 and 80 m."""
    for reach, n in ((26.5, 300), (60.0, 80), (80.0, 40)):
        _assert_layouts_agree(_both_layouts(make_map, _beams(rng, n, reach, 3, 0.0), (0.0, 0.0, 0.0)))


def points_on_cell_faces(make_map, rng):
    """Every coordinate a multiple of ds_resolution (0.1) or free_resolution (0.5), from origins on and
    off cell boundaries."""
    for origin in ((0.0, 0.0, 0.0), (0.5, -1.5, 0.1), (0.05, 0.03, 0.07), (0.123, 0.456, 0.789)):
        step = rng.choice([0.1, 0.5], size=(300, 1))
        points = np.round(rng.uniform(-12, 12, (300, 3)) / step) * step
        points[:, 2] = np.round(rng.uniform(-1.5, 1.5, 300) / 0.1) * 0.1
        _assert_layouts_agree(_both_layouts(make_map, points, origin))


def _labelled(make_map, rng, dim, num_class):
    points = _beams(rng, 300, 30.0, dim, 0.0)
    labels = rng.integers(1, num_class, len(points))
    _assert_layouts_agree(_both_layouts(make_map, points, (0.0,) * dim, labels=labels, dim=dim,
                                        num_class=num_class))


def labelled_2d(make_map, rng):
    """2-D scans, K = 2 and 4."""
    for num_class in (2, 4):
        _labelled(make_map, rng, 2, num_class)


def labelled_3d(make_map, rng):
    """3-D labelled scans, K = 4 and 20."""
    for num_class in (4, 20):
        _labelled(make_map, rng, 3, num_class)


def lidar_to_long_range(make_map, rng):
    """A 64-beam ring scan whose ground rays reach far (the 120 m case of memory_smoke, smaller)."""
    az = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    el = np.radians(np.linspace(-24.8, 2.0, 64))
    E, A = np.meshgrid(el, az, indexing="ij")
    r = np.clip(1.73 / np.maximum(np.sin(-E), 1e-3), 2, 120.0) * rng.uniform(0.98, 1.02, E.shape)
    points = np.c_[(r * np.cos(E) * np.cos(A)).ravel(), (r * np.cos(E) * np.sin(A)).ravel(),
                   (r * np.sin(E)).ravel()]
    _assert_layouts_agree(_both_layouts(make_map, points, (0.0, 0.0, 0.0)))



GROUPS = {"occupancy": (long_random_beams, points_on_cell_faces, lidar_to_long_range),
          "labelled": (labelled_2d, labelled_3d)}


if __name__ == "__main__":
    import tibki

    group = sys.argv[1]
    tibki.init("cpu", threads=2, **({"debug": True} if "--debug" in sys.argv[2:] else {}))
    maps = Maps()
    try:
        for case in GROUPS[group]:
            case(maps, np.random.default_rng(12345))
            print(f"{case.__name__}: ok", flush=True)
    finally:
        maps.close()
