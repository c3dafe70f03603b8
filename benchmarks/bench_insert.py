"""Insertion speed of tibki next to the float64 numpy oracle and a numba-parallel scatter.

Workloads: a simulated 64-beam × 2048-azimuth LiDAR scan of the built-in room (~130,000
points, 30 m, 0.1 m voxels, ℓ 0.2), the same scan with 20 classes, and, when ../shared/data
is present, the 12 sim_structured scans with the original parameters and the 910 scans of
the 2-D Intel CARMEN log (0.135 m cells, ℓ 0.3, 20 m, as bench_suite.py). Every system runs in
the same process on the same training points; the table reports rates and ratios, never
absolute targets.

    python benchmarks/bench_insert.py [--tiny] [--threads 2] [--json results.json]
"""
import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import tibki
from tibki.core.oracle import oracle_counts
from tibki.sim.synthetic import synthetic_scan

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def numba_scatter_factory():
    """A numba-parallel scatter as a Python user would write it: exact kernel, full cube loop,
    one dense grid per thread over the points' bounding box, summed at the end."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(parallel=True, fastmath=True)
    def scatter(points, labels, lo, shape, resolution, ell, sf2, num_class, threads, reach_z):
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
                        for c in range(-reach_z, reach_z + 1):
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
        reach_z = int(np.ceil(ell / resolution))
        if points.shape[1] == 2:  # a plane of voxels: z at a voxel centre, no reach along z
            points = np.column_stack([points, np.full(len(points), 0.5 * resolution, points.dtype)])
            reach_z = 0
        reach = int(np.ceil(ell / resolution)) + 1
        lo = (np.floor(points.min(axis=0) / resolution) - reach).astype(np.int64)
        shape = (np.floor(points.max(axis=0) / resolution) + reach + 1).astype(np.int64) - lo
        return scatter(points.astype(np.float64), labels.astype(np.int64), lo, shape, resolution, ell, sf2,
                       num_class, threads, reach_z)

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
    """Rates of every system on one workload: scans = [insert_scan keyword arguments (points, origin
    or pose, labels, free_beams)]; points outside the map's extent are dropped."""
    import taichi as ti

    bki_map = tibki.BKIMap(config)
    trainings = [bki_map.training_from_scan(**s, out_of_extent="drop") for s in scans]  # also compiles the kernels
    points = np.concatenate([t.points for t in trainings])
    labels = np.concatenate([t.labels for t in trainings])
    raw_points = sum(len(s["points"]) for s in scans)

    def fuse_all():
        for s in scans:
            bki_map.insert_scan(**s, out_of_extent="drop")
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


def bench_octomap_drive(scans, config, repeats: int) -> dict:
    """tibki's insert_scan against OctoMap's insertPointCloud (pyoctomap, one thread, the C++ library)
    on the same drive at the same resolution and range, alternated round by round: each round fuses
    every scan into a new map (tibki) or tree (OctoMap). None without pyoctomap."""
    try:
        import pyoctomap
    except ImportError:
        return None
    import taichi as ti

    clouds = [(s.points.astype(np.float64), np.asarray(s.origin, np.float64)) for s in scans]

    def tibki_round():
        bki_map = tibki.BKIMap(config)
        for s in scans:
            bki_map.insert_scan(s.points, origin=s.origin, out_of_extent="drop")
        ti.sync()
        bki_map.destroy()

    def octomap_round():
        tree = pyoctomap.OcTree(config.resolution)
        for points, origin in clouds:
            tree.insertPointCloud(points, origin, config.max_range)

    tibki_round()  # compiles
    times = {"tibki": [], "octomap": []}
    for _ in range(repeats):
        for name, call in (("tibki", tibki_round), ("octomap", octomap_round)):
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    per_scan = {name: [1000 * t / len(scans) for t in ts] for name, ts in times.items()}
    ratios = [o / t for o, t in zip(times["octomap"], times["tibki"])]
    return {"workload": f"drive_{len(scans)}_scans", "scans": len(scans),
            "raw_points": sum(len(s.points) for s in scans),
            "tibki_ms_per_scan": min(per_scan["tibki"]),
            "tibki_ms_per_scan_median": statistics.median(per_scan["tibki"]),
            "octomap_ms_per_scan": min(per_scan["octomap"]),
            "octomap_ms_per_scan_median": statistics.median(per_scan["octomap"]),
            "ratio_vs_octomap_min": min(ratios), "ratio_vs_octomap_median": statistics.median(ratios)}


def drive_scans(tiny: bool):
    """A 12-scan drive round the simulated yard, 32 × 1024 beams to 30 m (the issue's drive)."""
    from tibki import sim

    world = sim.make_world("yard", seed=0)
    beams, azimuths, count = (8, 128, 3) if tiny else (32, 1024, 12)
    return sim.simulate(world, sim.Lidar(beams=beams, azimuths=azimuths, max_range=30.0),
                        sim.loop_trajectory(world, count))


