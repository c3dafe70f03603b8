"""Embedding rules: no ti.init behind the host's back, own fields, several maps, destroy."""
import subprocess
import sys

import numpy as np
import pytest
import taichi as ti

from tibki import BKIMap, MapConfig
from tibki.core.runtime import pointer_snodes_supported

from conftest import CHILD_CWD


def test_map_refuses_to_start_taichi_itself():
    code = "import tibki\ntry:\n    tibki.BKIMap()\nexcept RuntimeError as e:\n    print(e)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=CHILD_CWD)
    assert "Taichi is not initialised" in out.stdout


def test_init_refuses_a_second_init():
    import tibki

    with pytest.raises(RuntimeError, match="already initialised"):
        tibki.init("cpu")


def test_maps_coexist_with_host_fields_and_each_other(make_map):
    host = ti.field(ti.f32, shape=8)  # the host placed and used its own field first

    @ti.kernel
    def fill():
        for i in host:
            host[i] = i

    fill()
    a = make_map(MapConfig())
    b = make_map(MapConfig())
    a.insert_training([[0.05, 0.05, 0.05]], [1])
    b.insert_training([[1.05, 1.05, 1.05]], [0])
    assert a.extract().counts[:, 1].max() == pytest.approx(1.0)
    assert b.extract().counts[:, 1].max() == 0.0
    assert host.to_numpy().tolist() == list(range(8))


def test_destroyed_map_is_unusable_and_its_tree_is_reused(make_map):
    from tibki.kernels.grid import trees_built

    first = BKIMap(MapConfig())
    first.insert_training([[0.05, 0.05, 0.05]], [1])
    first.destroy()
    with pytest.raises(RuntimeError, match="destroyed"):
        first.extract()
    built = trees_built()
    second = make_map(MapConfig())
    assert trees_built() == built  # the freed tree was reused ...
    assert second.num_observed() == 0  # ... and it starts empty


def test_stats_report_the_layout(make_map):
    m = make_map(MapConfig(ell=0.2))  # ℓ = 0.2 reaches the 3 × 3 × 3 voxels around the point
    m.insert_training([[0.05, 0.05, 0.05]], [1])
    stats = m.stats()
    expected = "pointer" if pointer_snodes_supported() else "hashed"  # the layout "auto" picks
    assert stats["layout"].startswith(expected) and stats["observed_voxels"] == 27
    assert stats["active_blocks"] >= 1 and stats["bytes_per_observed_voxel"] > 0


def test_many_maps_share_trees_but_not_voxels(make_map):
    from tibki.kernels.grid import SLOTS_PER_ARENA

    count = SLOTS_PER_ARENA + 3  # spans two arenas
    maps = [make_map(MapConfig(ell=0.2)) for _ in range(count)]  # ℓ-balls of ±2 voxels, 4 voxels apart
    for i, m in enumerate(maps):
        m.insert_training([[0.05 + 0.4 * i, 0.05, 0.05]], [1])
    maps[2].destroy()  # clearing one slot leaves the others alone
    for i, m in enumerate(maps):
        if i == 2:
            continue
        table = m.extract()
        assert np.all(np.abs(table.keys - [4 * i, 0, 0]) <= 2)  # only its own point's ℓ-ball
        assert table.keys[np.argmax(table.counts[:, 1])].tolist() == [4 * i, 0, 0]
        assert m.query([[0.05 + 0.4 * ((i + 1) % count), 0.05, 0.05]]).observed.tolist() == [False]


def test_tree_limit_is_a_clear_error_not_a_crash():
    code = ("import tibki\ntibki.init('cpu')\na = tibki.BKIMap(tibki.MapConfig())\n"
            "try:\n    tibki.BKIMap(tibki.MapConfig(num_class=3))\nexcept RuntimeError as e:\n    print(e)\n")
    env = {**__import__("os").environ, "TIBKI_MAX_TREES": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                         cwd=CHILD_CWD)
    assert "TIBKI_MAX_TREES=1" in out.stdout and "destroy maps" in out.stdout


def test_deferred_clears_run_before_the_tree_serves_another_map():
    # With clears deferred (the tibki command's process), destroying a map only owes its slot a clear
    # (a process that ends next skips it); the clear runs before the arena hands out a slot again, for
    # every slot that owes one, so the memory is reused.
    from tibki.kernels import grid as grids
    from tibki.core.runtime import pointer_snodes_supported

    if not pointer_snodes_supported():
        pytest.skip("slot ranges of a pointer tree")
    grids.defer_clears()
    try:
        owed_clears_are_settled()
    finally:  # the rest of this process clears at once again, nothing owed
        grids.defer_clears(False)
        for arena in grids._arenas:
            grids.settle_clears(arena)


def owed_clears_are_settled():
    from tibki.kernels import extract

    a, b = BKIMap(MapConfig()), BKIMap(MapConfig())
    arena = a._grid.arena
    if b._grid.arena is not arena:  # a took the last free slot of its arena (maps of earlier tests alive)
        a.destroy()
        b.destroy()
        pytest.skip("the two maps landed in two arenas")
    ranges = [(g.index_lo, g.index_hi) for g in (a._grid, b._grid)]
    for m in (a, b):
        m.insert_training([[0.05, 0.05, 0.05]], [1])
    a.destroy()
    b.destroy()

    def blocks(lo_hi):
        return int(extract.count_blocks(arena.levels[-1], arena.leaf, *lo_hi))

    assert [blocks(r) for r in ranges] != [0, 0] and len(arena.owed_clears) == 2
    c = BKIMap(MapConfig())
    try:
        assert c._grid.arena is arena and not arena.owed_clears
        assert [blocks(r) for r in ranges] == [0, 0] and c.num_observed() == 0
    finally:
        c.destroy()
