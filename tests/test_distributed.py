"""Fusion on Dask: exact merges, two local workers equal one process, tiled maps, a killed worker."""
import functools
import json
import os
import signal

import numpy as np
import pytest
from typer.testing import CliRunner

import tibki
from tibki.run.cli import app
from tibki.distributed import DatasetSpec, SparseCounts, TiledMap, merge_counts
from tibki.readers import PcdFolder

distributed = pytest.importorskip("distributed")
runner = CliRunner()
SCANS = 6


@pytest.fixture(scope="module")
def scan_folder(tmp_path_factory):
    from tibki import sim

    world = sim.make_world("yard", seed=4)
    scans = sim.simulate(world, sim.Lidar(beams=8, azimuths=180), sim.loop_trajectory(world, SCANS))
    return sim.write_pcd_folder(scans, tmp_path_factory.mktemp("dask") / "scans")


@pytest.fixture(scope="module")
def reference(scan_folder):
    """The map fused in this process, scan by scan."""
    m = tibki.BKIMap(tibki.MapConfig(max_range=30.0))
    for scan in PcdFolder(scan_folder):
        scan.insert_into(m, out_of_extent="drop")
    table = m.extract().sorted()
    yield m, table
    m.destroy()


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import Client, LocalCluster

    local = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(local)
    yield client
    client.close()
    local.close()


def test_merge_counts_is_an_exact_order_free_sum(rng):
    keys = rng.integers(-50, 50, (3000, 3)).astype(np.int32)
    counts = rng.uniform(0, 2, (3000, 4)).astype(np.float32)
    parts = [SparseCounts(keys[i::3], counts[i::3], scans=1) for i in range(3)]
    a, b = merge_counts(*parts), merge_counts(parts[2], merge_counts(parts[1], parts[0]))
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    expected = np.zeros((len(unique), 4))
    np.add.at(expected, inverse.reshape(-1), counts.astype(np.float64))
    for merged in (a, b):
        order = np.lexsort(merged.keys.T[::-1])
        np.testing.assert_array_equal(merged.keys[order], unique)
        np.testing.assert_allclose(merged.counts[order], expected, rtol=1e-6)
        assert merged.scans == 3


def test_two_local_workers_equal_one_process(scan_folder, reference, tmp_path):
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(tmp_path), "--workers", "2",
                                 "--max-range", "30", "--no-progress"])
    assert result.exit_code == 0, result.output
    m = tibki.BKIMap.load(tmp_path / "map.npz")
    try:
        table = m.extract().sorted()
        assert m.scans_inserted == SCANS
    finally:
        m.destroy()
    np.testing.assert_array_equal(table.keys, reference[1].keys)
    np.testing.assert_allclose(table.counts, reference[1].counts, rtol=1e-5, atol=1e-6)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scans_fused"] == SCANS and summary["voxels"] == len(reference[1])
    assert summary["dask"]["chunk_size"] == SCANS // 2  # by default one chunk per worker thread


@pytest.mark.slow  # (~45 s)
def test_tiled_map_info_export_and_query_match_the_whole_map(scan_folder, reference, tmp_path):
    out = tmp_path / "tiled"
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(out), "--workers", "2", "--chunk-size", "3",
                                 "--tile-size", "8", "--max-range", "30", "--no-progress"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["tiles"]) > 4 and sum(t["voxels"] for t in manifest["tiles"]) == len(reference[1])
    info = runner.invoke(app, ["info", str(out / "manifest.json")])
    assert info.exit_code == 0 and f"{len(reference[1])} observed voxels" in info.output
    tiled = TiledMap(out).extract().sorted()
    np.testing.assert_array_equal(tiled.keys, reference[1].keys)
    np.testing.assert_allclose(tiled.counts, reference[1].counts, rtol=1e-5, atol=1e-6)
    # export and query through the CLI, against the whole map
    assert runner.invoke(app, ["export", str(out), "--to", "csv", "-o", str(tmp_path / "t.csv")]).exit_code == 0
    whole, table = reference
    from tibki.io.exports import to_csv

    to_csv(whole, tmp_path / "w.csv")
    tiled_rows = np.genfromtxt(tmp_path / "t.csv", delimiter=",", skip_header=1, usecols=(0, 1, 2, 3, 4))
    whole_rows = np.genfromtxt(tmp_path / "w.csv", delimiter=",", skip_header=1, usecols=(0, 1, 2, 3, 4))
    np.testing.assert_allclose(tiled_rows, whole_rows, rtol=1e-4, atol=1e-6)
    points = np.vstack([table.centers[::53], [[500.0, 500.0, 3.0]]])
    np.savetxt(tmp_path / "q.txt", points)
    result = runner.invoke(app, ["query", str(out), "--points", str(tmp_path / "q.txt"), "-o", str(tmp_path / "q.csv")])
    assert result.exit_code == 0, result.output
    answers = np.genfromtxt(tmp_path / "q.csv", delimiter=",", skip_header=1, usecols=(3, 4, 7))
    expected = whole.query(points.astype(np.float32))
    np.testing.assert_allclose(answers[:, 0], expected.prob, atol=1e-5)
    np.testing.assert_array_equal(answers[:, 2], expected.observed.astype(int))
    assert answers[-1, 2] == 0  # a point in no tile is unobserved
    (out / manifest["tiles"][0]["file"]).unlink()
    result = runner.invoke(app, ["info", str(out)])
    assert result.exit_code == 2 and manifest["tiles"][0]["file"] in result.output and "lacks tile files" in result.output