def updates_per_point(points, config) -> float:
    """Mean number of voxel centres within ℓ of a training point (first 2,000 points)."""
    reach = int(np.ceil(config.ell / config.resolution)) + 1
    grid = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * points.shape[1], indexing="ij"), -1)
    grid = grid.reshape(-1, points.shape[1])
    home = np.floor(points[:2000] / config.resolution)
    d = np.linalg.norm((home[:, None, :] + grid[None] + 0.5) * config.resolution - points[:2000, None, :], axis=2)
    return float(np.mean(np.sum(d < config.ell, axis=1)))


def sim_structured_scans():
    """The 12 sim_structured scans as insert_scan arguments, or None without ../shared."""
    from tibki.readers import PcdFolder

    folder = SHARED / "data" / "sim_structured"
    if not folder.is_dir():
        return None
    return [dict(points=scan.points, origin=scan.origin) for scan in PcdFolder(folder)]


INTEL_CONFIG = dict(dim=2, resolution=0.135, ell=0.3, free_resolution=0.135, free_margin=0.135, ds_resolution=-1,
                    max_range=20.0)  # bench_suite.py's Intel figures use it too


def intel_scans(limit: int = None):
    """The Intel CARMEN log's scans (all 910, or the first `limit`) as insert_scan arguments (pose,
    sensor-frame points, no-return beams), or None without ../shared."""
    from tibki.readers import CarmenLog

    path = SHARED / "data" / "intel" / "intel-corrected.log.gz"
    if not path.is_file():
        return None
    log = CarmenLog(path)
    probe = tibki.BKIMap(tibki.MapConfig(**INTEL_CONFIG))  # only to ask each record for its arguments
    try:
        return [log[i].map_arguments(probe) for i in range(min(limit or len(log), len(log)))]
    finally:
        probe.destroy()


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
    points, scan_labels = synthetic_scan(origin=origin, beams=beams, azimuths=azimuths, max_range=30.0)
    lidar = tibki.MapConfig(resolution=0.1, ell=0.2, max_range=30.0)
    tag = "lidar_tiny" if opts.tiny else "lidar_64x2048"
    # 20 classes: the room's surfaces spread over classes 1 … 19 by their label and position
    labels20 = 1 + (scan_labels.astype(np.int64) * 7 + np.floor(points[:, 0]).astype(np.int64)) % 19
    workloads = [(tag, [dict(points=points, origin=origin)], lidar),
                 (tag + "_k20", [dict(points=points, origin=origin, labels=labels20)], lidar.replace(num_class=20))]
    sim = sim_structured_scans()
    if sim is not None:
        workloads.append(("sim_structured_12", sim[:2] if opts.tiny else sim, tibki.preset("la3dm_sim_structured")))
    intel = intel_scans(20 if opts.tiny else None)
    if intel is not None:
        workloads.append(("intel_2d_%d" % len(intel), intel, tibki.MapConfig(**INTEL_CONFIG)))
    numba_run = numba_scatter_factory()
    repeats = 1 if opts.tiny else opts.repeats
    oracle_points = 2000 if opts.tiny else 20000
    results = [bench_workload(name, scans, cfg, opts.threads, repeats, oracle_points, numba_run)
               for name, scans, cfg in workloads]
    drive = bench_octomap_drive(drive_scans(opts.tiny), tibki.MapConfig(resolution=0.1, max_range=30.0),
                                max(repeats, 1))
    columns = [("workload", "{:<18}"), ("training_points", "{:>9}"), ("tibki_ms_per_scan", "{:>9.1f}"),
               ("tibki_update_training_points_per_s", "{:>10.3g}"), ("tibki_voxel_updates_per_s", "{:>10.3g}"),
               ("numpy_oracle_training_points_per_s", "{:>10.3g}"), ("numba_training_points_per_s", "{:>10.3g}"),
               ("ratio_update_vs_numpy", "{:>8.1f}"), ("ratio_update_vs_numba", "{:>8.2f}")]
    headers = ["workload", "train pts", "ms/scan", "upd pts/s", "vox upd/s", "numpy/s", "numba/s", "x numpy",
               "x numba"]
    print(" ".join(f"{h:>10}" if i else f"{h:<18}" for i, h in enumerate(headers)))
    for r in results:
        print(" ".join(fmt.format(r[key]) if key in r else f"{'-':>10}" for key, fmt in columns))
    if drive is not None:
        print(f"{drive['workload']}: tibki {drive['tibki_ms_per_scan']:.1f} / {drive['tibki_ms_per_scan_median']:.1f} ms "
              f"per scan, OctoMap insertPointCloud {drive['octomap_ms_per_scan']:.1f} / "
              f"{drive['octomap_ms_per_scan_median']:.1f} (min / median); tibki {drive['ratio_vs_octomap_min']:.2f}× / "
              f"{drive['ratio_vs_octomap_median']:.2f}× OctoMap")
    if opts.json:
        meta = {"machine": platform.platform(), "processor": platform.processor(), "threads": opts.threads,
                "arch": opts.arch,
                "tiny": opts.tiny}
        Path(opts.json).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.json).write_text(json.dumps({"meta": meta, "results": results, "octomap_drive": drive}, indent=2))
    return results


if __name__ == "__main__":
    main()
