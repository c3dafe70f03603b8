"""Fusion on Dask against one process, on the same scan sequence, and the cost of the exact merge.

Writes a simulated drive as a PCD folder, then fuses it (a) in this process, (b) on a local
Dask cluster of 1 worker and (c) of 2 workers (processes, 1 thread each), timing each from
submission to the merged counts (cluster start-up and each worker's first compile reported
apart), and times merge_counts on the partial maps of one chunking.

    python benchmarks/bench_dask.py [--tiny] [--scans 24] [--json benchmarks/results/bench_dask.json]
"""
import argparse
import json
import tempfile
import time
from pathlib import Path


import tibki
from tibki import sim
from tibki.distributed import DatasetSpec, fuse_on_dask, merge_counts
from tibki.distributed.counts import SparseCounts


def single_process(folder, config, threads: int) -> float:
    """Seconds to fuse every scan of the folder in this process (kernels compiled beforehand)."""
    from tibki.pipeline import warm_up
    from tibki.readers import PcdFolder

    warm_up(config)
    reader = PcdFolder(folder)
    scans = list(reader)
    m = tibki.BKIMap(config)
    start = time.perf_counter()
    for scan in scans:
        scan.insert_into(m, out_of_extent="drop")
    seconds = time.perf_counter() - start
    m.destroy()
    return seconds


def on_cluster(folder, config, count: int, workers: int, chunk_size: int) -> dict:
    """Start-up, a warm-up pass (compiles on every worker) and the timed run on a local cluster."""
    from dask.distributed import Client, LocalCluster

    start = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    startup = time.perf_counter() - start
    try:
        spec = DatasetSpec(str(folder))
        start = time.perf_counter()
        fuse_on_dask(client, spec, range(min(workers, count)), config, chunk_size=1, threads_per_task=1)
        first = time.perf_counter() - start
        start = time.perf_counter()
        counts, _ = fuse_on_dask(client, spec, range(count), config, chunk_size=chunk_size, threads_per_task=1)
        seconds = time.perf_counter() - start
    finally:
        client.close()
        cluster.close()
    return {"workers": workers, "startup_s": startup, "first_pass_s": first, "seconds": seconds,
            "voxels": len(counts)}


def merge_cost(folder, config, count: int, chunk_size: int) -> dict:
    """Seconds and bytes of merging the partial maps of count/chunk_size chunks in one process:
    on a Taichi grid (what the workers do) and with numpy's sort-based merge_counts."""
    from tibki.readers import PcdFolder

    reader = PcdFolder(folder)
    parts = []
    for first in range(0, count, chunk_size):
        m = tibki.BKIMap(config)
        for i in range(first, min(first + chunk_size, count)):
            reader[i].insert_into(m, out_of_extent="drop")
        parts.append(SparseCounts.of_map(m))
        m.destroy()
    from tibki.distributed.tasks import merge_partials
    from tibki.pipeline import FuseReport

    merge_partials(config, (parts[0], FuseReport()))  # compile
    start = time.perf_counter()
    merged, _ = merge_partials(config, *[(p, FuseReport()) for p in parts])
    seconds_grid = time.perf_counter() - start
    start = time.perf_counter()
    reference = merge_counts(*parts)
    seconds_numpy = time.perf_counter() - start
    assert len(reference) == len(merged)
    return {"parts": len(parts), "seconds": seconds_grid, "seconds_numpy_merge": seconds_numpy,
            "bytes_in": sum(p.nbytes for p in parts), "voxels_out": len(merged),
            "voxels_in": sum(len(p) for p in parts)}


def main(args=None) -> dict:
    """Run all three ways on one sequence; print and return ratios."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--scans", type=int, default=24)
    parser.add_argument("--json", default=None)
    parser.add_argument("--threads", type=int, default=2)
    opts = parser.parse_args(args)
    count = 4 if opts.tiny else opts.scans
    beams, azimuths = (8, 128) if opts.tiny else (32, 1024)
    chunk_size = max(1, count // 8)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    world = sim.make_world("yard", seed=0)
    scans = sim.simulate(world, sim.Lidar(beams=beams, azimuths=azimuths), sim.loop_trajectory(world, count))
    config = tibki.MapConfig(max_range=30.0)
    points = sum(len(s.points) for s in scans)
    with tempfile.TemporaryDirectory() as tmp:
        folder = sim.write_pcd_folder(scans, Path(tmp) / "scans")
        local = single_process(folder, config, opts.threads)
        clusters = [on_cluster(folder, config, count, workers, chunk_size) for workers in (1, 2)]
        merge = merge_cost(folder, config, count, chunk_size)
    result = {"scans": count, "points": points, "chunk_size": chunk_size, "threads_single_process": opts.threads,
              "single_process_s": local, "clusters": clusters, "merge": merge,
              "speedup_2_vs_1_workers": clusters[0]["seconds"] / clusters[1]["seconds"],
              "ratio_2_workers_vs_single_process": local / clusters[1]["seconds"]}
    print(f"{count} scans, {points:,} points; single process ({opts.threads} threads) {local:.2f} s "
          f"= {count / local:.1f} scans/s")
    for c in clusters:
        print(f"{c['workers']} worker(s): {c['seconds']:.2f} s = {count / c['seconds']:.1f} scans/s "
              f"(cluster start {c['startup_s']:.1f} s, first pass with compiles {c['first_pass_s']:.1f} s)")
    print(f"2 vs 1 workers: {result['speedup_2_vs_1_workers']:.2f}×; 2 workers vs one process: "
          f"{result['ratio_2_workers_vs_single_process']:.2f}×")
    print(f"merge of {merge['parts']} partial maps ({merge['voxels_in']:,} rows, {merge['bytes_in'] / 1e6:.1f} MB) "
          f"→ {merge['voxels_out']:,} voxels in {merge['seconds']:.2f} s on a Taichi grid "
          f"({merge['seconds_numpy_merge']:.2f} s with numpy's merge_counts)")
    if opts.json:
        Path(opts.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
