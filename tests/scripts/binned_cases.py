"""The binned scatter (kernels/binned_scatter.py) against scatter_ball, voxel by voxel, for one
layout: 2-D and 3-D, K = 2 and 20 (in 3-D, 20 takes the small bins), balls 1 … 4 voxels in radius,
points far apart, on cell faces and at the map's edge, fused in three batches. Run in a child process by tests/test_binned_scatter.py:
the arenas of these kinds would add Taichi trees to the test process (kernels/grid.py says why that
is bounded).

    python tests/scripts/binned_cases.py LAYOUT [--debug]     # --debug: ti.init(debug=True)
"""
import sys

import numpy as np

from tibki import MapConfig

# (resolution, ℓ): balls of 1, 2.5 and 4 voxels (boxes 2, 5 and 8 wide), 3.7 (8 wide, not whole) and 2 (4 wide,
# the common ℓ = 2 voxels). Boxes 2 and 4 wide add two rows a vector (binned_scatter.lane_count), the others one.
BALLS = ((0.2, 0.2), (0.1, 0.25), (0.05, 0.2), (0.1, 0.37), (0.1, 0.2))
ALL = [(dim, num_class, ball) for dim in (2, 3) for num_class in (2, 20) for ball in BALLS[:3]]
# (dim, K, ball) by layout: the pointer layout every one; the others what their addresses change (the
# hashed one finds blocks through its table; the dense window is the pointer layout's DIRECT address)
CASES = {"pointer": ALL + [(2, 2, BALLS[3]), (3, 2, BALLS[3]), (2, 2, BALLS[4]), (3, 2, BALLS[4]), (3, 20, BALLS[4])],
         "hashed": [case for case in ALL if case[2] == BALLS[1]] + [(3, 2, BALLS[0]), (3, 2, BALLS[2]),
                                                                   (3, 2, BALLS[4])],
         "dense": [(2, 20, BALLS[2]), (3, 2, BALLS[1])]}


def training_points(rng, dim: int, config: MapConfig, n: int = 1500) -> np.ndarray:
    """Clustered and scattered points, some on cell faces, some a ball and a voxel from the map's edge."""
    import tibki

    probe = tibki.BKIMap(config)
    lo, hi = probe._inner_lo + probe.origin_m + 1e-3, probe._inner_hi + probe.origin_m - 1e-3  # (float32)
    probe.destroy()
    cluster = rng.normal(0.0, 1.5, (n, dim))
    scattered = rng.uniform(-20.0, 20.0, (n // 4, dim))
    faces = np.round(rng.uniform(-3.0, 3.0, (n // 4, dim)) / config.resolution) * config.resolution
    edge = np.array([lo, hi, np.where(np.arange(dim) % 2 == 0, lo, hi)])
    points = np.concatenate([cluster, scattered, faces, edge])
    return points[np.all((points >= lo) & (points <= hi), axis=1)].astype(np.float32)


class Recorded:
    """A map's binned scatter that keeps what each call returned (None: it took scatter_ball)."""

    def __init__(self, binned):
        self.binned, self.results = binned, []

    def applies(self, radius_vox):
        return self.binned.applies(radius_vox)

    def __call__(self, *args):
        self.results.append(self.binned(*args))
        return self.results[-1]


def compare(layout: str, dim: int, num_class: int, resolution: float, ell: float, rng) -> str:
    """One case: the binned map and the scatter_ball map hold the same voxels and counts."""
    import tibki

    extent = (48.0,) * dim if dim == 2 else (256 * resolution,) * 3  # (a dense window of 256³ at most)
    config = MapConfig(layout=layout, dim=dim, num_class=num_class, resolution=resolution, ell=ell, sf2=1.3,
                       extent=extent)
    points = training_points(rng, dim, config)
    labels = rng.integers(0, num_class, len(points))
    tables = []
    for binned in (True, False):
        m = tibki.BKIMap(config)
        if not binned:
            m._binned = None  # scatter_ball, the per-pair design the binned scatter replaces on the CPU
        else:
            assert m._binned is not None and m._binned.applies(ell / resolution)
            m._binned = Recorded(m._binned)
        for batch in np.array_split(np.arange(len(points)), 3):  # (the buffers are reused between calls)
            m.insert_training(points[batch], labels[batch])
        if binned:
            assert m._binned.results == [{}] * 3, m._binned.results  # it ran, and every check held
        keys, counts = m.extract_counts()
        order = np.lexsort(keys.T[::-1])
        tables.append((keys[order], counts[order]))
        m.destroy()
    (kb, cb), (ks, cs) = tables
    assert len(kb) == len(ks) > 0, (len(kb), len(ks))
    np.testing.assert_array_equal(kb, ks)
    np.testing.assert_allclose(cb, cs, rtol=2e-5, atol=1e-6)
    return f"{layout} dim {dim} K {num_class} r {ell / resolution:g}: {len(kb)} voxels ok"


if __name__ == "__main__":
    import tibki

    layout = sys.argv[1]
    tibki.init("cpu", threads=2, **({"debug": True} if "--debug" in sys.argv[2:] else {}))
    rng = np.random.default_rng(2024)
    for dim, num_class, (resolution, ell) in CASES[layout]:
        print(compare(layout, dim, num_class, resolution, ell, rng), flush=True)
