"""The binned scatter of the CPU (kernels/binned_scatter.py): its box of offsets by brute force, its
maps voxel by voxel against scatter_ball on every layout, its way back to scatter_ball, and its checks
of the indices other kernels produced (a failed check writes nothing and fails the update)."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CHILD_CWD, assert_counts_close, load_script
from tibki import MapConfig
from tibki.kernels import binned_scatter
from tibki.core.oracle import oracle_counts
from tibki.core.training import InternalKernelError

SCRIPT = Path(__file__).parent / "scripts" / "binned_cases.py"
binned_cases = load_script("tests/scripts", "binned_cases")

pytestmark = pytest.mark.skipif("config.getoption('--arch') != 'cpu'", reason="the binned scatter runs on the CPU")


@pytest.mark.parametrize("layout", ["pointer", "hashed", "dense"])
def test_binned_maps_equal_scatter_ball_maps(request, layout):
    """2-D and 3-D, K = 2 and 20, balls of 1, 2.5 and 4 voxels, points on faces and at the map's edge: the
    same voxels, counts within float32 rounding. In a child process (tests/scripts/binned_cases.py)."""
    debug = ["--debug"] if request.config.getoption("--taichi-debug") else []
    run = subprocess.run([sys.executable, str(SCRIPT), layout] + debug, capture_output=True, text=True,
                         timeout=900, cwd=CHILD_CWD)
    assert run.returncode == 0, f"{layout}: rc {run.returncode}\n{run.stdout[-2000:]}{run.stderr[-3000:]}"
    assert run.stdout.count("voxels ok") == len(binned_cases.CASES[layout])


@pytest.mark.parametrize("radius", [0.5, 1.0, 1.3, 2.0, 2.5, 3.0, 3.7, 4.0])
def test_box_holds_every_voxel_of_the_ball_and_fits_the_buffer(radius):
    """Every offset o with (o + ½ − f)² < r², in float32 as the kernels compute it, lies in the box
    [⌈f − ½ − r⌉, … + width); and a box from any voxel of a bin lies inside the bin's buffer (the halo)."""
    width, halo = binned_scatter.box_geometry(radius)
    r = np.float32(radius)
    fractions = np.concatenate([np.random.default_rng(5).random(20000), [0.0, 0.5, 1 - 2 ** -24, 1.0, 0.25, 0.75]])
    fractions = fractions.astype(np.float32)  # (a float32 fraction can round up to 1.0)
    first = np.ceil(fractions - np.float32(0.5) - r).astype(np.int64)
    offsets = np.arange(-10, 11)
    d = (offsets[None, :].astype(np.float32) + np.float32(0.5)) - fractions[:, None]
    inside = d * d < r * r
    rows, cols = np.nonzero(inside)
    assert np.all(offsets[cols] >= first[rows]) and np.all(offsets[cols] < first[rows] + width)
    assert width == max(1, math.ceil(2 * radius))
    for edge in binned_scatter.BIN_EDGES[3]:
        side = edge + 2 * halo
        assert np.all(first + halo >= 0) and np.all((edge - 1) + first + halo + width <= side)


def test_bins_are_the_largest_whose_buffer_fits():
    """A buffer of (edge + 2·halo)^dim × K f32 within BUFFER_BYTES (256 KiB): 3-D r = 2 (halo 3) takes
    24 for K = 2 (2·30³·4 = 216,000 bytes), 16 for K = 3 … 6 (6·22³·4 = 255,552), 8 beyond; 2-D 32."""
    assert [binned_scatter.bin_edge_for(3, k, 2.0) for k in (2, 3, 6, 7, 20)] == [24, 16, 16, 8, 8]
    assert binned_scatter.bin_edge_for(3, 20, 2.5) == 8  # the smallest, though it does not fit
    assert binned_scatter.bin_edge_for(2, 20, 4.0) == 32


def test_ball_wider_than_the_box_limit_takes_scatter_ball(make_map, rng):
    cfg = MapConfig(resolution=0.05, ell=0.25)  # 5 voxels: a box of 10
    m = make_map(cfg)
    assert not m._binned.applies(cfg.ell / cfg.resolution)
    points = rng.uniform(-0.5, 0.5, (300, 3)).astype(np.float32)
    labels = rng.integers(0, 2, len(points))
    m.insert_training(points, labels)
    table = m.extract()
    keys, counts = oracle_counts(points, labels, cfg.resolution, cfg.ell, cfg.sf2, 2)
    assert assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6) >= len(keys) > 0


