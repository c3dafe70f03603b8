"""Many-class (K = 20) 3-D maps: their 2³ leaf blocks keep the oracle's counts, and the memory target.

Run by tests/test_many_class_layout.py in a pytest process of its own (the conftest's fixtures and options
hold): its K = 20 pointer and hashed arenas are the largest trees of the suite, and built late in the test
process, after some forty other trees, Taichi 1.7.4 aborted in the first kernel on the new K = 20 tree (the
heap trouble in the notes of kernels/grid.Arena; a process that builds few trees, as `tibki` does, never met it).

    python -m pytest tests/scripts/many_class_cases.py [--arch cpu] [--taichi-debug]
"""
import numpy as np
import pytest

from conftest import assert_counts_close
from tibki import MapConfig
from tibki.core.oracle import oracle_counts
from tibki.sim.synthetic import synthetic_scan

K = 20


@pytest.mark.parametrize("layout", ["auto", "hashed"])  # auto: the backend's own (sparse on CPU and CUDA)
def test_k20_counts_match_the_oracle(make_map, rng, layout):
    # ℓ = 2.5 voxels: every ball spans more than one 2³ block along each axis
    cfg = MapConfig(num_class=K, resolution=0.1, ell=0.25, sf2=1.7, layout=layout)
    m = make_map(cfg)
    assert m.stats()["leaf_block"] == 2
    points = (rng.random((3000, 3)) * 3.0 - 1.5).astype(np.float32)
    labels = rng.integers(0, K, len(points))
    m.insert_training(points, labels)
    m.insert_training(points[:500], labels[:500])  # into blocks that exist
    table = m.extract()
    everything = np.concatenate([points, points[:500]]), np.concatenate([labels, labels[:500]])
    keys, counts = oracle_counts(*everything, cfg.resolution, cfg.ell, cfg.sf2, K)
    compared = assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6 * cfg.sf2)
    assert compared >= len(keys) > 0
    assert m.num_observed() == len(table)


def test_k20_map_of_a_lidar_scan_is_within_4k_plus_16_bytes_per_voxel(make_map):
    """The memory target on bench_suite's semantic K = 20 figure: one simulated 64 × 2048 LiDAR scan of
    the room, 0.3 m, ℓ 0.3, σ0 10 (a count of blocks and voxels, not a time; 125.7 with 4³ leaf blocks)."""
    from tibki.core.runtime import pointer_snodes_supported

    if not pointer_snodes_supported():  # a hashed pool also holds the blocks that ℓ-balls only might reach
        pytest.skip("the memory target is the pointer layout's; this backend has no pointer SNodes")
    origin = np.array([0.0, 0.0, 1.5])
    points, _ = synthetic_scan(origin=origin)
    m = make_map(MapConfig(num_class=K, resolution=0.3, ell=0.3, sf2=10.0, max_range=30.0, layout="pointer"))
    m.insert_scan(points, origin=origin, labels=np.arange(len(points)) % (K - 1) + 1)
    stats = m.stats()
    assert stats["observed_voxels"] > 50_000 and stats["leaf_block"] == 2
    assert stats["bytes_per_observed_voxel"] <= 4 * K + 16


@pytest.mark.parametrize("layout", ["auto", "hashed"])
def test_k20_query_view_and_file_agree_with_extract(make_map, rng, tmp_path, layout):
    """Every reader of a 2³-block map finds the voxels extract() lists: query, the MapView @ti.func, a saved file."""
    import taichi as ti

    from tibki import BKIMap

    m = make_map(MapConfig(num_class=K, resolution=0.1, ell=0.25, layout=layout))
    points = (rng.random((2000, 3)) * 2.0).astype(np.float32)
    m.insert_scan(points, origin=(1.0, 1.0, 1.0), labels=rng.integers(1, K, len(points)))
    table = m.extract().sorted()
    centres = ((table.keys + 0.5) * 0.1).astype(np.float32)
    post = m.query(centres)
    assert post.observed.all()
    np.testing.assert_allclose(post.prob, table.prob, atol=1e-6)
    np.testing.assert_array_equal(post.label, table.label)
    m.save(tmp_path / "m.npz")
    loaded = BKIMap.load(tmp_path / "m.npz")
    try:
        again = loaded.extract().sorted()
        np.testing.assert_array_equal(again.keys, table.keys)
        np.testing.assert_allclose(again.counts, table.counts, rtol=1e-6)
    finally:
        loaded.destroy()
    view = m.view()
    state = np.zeros(len(centres), np.int32)

    @ti.kernel
    def read(p: ti.types.ndarray(dtype=ti.f32, ndim=2), state: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for i in range(p.shape[0]):
            state[i] = view.state(ti.Vector([p[i, 0], p[i, 1], p[i, 2]]))

    read(centres, state)
    np.testing.assert_array_equal(state, post.state)
