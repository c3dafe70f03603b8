"""Insertion speed of tibki next to the float64 numpy oracle and a numba-parallel scatter.

Workloads: a simulated 64-beam × 2048-azimuth LiDAR scan of the built-in room (~130,000
points, 30 m, 0.1 m voxels, ℓ 0.2) and, when ../shared/data is present, the 12
sim_structured scans with the original parameters. Every system runs in the same process
on the same training points; the table reports rates and ratios, never absolute targets.

    python benchmarks/bench_insert.py [--tiny] [--threads 2] [--json results.json]
"""
import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import tibki
from tibki.oracle import oracle_counts
from tibki.synthetic import synthetic_scan

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def numba_scatter_factory():
    """A numba-parallel scatter as a Python user would write it: exact kernel, full cube loop,
    one dense grid per thread over the points' bounding box, summed at the end."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(parallel=True, fastmath=True)
    def scatter(points, labels, lo, shape, resolution, ell, sf2, num_class, threads):
        grids = np.zeros((threads, shape[0], shape[1], shape[2], num_class), np.float32)
        reach = int(np.ceil(ell / resolution))
        n = points.shape[0]
        for t in numba.prange(threads):
            for p in range(t, n, threads):
                x, y, z = points[p, 0], points[p, 1], points[p, 2]
                ix = int(np.floor(x / resolution)) - lo[0]
                iy = int(np.floor(y / resolution)) - lo[1]
                iz = int(np.floor(z / resolution)) - lo[2]
                for a in range(-reach, reach + 1):
                    for b in range(-reach, reach + 1):
                        for c in range(-reach, reach + 1):
                            dx = (ix + a + lo[0] + 0.5) * resolution - x
                            dy = (iy + b + lo[1] + 0.5) * resolution - y
                            dz = (iz + c + lo[2] + 0.5) * resolution - z
                            d = np.sqrt(dx * dx + dy * dy + dz * dz)
                            if d < ell:
                                r = d / ell
                                k = sf2 * ((2 + np.cos(2 * np.pi * r)) / 3 * (1 - r) + np.sin(2 * np.pi * r) / (2 * np.pi))
                                grids[t, ix + a, iy + b, iz + c, labels[p]] += max(k, 0.0)
        return grids.sum(axis=0)

    def run(points, labels, resolution, ell, sf2, num_class, threads):
        reach = int(np.ceil(ell / resolution)) + 1
        lo = (np.floor(points.min(axis=0) / resolution) - reach).astype(np.int64)
        shape = (np.floor(points.max(axis=0) / resolution) + reach + 1).astype(np.int64) - lo
        return scatter(points.astype(np.float64), labels.astype(np.int64), lo, shape, resolution, ell, sf2,
                       num_class, threads)

    return run


def timed(fn, repeats: int) -> float:
    """Best wall time of `repeats` calls (seconds)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def bench_workload(name, scans, config, threads, repeats, oracle_points, numba_run):
    """Rates of every system on one workload: scans = [(points, origin)]."""
    import taichi as ti

    bki_map = tibki.BKIMap(config)
    trainings = [bki_map.training_from_scan(p, origin=o) for p, o in scans]  # also compiles the kernels
    points = np.concatenate([t.points for t in trainings])
    labels = np.concatenate([t.labels for t in trainings])
    raw_points = sum(len(p) for p, _ in scans)

    def fuse_all():
        for p, o in scans:
            bki_map.insert_scan(p, origin=o)
        ti.sync()

    def scatter_all():
        for t in trainings:
            bki_map.insert_training(t.points, t.labels)
        ti.sync()

    scatter_all()  # compile
    t_end_to_end = timed(fuse_all, repeats)
    t_scatter = timed(scatter_all, repeats)
    sample = slice(0, min(oracle_points, len(points)))
    start = time.perf_counter()
    oracle_counts(points[sample], labels[sample], config.resolution, config.ell, config.sf2,
                              config.num_class)
    t_oracle = (time.perf_counter() - start) * len(points) / len(points[sample])
    # voxel updates per training point, counted exactly by the oracle on the sample
    per_point = updates_per_point(points[sample], config)
    result = {
        "workload": name, "scans": len(scans), "raw_points": raw_points, "training_points": len(points),
        "voxel_updates_per_point": per_point,
        "tibki_ms_per_scan": 1000 * t_end_to_end / len(scans),
        "tibki_raw_points_per_s": raw_points / t_end_to_end,
        "tibki_training_points_per_s_end_to_end": len(points) / t_end_to_end,
        "tibki_update_training_points_per_s": len(points) / t_scatter,
        "tibki_voxel_updates_per_s": len(points) * per_point / t_scatter,
        "numpy_oracle_training_points_per_s": len(points) / t_oracle,
    }
    result["ratio_update_vs_numpy"] = result["tibki_update_training_points_per_s"] / result[
        "numpy_oracle_training_points_per_s"]
    if numba_run is not None:
        numba_run(points[:1000], labels[:1000], config.resolution, config.ell, config.sf2, config.num_class,
                  threads)  # compile
        t_numba = timed(lambda: numba_run(points, labels, config.resolution, config.ell, config.sf2,
                                          config.num_class, threads), repeats)
        result["numba_training_points_per_s"] = len(points) / t_numba
        result["ratio_update_vs_numba"] = result["tibki_update_training_points_per_s"] / result[
            "numba_training_points_per_s"]
    bki_map.destroy()
    return result


