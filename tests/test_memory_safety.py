"""Inputs that once corrupted the heap (issue 23), and the checks that keep kernels in bounds.

Long-range beams, points on cell faces, origins on and off cell boundaries, K = 2, 4, 20, 2-D and 3-D:
the pointer layout (scratch-grid down-sampling in kernels) against the hashed one (the numpy twin), and
the map against the float64 oracle where the size allows. Run them bounds-checked too:
`pytest --taichi-debug tests/test_memory_safety.py`.
"""
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import CHILD_CWD, assert_counts_close, load_script
from tibki import MapConfig
from tibki.core.errors import InputWarning
from tibki.core.oracle import oracle_counts

memory_cases = load_script("tests/scripts", "memory_cases")
_beams, _both_layouts, _assert_layouts_agree = (memory_cases._beams, memory_cases._both_layouts,
                                                memory_cases._assert_layouts_agree)


SCRIPT = Path(__file__).parent / "scripts" / "memory_cases.py"


@pytest.mark.parametrize("group", ["occupancy", "labelled"])
def test_layouts_agree_on_inputs_that_corrupted_the_heap(request, group):
    """Long random beams (26.5, 60, 80 m), points on cell faces from origins on and off boundaries, a
    64-beam scan to 120 m, labelled 2-D and 3-D scans with K = 2, 4, 20: the pointer layout (kernel
    down-sampling) builds the same training set and counts as the hashed one (numpy down-sampling).
    In a child process each (tests/scripts/memory_cases.py says why)."""
    debug = ["--debug"] if request.config.getoption("--taichi-debug") else []
    run = subprocess.run([sys.executable, str(SCRIPT), group] + debug, capture_output=True, text=True,
                         timeout=900, cwd=CHILD_CWD)
    assert run.returncode == 0, f"{group}: rc {run.returncode}\n{run.stdout[-2000:]}{run.stderr[-3000:]}"
    assert run.stdout.count(": ok") == len(memory_cases.GROUPS[group])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 31 - 1), resolution=st.sampled_from([0.1, 0.2, 0.25]),
       ell_voxels=st.floats(1.0, 3.0), origin=st.tuples(*[st.floats(-3, 3)] * 3),
       on_faces=st.booleans())
def test_random_scans_match_the_oracle(make_map, seed, resolution, ell_voxels, origin, on_faces):
    """Any scan: the layouts build the same training set, and the map holds the oracle's voxels and counts."""
    rng = np.random.default_rng(seed)
    points = _beams(rng, 150, 10.0, 3, np.asarray(origin))
    if on_faces:
        points = np.round(points / resolution) * resolution
    cfg = dict(resolution=resolution, ell=resolution * ell_voxels, ds_resolution=resolution,
               free_resolution=resolution * 3)
    result = _both_layouts(make_map, points, origin, **cfg)
    _assert_layouts_agree(result)
    training, (keys, counts) = result[0]
    oracle_keys, oracle = oracle_counts(training.points, training.labels, resolution, cfg["ell"], 1.0, 2)
    # (a voxel at d ≈ ℓ gets ~1e-7 in float32 and none in float64: within atol, a voxel in one table only)
    assert assert_counts_close(oracle_keys, oracle, keys, counts, rtol=1e-4, atol=1e-6) >= len(oracle_keys) > 0