def test_points_spread_over_too_many_bins_take_scatter_ball(make_map, rng, monkeypatch):
    monkeypatch.setattr(binned_scatter, "MAX_BIN_CELLS", 4)
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    # two clusters 30 m apart: some 13³ bins of 24 voxels, more than 4 × 400
    points = np.concatenate([rng.uniform(-0.3, 0.3, (200, 3)), rng.uniform(-0.3, 0.3, (200, 3)) + 30.0])
    points = points.astype(np.float32)
    labels = rng.integers(0, 2, len(points))
    grid = m._grid
    assert m._binned(grid, points, labels.astype(np.int32), m._field_key_lo, m._inv_res, 2.0, 1.0, 2) is None
    m.insert_training(points, labels)
    table = m.extract()
    keys, counts = oracle_counts(points, labels, 0.1, 0.2, 1.0, 2)
    assert assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6) >= len(keys) > 0


def _bin_plan(m, points, edge):
    """(key_lo, bin_lo, extent) of the points' bins, as BinnedScatter computes them."""
    key_lo = m._field_key_lo.astype(np.int32)
    cells = np.floor(points.astype(np.float64) * m._inv_res).astype(np.int64) - key_lo
    bin_lo = (cells.min(axis=0) // edge).astype(np.int32)
    return key_lo, bin_lo, (cells.max(axis=0) // edge - bin_lo + 1).astype(np.int32)


def test_a_point_outside_the_bins_is_counted_and_not_binned(make_map, rng):
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    points = rng.uniform(-3, 3, (500, 3)).astype(np.float32)
    key_lo, bin_lo, extent = _bin_plan(m, points, 16)
    extent[0] -= 1  # the last bins along x are left out
    bad = np.zeros(len(binned_scatter.BAD_NAMES), np.int32)
    bin_of, count = np.empty(len(points), np.int32), np.zeros(int(np.prod(extent)), np.int32)
    binned_scatter.count_bins(points, m._inv_res, key_lo, bin_lo, extent, 16, bin_of, count, bad, 3)
    cells = np.floor(points.astype(np.float64) * m._inv_res).astype(np.int64) - key_lo
    outside = cells[:, 0] // 16 - bin_lo[0] >= extent[0]
    assert outside.any() and bad[binned_scatter.BAD_BIN] == outside.sum()
    assert np.all(bin_of[outside] == -1) and count.sum() == (~outside).sum()


def test_a_bin_fuller_than_counted_is_not_written_past_its_end(make_map, rng):
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    points = rng.uniform(-1, 1, (400, 3)).astype(np.float32)
    key_lo, bin_lo, extent = _bin_plan(m, points, 16)
    bad = np.zeros(len(binned_scatter.BAD_NAMES), np.int32)
    bin_of, count = np.empty(len(points), np.int32), np.zeros(int(np.prod(extent)), np.int32)
    binned_scatter.count_bins(points, m._inv_res, key_lo, bin_lo, extent, 16, bin_of, count, bad, 3)
    end = np.cumsum(count).astype(np.int32)
    start = end - count
    fullest = int(np.argmax(count))
    end[fullest] -= 3  # a count that lies: three points have no row
    order = np.full(len(points) + 8, -1, np.int32)
    binned_scatter.sort_into_bins(bin_of, start, end, start.copy(), order, bad)
    assert bad[binned_scatter.BAD_ORDER] == 3
    assert np.all(order[len(points):] == -1)  # nothing past the rows
    assert np.sum(order >= 0) == len(points) - 3


def test_indices_that_do_not_hold_are_counted_and_nothing_is_written(make_map, rng):
    """A bin number outside the bins, a point number outside the points, a label outside the classes, and
    points that are not in the bin they are listed under: each is counted, and the map gets nothing from
    them."""
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    points = rng.uniform(-5, 5, (300, 3)).astype(np.float32)
    key_lo, bin_lo, extent = _bin_plan(m, points, 16)
    cells = np.floor(points.astype(np.float64) * m._inv_res).astype(np.int64) - key_lo
    home = np.ravel_multi_index(tuple((cells // 16 - bin_lo).T), tuple(extent))
    nbins = int(np.prod(extent))
    far = np.flatnonzero(np.any(np.abs(cells // 16 - cells[0] // 16) > 1, axis=1))
    assert len(far) > 0
    labels = np.ones(len(points), np.int32)
    labels[far[0]] = 7  # (it is far too: counted as a label, not as a box)
    # the rows of point 0's bin: point 0 (its own bin: fine), points of bins two or more away on an axis, a point
    # number past the points and one below them
    order = np.concatenate([[0], far, [len(points), -1]]).astype(np.int32)
    start, end = np.zeros(nbins, np.int32), np.zeros(nbins, np.int32)
    end[home[0]] = len(order)
    width, halo = binned_scatter.box_geometry(2.0)
    scratch = binned_scatter.Scratch(*binned_scatter.Scratch.shape_for(4, 2, 16 + 2 * halo, 3, m._grid.leaf))
    bad = np.zeros(len(binned_scatter.BAD_NAMES), np.int32)
    bins = np.array([home[0], -1, nbins], np.int32)
    index_lo, index_hi = m._grid.index_bounds
    scatter = binned_scatter.binned_kernel(width, binned_scatter.lane_count(width, 3))
    scatter(m._grid.field, m._grid.address, points, labels, order, start, end, bins, bin_lo, extent, 16, key_lo,
            index_lo, index_hi, m._inv_res, np.float32(2.0), np.float32(1.0), halo, 4,
            *scratch.fields(binned_scatter.lane_count(width, 3)), bad, m._grid.leaf)
    assert bad[binned_scatter.BAD_BIN_NUMBER] == 2 and bad[binned_scatter.BAD_POINT] == 2
    assert bad[binned_scatter.BAD_LABEL] == 1 and bad[binned_scatter.BAD_BOX] == len(far) - 1
    assert not scratch.buffer.to_numpy().any() and not scratch.rows.to_numpy().any()  # flushed and zero again
    scratch.destroy()
    table = m.extract()  # point 0's ball alone
    keys, counts = oracle_counts(points[:1], [1], 0.1, 0.2, 1.0, 2)
    assert_counts_close(keys, counts, table.keys, table.counts, rtol=1e-4, atol=1e-6)


def test_a_block_without_a_slot_and_a_voxel_outside_the_grid_are_counted_not_written(make_map, rng):
    """A hashed map's scatter into blocks no one reserved; a ball that crosses the grid's edge."""
    hashed = make_map(MapConfig(resolution=0.1, ell=0.2, layout="hashed"))
    points = rng.uniform(-1, 1, (50, 3)).astype(np.float32)
    labels = rng.integers(0, 2, len(points)).astype(np.int32)
    failed = hashed._binned(hashed._grid, points, labels, hashed._field_key_lo, hashed._inv_res, 2.0, 1.0, 2)
    assert set(failed) == {"block without a slot"} and failed["block without a slot"] > 0
    assert hashed.num_observed() == 0
    sparse = make_map(MapConfig(resolution=0.1, ell=0.2))
    edge = (sparse.lo_m - sparse.origin_m + 0.01).astype(np.float32)[None, :]  # its ball reaches below the grid
    failed = sparse._binned(sparse._grid, edge, np.ones(1, np.int32), sparse._field_key_lo, sparse._inv_res, 2.0,
                            1.0, 2)
    assert set(failed) == {"voxel outside the grid"}
    table = sparse.extract()  # the part of the ball inside the grid, as the oracle has it there
    keys, counts = oracle_counts(edge, [1], 0.1, 0.2, 1.0, 2)
    keys = keys + np.round(sparse.origin_m / 0.1).astype(np.int64)
    kept = np.all(keys >= np.floor(sparse.lo_m / 0.1 + 0.5).astype(np.int64), axis=1)
    assert failed["voxel outside the grid"] == (~kept).sum()
    assert_counts_close(keys[kept], counts[kept], table.keys, table.counts, rtol=1e-4, atol=1e-6)


def test_scratch_arrays_of_the_wrong_shape_are_refused(make_map, rng):
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    points = rng.uniform(-1, 1, (20, 3)).astype(np.float32)
    labels = rng.integers(0, 2, len(points)).astype(np.int32)
    key_lo, bin_lo, extent = _bin_plan(m, points, 16)
    width, halo = binned_scatter.box_geometry(2.0)
    side = 16 + 2 * halo
    order = np.arange(len(points), dtype=np.int32)
    start, end = np.zeros(int(np.prod(extent)), np.int32), np.zeros(int(np.prod(extent)), np.int32)
    end[:] = len(points)
    bad = np.zeros(len(binned_scatter.BAD_NAMES), np.int32)
    groups, voxels, rows, blocks = binned_scatter.Scratch.shape_for(2, 2, side, 3, m._grid.leaf)
    scratch = binned_scatter.Scratch(groups, voxels - 1, rows, blocks)  # the buffer one value short
    index_lo, index_hi = m._grid.index_bounds
    scatter = binned_scatter.binned_kernel(width, binned_scatter.lane_count(width, 3))
    scatter(m._grid.field, m._grid.address, points, labels, order, start, end, np.zeros(1, np.int32), bin_lo,
            extent, 16, key_lo, index_lo, index_hi, m._inv_res, np.float32(2.0), np.float32(1.0), halo, 2,
            *scratch.fields(binned_scatter.lane_count(width, 3)), bad, m._grid.leaf)
    assert bad[binned_scatter.BAD_SHAPE] == 2 and bad.sum() == 2  # each group, and nothing else ran
    assert m.num_observed() == 0
    scratch.destroy()
    whole = binned_scatter.Scratch(groups, voxels, rows, blocks)  # more groups than the scratch has rows
    bad[:] = 0
    scatter(m._grid.field, m._grid.address, points, labels, order, start, end, np.zeros(1, np.int32), bin_lo,
            extent, 16, key_lo, index_lo, index_hi, m._inv_res, np.float32(2.0), np.float32(1.0), halo, 3,
            *whole.fields(binned_scatter.lane_count(width, 3)), bad, m._grid.leaf)
    assert bad[binned_scatter.BAD_SHAPE] == 3 and bad.sum() == 3 and m.num_observed() == 0
    whole.destroy()


def test_one_scratch_serves_every_map_grows_when_asked_and_goes_after_a_failed_check(make_map, rng):
    """Maps of K = 2 and 3 share the process's scratch (at least SCRATCH_FLOOR); K = 20 with a wider ball needs
    a larger one, which K = 2 and 4 use next; a scatter whose check failed drops it, so that no unflushed mass
    reaches the next update."""
    binned_scatter.SCRATCH.release()
    points = rng.uniform(-1, 1, (200, 3)).astype(np.float32)
    maps = [make_map(MapConfig(resolution=0.1, ell=0.2, num_class=k)) for k in (2, 3)]
    for m in maps:
        m.insert_training(points, rng.integers(0, m.num_class, len(points)))
        assert binned_scatter.SCRATCH.scratch is not None
        if m is maps[0]:
            first = binned_scatter.SCRATCH.scratch
        assert binned_scatter.SCRATCH.scratch is first
    wide = make_map(MapConfig(resolution=0.1, ell=0.25, num_class=20))  # 20 × (8 + 2·4)³ voxels a buffer
    wide.insert_training(points, rng.integers(0, 20, len(points)))
    grown = binned_scatter.SCRATCH.scratch
    assert first.holds(binned_scatter.SCRATCH_FLOOR)
    assert grown is not first and grown.shape[1] == 20 * 16 ** 3 and grown.holds(first.shape)
    for m in (maps[0], make_map(MapConfig(resolution=0.1, ell=0.2, num_class=4))):
        m.insert_training(points, rng.integers(0, m.num_class, len(points)))
        assert binned_scatter.SCRATCH.scratch is grown
    m = maps[0]
    edge = (m.lo_m - m.origin_m + 0.01).astype(np.float32)[None, :]  # its ball reaches below the grid
    failed = m._binned(m._grid, edge, np.ones(1, np.int32), m._field_key_lo, m._inv_res, 2.0, 1.0, 2)
    assert set(failed) == {"voxel outside the grid"} and binned_scatter.SCRATCH.scratch is None


def test_a_failed_check_fails_the_update(make_map, rng, monkeypatch):
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    monkeypatch.setattr(binned_scatter.BinnedScatter, "__call__", lambda self, *args: {"label": 2})
    with pytest.raises(InternalKernelError, match="binned scatter"):
        m.insert_training(rng.uniform(-1, 1, (10, 3)), rng.integers(0, 2, 10))


def test_two_rows_share_a_vector_where_they_fit_in_eight_lanes():
    """lane_count: boxes of an even number of rows whose two rows fit AVX2's 8 f32 lanes take two rows a
    vector (2 and 4 wide), the others one (the cases of tests/scripts/binned_cases.py cover both)."""
    from tibki.kernels.binned_scatter import lane_count

    assert [lane_count(w, 3) for w in (2, 3, 4, 5, 6, 8)] == [4, 3, 8, 5, 6, 8]
    assert [lane_count(w, 2) for w in (2, 3, 4, 5)] == [4, 3, 8, 5]
