"""The hashed block layout (the default where pointer SNodes are missing): its host-built hash table,
a pool that grows, unbounded extents, merges, files, views and its memory budget."""
import gc

import numpy as np
import pytest
import taichi as ti

from conftest import assert_counts_close
from tibki import ExtentError, MapConfig
from tibki.kernels import grid as grid_module
from tibki.kernels.hashed import EMPTY, blocks_touched, build_table, hash_blocks
from tibki.core.oracle import oracle_counts
from tibki.core.runtime import pointer_snodes_supported


def probe(keys, slots, block):
    """Linear probing in numpy, independent of the device's loop: the slot of `block`, or EMPTY."""
    mask = len(slots) - 1
    h = int(hash_blocks(np.asarray([block]), mask)[0])
    while slots[h] != EMPTY:
        if tuple(keys[h]) == tuple(block):
            return int(slots[h])
        h = (h + 1) & mask
    return EMPTY


def points_in_more_blocks_than(capacity: int, extra_side: int = 0) -> np.ndarray:
    """One point at the centre of each 0.8 m block (8³ voxels at 0.1 m) of a cube of more blocks than capacity."""
    side = int(np.ceil((capacity + 1) ** (1 / 3))) + extra_side
    return ((np.indices((side,) * 3).reshape(3, -1).T + 0.5) * 0.8).astype(np.float32)


def test_host_table_finds_every_block_at_its_slot(rng):
    blocks = np.unique(rng.integers(0, 40, (3000, 3)), axis=0).astype(np.int32)
    keys, slots = build_table(blocks, 8192)
    assert (slots != EMPTY).sum() == len(blocks)
    for i in rng.choice(len(blocks), 300, replace=False):
        assert probe(keys, slots, blocks[i]) == i
    assert probe(keys, slots, (41, 0, 0)) == EMPTY


def test_hash_matches_the_device_i32_arithmetic():
    blocks = np.array([[0, 0, 0], [1, 2, 3], [70000, 123456, 2000000], [2097151, 2097151, 2097151]], np.int32)
    out = np.zeros(len(blocks), np.int32)

    @ti.kernel
    def device_hash(b: ti.types.ndarray(dtype=ti.i32, ndim=2), h: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for i in range(b.shape[0]):
            v = 0
            for a in ti.static(range(3)):
                v ^= b[i, a] * (73856093, 19349663, 83492791)[a]
            h[i] = v & 1048575

    device_hash(blocks, out)
    np.testing.assert_array_equal(out, hash_blocks(blocks, 1048575))


def test_blocks_touched_cover_every_voxel_with_mass(rng):
    points = (rng.random((400, 3)) * 4.0).astype(np.float32)
    keys, _ = oracle_counts(points, np.ones(len(points), int), 0.1, 0.3, 1.0, 2)
    blocks = blocks_touched(points, 10.0, np.array([-100, -100, -100]), 3.0, 8, (1000, 1000, 1000))
    needed = np.unique((keys + 100) // 8, axis=0)
    have = {tuple(b) for b in blocks}
    assert all(tuple(b) in have for b in needed)
    assert len(blocks) <= 1.5 * len(needed) + 8  # a margin of one voxel, not a cube around each point


def test_pool_grows_and_keeps_every_count(make_map, rng, monkeypatch):
    monkeypatch.setattr(grid_module, "INITIAL_POOL_BLOCKS", 8)
    m = make_map(MapConfig(layout="hashed", ell=0.2))
    # four batches of points in more blocks than the (possibly reused) pool holds
    centres = points_in_more_blocks_than(m.storage.arena.table.capacity, extra_side=1)
    jitter = (rng.random(centres.shape) * 0.4 - 0.2).astype(np.float32)
    batches = np.array_split(centres + jitter, 4)
    capacities = []
    for points in batches:
        m.insert_training(points, np.ones(len(points), np.int32))
        capacities.append(m.storage.arena.table.capacity)
    assert capacities[0] >= 8 and capacities[-1] > capacities[0]  # it grew, and kept what it held
    points = np.concatenate(batches)
    keys, counts = oracle_counts(points, np.ones(len(points), int), 0.1, 0.2, 1.0, 2)
    table = m.extract()
    assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6)
    assert m.stats()["layout"] == "hashed>dense" and m.stats()["active_blocks"] == m.storage.arena.table.used


def test_balls_wider_than_a_block(make_map, rng):
    # ℓ = 10 voxels: a ball spans 3 leaf blocks per axis, past the per-point cache of 2^dim blocks
    points = (rng.random((60, 3)) * 3.0).astype(np.float32)
    labels = rng.integers(0, 2, len(points))
    m = make_map(MapConfig(layout="hashed", ell=1.0))
    m.insert_training(points, labels)
    keys, counts = oracle_counts(points, labels, 0.1, 1.0, 1.0, 2)
    table = m.extract()
    assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6)


def test_unbounded_extent_far_from_the_origin(make_map, rng):
    m = make_map(MapConfig(layout="hashed", ell=0.3))  # default extent: 1 km × 1 km × 64 m
    corners = np.array([[-480.0, -490.0, -25.0], [470.0, 495.0, 28.0], [0.0, 0.0, 0.0]])
    points = np.concatenate([(rng.random((200, 3)) + c) for c in corners]).astype(np.float32)
    labels = rng.integers(0, 2, len(points))
    m.insert_training(points, labels)
    keys, counts = oracle_counts(points, labels, 0.1, 0.3, 1.0, 2)
    table = m.extract()
    assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6)
    post = m.query(np.array([[0.0, 0.0, 30.0], [-300.0, 200.0, 1.0]], np.float32))  # blocks never stored
    assert not post.observed.any() and np.allclose(post.prob, 0.5)