def test_a_killed_worker_is_recomputed_and_nothing_counts_twice(scan_folder, reference, cluster):
    from dask.distributed import wait

    from tibki.distributed import tasks
    from tibki.distributed.run import chunks_of, tree_reduce

    config = tibki.MapConfig(max_range=30.0)
    spec = DatasetSpec(str(scan_folder))
    chunks = [cluster.submit(tasks.fuse_chunk, spec, chunk, config, "raise", "cpu", 1, retries=3, pure=False)
              for chunk in chunks_of(range(SCANS), 1)]
    done, _ = wait(chunks, return_when="FIRST_COMPLETED")
    holder = next(iter(cluster.who_has(list(done)).values()))[0]
    pids = cluster.run(os.getpid)
    os.kill(pids[holder], signal.SIGKILL)  # its finished partial maps are lost with it
    merge = functools.partial(tasks.merge_partials, config, threads=1)
    total = tree_reduce(cluster, chunks, merge, fan_in=2).result(timeout=240)
    counts, report = total
    assert counts.scans == SCANS and report.scans_fused == SCANS
    order = np.lexsort(counts.keys.T[::-1])
    np.testing.assert_array_equal(counts.keys[order], reference[1].keys)
    np.testing.assert_allclose(counts.counts[order], reference[1].counts, rtol=1e-5, atol=1e-6)


def test_dask_options_are_checked(scan_folder, tmp_path):
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(tmp_path), "--workers", "2", "--resume"])
    assert result.exit_code == 2 and "single-process" in result.output
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(tmp_path), "--workers", "2", "--tile-size", "0.3",
                                 "--no-progress"])
    assert result.exit_code == 2 and "--tile-size must exceed 2·ell" in result.output
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(tmp_path), "--workers", "2", "--chunk-size", "-1"])
    assert result.exit_code == 2 and "--chunk-size" in result.output


def test_default_chunks_are_one_per_worker_thread():
    from tibki.distributed.fusion_run import chunk_size_for
    from tibki.distributed.run import chunks_of

    assert chunk_size_for(24, 2) == 12 and chunk_size_for(25, 2) == 13 and chunk_size_for(910, 4) == 228
    assert chunk_size_for(3, 8) == 1 and chunk_size_for(0, 2) == 1 and chunk_size_for(5, 0) == 5
    for scans, slots in ((24, 2), (25, 2), (910, 3), (7, 7), (3, 8)):
        assert len(chunks_of(range(scans), chunk_size_for(scans, slots))) == min(slots, scans)


def test_an_existing_cluster_by_scheduler_address(scan_folder, reference, cluster, tmp_path):
    address = cluster.scheduler.address
    result = runner.invoke(app, ["fuse", str(scan_folder), "-o", str(tmp_path), "--scheduler", address,
                                 "--chunk-size", "4", "--max-range", "30", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert address in result.output
    m = tibki.BKIMap.load(tmp_path / "map.npz")
    try:
        table = m.extract().sorted()
    finally:
        m.destroy()
    np.testing.assert_array_equal(table.keys, reference[1].keys)
    np.testing.assert_allclose(table.counts, reference[1].counts, rtol=1e-5, atol=1e-6)


@pytest.mark.filterwarnings("ignore:Port 8787 is already in use")  # the module's cluster holds the scheduler's port
def test_workers_leave_their_compiled_kernels_in_the_offline_cache(scan_folder, tmp_path, monkeypatch):
    # A Dask worker process ends without finalising Taichi, which is when Taichi writes its offline
    # cache: without ensure_taichi's exit hook every run compiled the worker's kernels again.
    from dask.distributed import Client, LocalCluster

    from tibki.distributed import tasks

    cache = tmp_path / "ticache"
    monkeypatch.setenv("TI_OFFLINE_CACHE_FILE_PATH", str(cache))  # the worker inherits it; this process does not read it again
    local = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(local)
    try:
        counts, report = client.submit(tasks.fuse_chunk, DatasetSpec(str(scan_folder)), [0],
                                       tibki.MapConfig(max_range=30.0), "raise", "cpu", 1, pure=False).result()
        assert report.scans_fused == 1 and len(counts) > 0
    finally:
        client.close()
        local.close()
    assert [p for p in cache.rglob("*") if p.is_file()], "the worker's kernels did not reach its offline cache"
