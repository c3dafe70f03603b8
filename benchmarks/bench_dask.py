"""Fusion on Dask against one process, on the same scan sequence, and the cost of the exact merge.

Writes a simulated drive as a PCD folder, then fuses it (a) in this process and (b) on local Dask
clusters of 1 … --max-workers worker processes (1 thread each) in the chunks `tibki fuse` picks
(one per worker), timing each from submission to the merged counts (cluster start-up and each
worker's first compile reported apart); 2 workers also with smaller chunks. Times merge_counts on
the partial maps of one chunking. With ../shared, it also times whole `tibki fuse` processes on the
Intel CARMEN log, one process and --workers 2 alternated (min and median of --rounds).

    python benchmarks/bench_dask.py [--tiny] [--scans 24] [--json benchmarks/results/bench_dask.json]
"""
import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


import tibki
from tibki import sim
from tibki.distributed import DatasetSpec, fuse_on_dask, merge_counts
from tibki.distributed.counts import SparseCounts
from tibki.distributed.fusion_run import chunk_size_for

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def single_process(folder, config, threads: int) -> float:
    """Seconds to fuse every scan of the folder in this process (kernels compiled beforehand)."""
    from tibki.run.loop import warm_up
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
    return {"workers": workers, "chunk_size": chunk_size, "startup_s": startup, "first_pass_s": first,
            "seconds": seconds, "voxels": len(counts)}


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
    from tibki.run.loop import FuseReport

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


def whole_processes(dataset: Path, rounds: int, workers: int = 2) -> dict:
    """`tibki fuse DATASET` in one process and with --workers, alternated round by round: seconds of
    each whole process (Python start, imports, Taichi start, kernels, fusion, save), min and median."""
    times = {"one_process": [], f"workers_{workers}": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for name, extra in (("one_process", []), (f"workers_{workers}", ["--workers", str(workers)])):
                outdir = Path(tmp) / name
                command = [sys.executable, "-m", "tibki", "fuse", str(dataset), "-o", str(outdir), "--no-progress",
                           *extra]
                start = time.perf_counter()
                # (run in tmp, not the repository's root: there `-m tibki` would find the source folder
                # tibki/, which lacks tibki.kernels, before an installed, non-editable tibki)
                subprocess.run(command, check=True, capture_output=True, cwd=tmp)
                times[name].append(time.perf_counter() - start)
                shutil.rmtree(outdir)
    result = {"dataset": dataset.name, "rounds": rounds, "seconds": times}
    for name, values in times.items():
        result[f"{name}_min_s"], result[f"{name}_median_s"] = min(values), statistics.median(values)
    result["ratio_workers_vs_one_min"] = result[f"workers_{workers}_min_s"] / result["one_process_min_s"]
    result["ratio_workers_vs_one_median"] = result[f"workers_{workers}_median_s"] / result["one_process_median_s"]
    return result


def main(args=None) -> dict:
    """Run all the ways on one sequence; print and return ratios."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--scans", type=int, default=24)
    parser.add_argument("--json", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-workers", type=int, default=3, help="clusters of 1 … this many workers")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the whole-process Intel runs (0: none)")
    opts = parser.parse_args(args)
    count = 4 if opts.tiny else opts.scans
    beams, azimuths = (8, 128) if opts.tiny else (32, 1024)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    world = sim.make_world("yard", seed=0)
    scans = sim.simulate(world, sim.Lidar(beams=beams, azimuths=azimuths), sim.loop_trajectory(world, count))
    config = tibki.MapConfig(max_range=30.0)
    points = sum(len(s.points) for s in scans)
    with tempfile.TemporaryDirectory() as tmp:
        folder = sim.write_pcd_folder(scans, Path(tmp) / "scans")
        local = single_process(folder, config, opts.threads)
        clusters = [on_cluster(folder, config, count, workers, chunk_size_for(count, workers))
                    for workers in range(1, max(opts.max_workers, 2) + 1)]
        smaller = sorted({max(chunk_size_for(count, 2) // f, 1) for f in (2, 4)} - {chunk_size_for(count, 2)})
        chunk_sweep = [on_cluster(folder, config, count, 2, size) for size in smaller]
        local_after = single_process(folder, config, opts.threads)
        merge = merge_cost(folder, config, count, max(1, count // 8))
    intel = SHARED / "data" / "intel" / "intel-corrected.log.gz"
    whole = whole_processes(intel, opts.rounds) if intel.is_file() and opts.rounds > 0 and not opts.tiny else None
    two = clusters[1]
    result = {"scans": count, "points": points, "threads_single_process": opts.threads,
              "single_process_s": min(local, local_after), "single_process_runs_s": [local, local_after],
              "clusters": clusters, "chunk_sweep_2_workers": chunk_sweep, "merge": merge,
              "speedup_2_vs_1_workers": clusters[0]["seconds"] / two["seconds"],
              "ratio_2_workers_vs_single_process": min(local, local_after) / two["seconds"],
              "whole_processes": whole}
    print(f"{count} scans, {points:,} points; single process ({opts.threads} threads) {local:.2f} s and "
          f"{local_after:.2f} s = {count / min(local, local_after):.1f} scans/s")
    for c in clusters + chunk_sweep:
        print(f"{c['workers']} worker(s), chunks of {c['chunk_size']}: {c['seconds']:.2f} s = "
              f"{count / c['seconds']:.1f} scans/s (cluster start {c['startup_s']:.1f} s, first pass with "
              f"compiles {c['first_pass_s']:.1f} s)")
    print(f"2 vs 1 workers: {result['speedup_2_vs_1_workers']:.2f}×; one process / 2 workers: "
          f"{result['ratio_2_workers_vs_single_process']:.2f}")
    print(f"merge of {merge['parts']} partial maps ({merge['voxels_in']:,} rows, {merge['bytes_in'] / 1e6:.1f} MB) "
          f"→ {merge['voxels_out']:,} voxels in {merge['seconds']:.2f} s on a Taichi grid "
          f"({merge['seconds_numpy_merge']:.2f} s with numpy's merge_counts)")
    if whole is not None:
        print(f"tibki fuse {whole['dataset']}, whole processes, {whole['rounds']} rounds alternated: one process "
              f"{whole['one_process_min_s']:.2f} / {whole['one_process_median_s']:.2f} s, --workers 2 "
              f"{whole['workers_2_min_s']:.2f} / {whole['workers_2_median_s']:.2f} s (min / median): "
              f"{whole['ratio_workers_vs_one_min']:.2f}× / {whole['ratio_workers_vs_one_median']:.2f}×")
    if opts.json:
        Path(opts.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