def test_hashed_maps_equal_sparse_maps(make_map, rng):
    if not pointer_snodes_supported():
        pytest.skip("compares with the pointer layout, which needs pointer SNodes")
    for num_class, kernel in ((2, "sparse"), (5, "sparse"), (5, "counting")):
        maps = [make_map(MapConfig(layout=layout, num_class=num_class, kernel=kernel, dim=2))
                for layout in ("pointer", "hashed")]
        for _ in range(3):
            points = (rng.random((2000, 2)) * 20.0 - 10.0).astype(np.float32)
            labels = rng.integers(1, num_class, len(points))
            for m in maps:
                m.insert_scan(points, origin=(0.0, 0.0), labels=labels if num_class > 2 else None)
        sparse, hashed = (m.extract().sorted() for m in maps)
        np.testing.assert_array_equal(hashed.keys, sparse.keys)
        np.testing.assert_allclose(hashed.counts, sparse.counts, rtol=1e-6, atol=1e-7)
        probe_points = (rng.random((500, 2)) * 24.0 - 12.0).astype(np.float32)
        a, b = (m.query(probe_points) for m in maps)
        np.testing.assert_array_equal(b.state, a.state)
        np.testing.assert_allclose(b.prob, a.prob, atol=1e-6)  # float atomics add in any order


def test_merge_save_load_and_reuse(make_map, rng, tmp_path):
    cfg = MapConfig(layout="hashed", ell=0.2, num_class=3)
    first, second, both = make_map(cfg), make_map(cfg), make_map(cfg)
    parts = [((rng.random((500, 3)) * 5.0 + 4.0 * i).astype(np.float32), rng.integers(0, 3, 500)) for i in range(2)]
    for m, (points, labels) in zip((first, second), parts):
        m.insert_training(points, labels)
        both.insert_training(points, labels)
    first.merge(second)
    whole = both.extract().sorted()
    merged = first.extract().sorted()
    np.testing.assert_array_equal(merged.keys, whole.keys)
    np.testing.assert_allclose(merged.counts, whole.counts, rtol=1e-5, atol=1e-6)
    first.save(tmp_path / "m.npz")
    loaded = type(first).load(tmp_path / "m.npz")
    try:
        np.testing.assert_allclose(loaded.extract().sorted().counts, merged.counts, rtol=1e-6)
    finally:
        loaded.destroy()
    arena = second.storage.arena
    second.destroy()
    fresh = make_map(cfg)
    assert fresh.storage.arena is arena  # the freed pool is reused ...
    assert fresh.num_observed() == 0 and not fresh.query(parts[1][0][:50]).observed.any()  # ... empty


def test_view_reads_a_hashed_map(make_map, rng):
    m = make_map(MapConfig(layout="hashed", ell=0.3))
    points = (rng.random((800, 3)) * 4.0).astype(np.float32)
    m.insert_scan(points, origin=(2.0, 2.0, 2.0))
    view = m.view()
    probes = (rng.random((400, 3)) * 5.0 - 0.5).astype(np.float32)
    prob, state = np.zeros(len(probes), np.float32), np.zeros(len(probes), np.int32)

    @ti.kernel
    def read(p: ti.types.ndarray(dtype=ti.f32, ndim=2), prob: ti.types.ndarray(dtype=ti.f32, ndim=1),
             state: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for i in range(p.shape[0]):
            x = ti.Vector([p[i, 0], p[i, 1], p[i, 2]])
            prob[i] = view.probability(x)
            state[i] = view.state(x)

    read(probes, prob, state)
    expected = m.query(probes)
    np.testing.assert_allclose(prob, expected.prob, atol=1e-6)
    np.testing.assert_array_equal(state, expected.state)
    with pytest.raises(ValueError, match="view"):
        m.counts


def test_a_view_pins_the_pool(make_map, rng, monkeypatch):
    monkeypatch.setattr(grid_module, "INITIAL_POOL_BLOCKS", 8)
    m = make_map(MapConfig(layout="hashed", ell=0.2))
    view = m.view()
    points = points_in_more_blocks_than(m.storage.arena.table.capacity)  # than the (possibly reused) pool holds
    labels = np.ones(len(points), np.int32)
    with pytest.raises(ExtentError, match="pool_blocks"):  # growing would move the fields under its kernels
        m.insert_training(points, labels)
    assert m.num_observed() == 0
    del view
    gc.collect()
    m.insert_training(points, labels)  # no view left: the pool grows
    sized = make_map(MapConfig(layout="hashed", ell=0.2, pool_blocks=m.storage.arena.table.used))
    kept = sized.view()
    sized.insert_training(points, labels)  # big enough from the start: the view stays valid
    assert kept.alive and sized.num_observed() == m.num_observed()


def test_pool_over_the_memory_budget_is_a_clear_error(make_map, rng, monkeypatch):
    m = make_map(MapConfig(layout="hashed", ell=0.2))
    monkeypatch.setenv("TIBKI_DENSE_BYTES", str(64 * 4096))  # 64 blocks of 8³ voxels × 2 classes
    points = (rng.random((2000, 3)) * 20.0).astype(np.float32)
    with pytest.raises(ExtentError, match="TIBKI_DENSE_BYTES"):
        m.insert_training(points, np.ones(len(points), np.int32))
    assert m.num_observed() == 0  # refused before any kernel wrote to the map