def test_the_cell_table_counts_each_bad_index_and_writes_nothing_through_it(make_map):
    """Each pass of the down-sampling's cell table fed an index it must not use (a cell outside the box,
    a block past the table or without a slot, a place past its block, a cell number past the sums, a
    label past the counts): counted in `bad`, nothing written through it."""
    from tibki.kernels import cell_table as ct

    make_map(MapConfig(layout="pointer"))
    if not ct.supported():
        pytest.skip("this backend reduces cells in numpy: it has no cell table")
    points = np.array([[0.05, 0.05, 0.05], [0.15, 0.05, 0.05], [0.05, 0.25, 0.05], [9.0, 9.0, 9.0]], np.float32)
    inv_ds, key_lo, extent, per_axis = np.float32(10.0), np.zeros(3, np.int32), np.full(3, 8, np.int32), \
        np.ones(3, np.int32)
    table, bad = np.zeros(1, np.int32), np.zeros(len(ct.BAD_NAMES), np.int32)
    block_of, place_of = np.empty(4, np.int32), np.empty(4, np.int32)
    ct.locate_cells(points, inv_ds, key_lo, extent, per_axis, table, block_of, place_of, bad, 3)
    assert bad.tolist() == [1, 0, 0, 0] and block_of.tolist() == [0, 0, 0, -1] and table.tolist() == [1]
    assert place_of[:3].tolist() == [0, 64, 16]  # row-major in the 8³ block: (0,0,0), (1,0,0), (0,2,0)

    pool = np.zeros((1, 512), np.int32)
    table[0], bad[:] = 0, 0  # block 0 marked but given no slot: all three points refused
    ct.mark_cells(block_of, place_of, table, pool, bad)
    assert bad[ct.BAD_BLOCK] == 3 and not pool.any()
    table[0] = 1
    bad[:] = 0
    ct.mark_cells(np.array([0, 5, 0, -1], np.int32), np.array([0, 8, 600, 0], np.int32), table, pool, bad)
    assert bad.tolist() == [0, 2, 0, 0] and np.flatnonzero(pool).tolist() == [0]

    pool[0, 0] = 3  # a cell number past the sums' rows
    sums, label_counts = np.zeros((2, 3)), np.zeros((2, 2), np.int32)
    bad[:] = 0
    ct.accumulate(points[:2], np.array([1, 1], np.int32), np.array([0, 0], np.int32), np.array([0, 0], np.int32),
                  table, pool, 1, sums, label_counts, bad, 3)
    assert bad[ct.BAD_NUMBER] == 2
    pool[0, 0] = 1
    bad[:] = 0
    ct.accumulate(points[:2], np.array([2, -1], np.int32), np.array([0, 0], np.int32), np.array([0, 0], np.int32),
                  table, pool, 1, sums, label_counts, bad, 3)
    assert bad[ct.BAD_LABEL] == 2
    assert not sums.any() and not label_counts.any()


def test_a_map_that_outgrows_pointer_memory_moves_to_the_hashed_layout(make_map, rng, monkeypatch):
    """With the pointer-memory limit just below what the process holds, the sparse map moves to a hashed
    pool and ends with the hashed map's counts; the scratch grid falls back to numpy."""
    from tibki.kernels import pointer_memory
    from tibki.kernels.grid import _arenas

    points = _beams(rng, 800, 20.0, 3, 0.0)
    reference = make_map(MapConfig(layout="hashed"))
    for part in (points[:100], points[100:]):
        reference.insert_scan(part, origin=(0.0, 0.0, 0.0))
    m = make_map(MapConfig(layout="pointer"))
    m.insert_scan(points[:100], origin=(0.0, 0.0, 0.0))
    monkeypatch.setenv("TIBKI_POINTER_BYTES", str(pointer_memory.held_bytes(_arenas) - 1))  # full: no growth fits
    with pytest.warns(InputWarning, match="outgrows Taichi's pointer memory"):
        m.insert_scan(points[100:], origin=(0.0, 0.0, 0.0))
    assert m.layout == "hashed"
    keys, counts = m.extract_counts()
    ref_keys, ref_counts = reference.extract_counts()
    assert len(keys) == len(ref_keys)
    assert_counts_close(ref_keys, ref_counts, keys, counts, rtol=1e-5, atol=1e-6)


def test_pointer_memory_growth_is_refused_over_the_limit(make_map):
    from tibki.kernels import pointer_memory
    from tibki.kernels.grid import _arenas

    m = make_map(MapConfig(layout="pointer"))
    m.insert_training([[0.05, 0.05, 0.05]], [1])
    arena = m._grid.arena
    held = pointer_memory.held_bytes(_arenas)
    pointer_memory.check_growth(arena, _arenas, 10, limit=held + 2 ** 30)  # fits
    with pytest.raises(pointer_memory.PointerMemoryError, match=r"more blocks of 4096 bytes.*--layout hashed"):
        pointer_memory.check_growth(arena, _arenas, 10 ** 6, limit=held + 2 ** 20)
    # an already active block needs nothing
    block = ((np.floor(np.array([[0.05, 0.05, 0.05]]) / 0.1).astype(np.int64) - m._key_lo) // m._grid.leaf)
    block[:, 0] += m._grid.index_lo // m._grid.leaf
    assert pointer_memory.new_blocks_among(arena, block) == 0
    assert pointer_memory.new_blocks_among(arena, block + 1) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m.insert_training([[0.05, 0.05, 0.05]], [1])  # no move, no warning under the default limit
    assert m.layout == "pointer"