def updates_per_point(points, config) -> float:
    """Mean number of voxel centres within ℓ of a training point (first 2,000 points)."""
    reach = int(np.ceil(config.ell / config.resolution)) + 1
    grid = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * points.shape[1], indexing="ij"), -1)
    grid = grid.reshape(-1, points.shape[1])
    home = np.floor(points[:2000] / config.resolution)
    d = np.linalg.norm((home[:, None, :] + grid[None] + 0.5) * config.resolution - points[:2000, None, :], axis=2)
    return float(np.mean(np.sum(d < config.ell, axis=1)))


def sim_structured_scans():
    """The 12 sim_structured scans as (points, origin), or None without ../shared."""
    from tibki.readers import PcdFolder

    folder = SHARED / "data" / "sim_structured"
    if not folder.is_dir():
        return None
    return [(scan.points, scan.origin) for scan in PcdFolder(folder)]


def main(args=None) -> list:
    """Run every workload, print the table, optionally write JSON; return the rows."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="smoke-test sizes")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="write every figure to this JSON file")
    parser.add_argument("--arch", default="cpu", help="cpu or cuda (the baselines always run on the CPU)")
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init(opts.arch, threads=opts.threads if opts.arch == "cpu" else 0, offline_cache=True)
    beams, azimuths = (8, 256) if opts.tiny else (64, 2048)
    origin = np.array([0.0, 0.0, 1.5])
    points, _ = synthetic_scan(origin=origin, beams=beams, azimuths=azimuths, max_range=30.0)
    workloads = [("lidar_64x2048" if not opts.tiny else "lidar_tiny", [(points, origin)],
                  tibki.MapConfig(resolution=0.1, ell=0.2, max_range=30.0))]
    sim = sim_structured_scans()
    if sim is not None:
        workloads.append(("sim_structured_12", sim[:2] if opts.tiny else sim, tibki.preset("la3dm_sim_structured")))
    numba_run = numba_scatter_factory()
    repeats = 1 if opts.tiny else opts.repeats
    oracle_points = 2000 if opts.tiny else 20000
    results = [bench_workload(name, scans, cfg, opts.threads, repeats, oracle_points, numba_run)
               for name, scans, cfg in workloads]
    columns = [("workload", "{:<18}"), ("training_points", "{:>9}"), ("tibki_ms_per_scan", "{:>9.1f}"),
               ("tibki_update_training_points_per_s", "{:>10.3g}"), ("tibki_voxel_updates_per_s", "{:>10.3g}"),
               ("numpy_oracle_training_points_per_s", "{:>10.3g}"), ("numba_training_points_per_s", "{:>10.3g}"),
               ("ratio_update_vs_numpy", "{:>8.1f}"), ("ratio_update_vs_numba", "{:>8.2f}")]
    headers = ["workload", "train pts", "ms/scan", "upd pts/s", "vox upd/s", "numpy/s", "numba/s", "x numpy",
               "x numba"]
    print(" ".join(f"{h:>10}" if i else f"{h:<18}" for i, h in enumerate(headers)))
    for r in results:
        print(" ".join(fmt.format(r[key]) if key in r else f"{'-':>10}" for key, fmt in columns))
    if opts.json:
        meta = {"machine": platform.platform(), "processor": platform.processor(), "threads": opts.threads,
                "arch": opts.arch,
                "tiny": opts.tiny}
        Path(opts.json).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.json).write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    return results


if __name__ == "__main__":
    main()
