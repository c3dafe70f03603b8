"""The benchmark suite: tibki next to its baselines, in the same run, against the project's targets.

Each configuration runs in its own process (Taichi is initialised once per process): a
first 2-thread process fills Taichi's offline cache, a warm 2-thread and a 1-thread process
find it filled, and a last one compiles everything with the cache off. Figures: end-to-end
ms per 130k-point LiDAR scan and scans/s, update rate, standard OctoMap insertPointCloud on
the same scans (pyoctomap), the float64 numpy oracle and a numba-parallel scatter on the
same training points, semantic K = 20 at 0.3 m and K = 4 at 0.1 m, bytes per observed
voxel, first-scan time warm and cold, the 2-D Intel log, and scaling over points per call
and over map size (10^5 … 10^8 voxels, with extraction time up to 10^7). CUDA is not run
here. Writes JSON and a PNG next to it.

    python benchmarks/bench_suite.py [--tiny] [--out benchmarks/results]
"""
import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def lattice(voxels: float, resolution: float = 0.1, spacing: float = 0.2) -> np.ndarray:
    """Training points on a lattice filling a box (at most 20 m high) of about `voxels` voxels."""
    volume = voxels * resolution ** 3
    height = min(volume ** (1 / 3), 20.0)
    side = (volume / height) ** 0.5
    across = np.arange(-side / 2, side / 2, spacing, dtype=np.float32)
    up = np.arange(0.0, height, spacing, dtype=np.float32)
    grid = np.stack(np.meshgrid(across, across, up, indexing="ij"), -1).reshape(-1, 3)
    return grid + np.float32(0.013)


def map_size_scaling(tiny: bool, sync) -> list:
    """Insertion rate and bytes per voxel as maps grow, and extraction time up to 10^7 voxels."""
    import tibki

    rows = []
    for voxels in ([1e4, 1e5] if tiny else [1e5, 1e6, 1e7, 1e8]):
        points = lattice(voxels)
        labels = (np.arange(len(points)) % 2).astype(np.int32)
        m = tibki.BKIMap(tibki.MapConfig())
        m.insert_training(points[:100], labels[:100])
        sync()
        t, _ = _timed(lambda: (m.insert_training(points, labels), sync()))
        stats = m.stats()
        row = {"voxels": stats["observed_voxels"], "training_points": len(points),
               "training_points_per_s": len(points) / t, "bytes_per_voxel": stats["bytes_per_observed_voxel"]}
        if stats["observed_voxels"] <= 2e7:
            row["extract_s"], _ = _timed(m.extract)
        rows.append(row)
        m.destroy()
    return rows


def baselines(points, labels, threads: int) -> dict:
    """The float64 numpy oracle and the numba-parallel scatter on the same training points."""
    from bench_insert import numba_scatter_factory  # benchmarks/ is on sys.path (see worker)

    from tibki.core.oracle import oracle_counts

    out = {}
    sample = min(len(points), 20000)
    t, _ = _timed(lambda: oracle_counts(points[:sample], labels[:sample], 0.1, 0.2, 1.0, 2))
    out["numpy_oracle_training_points_per_s"] = sample / t
    run = numba_scatter_factory()
    if run is not None:
        run(points[:1000], labels[:1000], 0.1, 0.2, 1.0, 2, threads)
        t, _ = _timed(lambda: run(points, labels, 0.1, 0.2, 1.0, 2, threads))
        out["numba_training_points_per_s"] = len(points) / t
    return out


def worker(threads: int, tiny: bool, cache: bool = True, extras: bool = False, arch: str = "cpu") -> dict:
    """All in-process figures for one thread count (extras: the numpy and numba baselines)."""
    import taichi as ti

    import tibki
    from tibki.sim.synthetic import synthetic_scan

    tibki.init(arch, threads=threads if arch == "cpu" else 0, offline_cache=cache)
    beams, azimuths, scans_n = (8, 256, 3) if tiny else (64, 2048, 6)
    origins = [np.array([x, 0.3 * np.sin(x), 1.5]) for x in np.linspace(-6, 6, scans_n)]
    scans = [(synthetic_scan(origin=o, beams=beams, azimuths=azimuths, max_range=30.0)[0], o) for o in origins]
    out = {"threads": threads}

    def sync():
        ti.sync()

    # first scan of this process (cache warm on the second run of the process) vs steady state
    occupancy = tibki.BKIMap(tibki.MapConfig(max_range=30.0))
    first, _ = _timed(lambda: (occupancy.insert_scan(*scans[0][:1], origin=scans[0][1]), sync()))
    steady = []
    for points, origin in scans[1:]:
        t, stats = _timed(lambda: occupancy.insert_scan(points, origin=origin))
        sync()
        steady.append(t)
    out["first_scan_s"], out["steady_scan_s"] = first, float(np.median(steady))
    out["lidar_ms_per_scan"] = 1000 * out["steady_scan_s"]
    out["lidar_scans_per_s"] = 1.0 / out["steady_scan_s"]
    out["lidar_raw_points_per_s"] = len(scans[1][0]) / out["steady_scan_s"]
    train = occupancy.training_from_scan(scans[1][0], origin=scans[1][1])
    t, _ = _timed(lambda: (occupancy.insert_training(train.points, train.labels), sync()))
    out["update_training_points_per_s"] = len(train.points) / t
    out["training_points_per_s_end_to_end"] = len(train.points) / out["steady_scan_s"]
    sys.path.insert(0, str(HERE))
    from bench_insert import updates_per_point

    per_point = updates_per_point(train.points, tibki.MapConfig())
    out["voxel_updates_per_s"] = out["update_training_points_per_s"] * per_point
    if extras:
        out.update(baselines(train.points, train.labels, threads))
    stats = occupancy.stats()
    out["occupancy_bytes_per_voxel"] = stats["bytes_per_observed_voxel"]
    occupancy.destroy()

    # semantic maps: update rate and memory
    for name, cfg in (("semantic_k20", tibki.MapConfig(num_class=20, resolution=0.3, ell=0.3, sf2=10.0, max_range=30.0)),
                      ("semantic_k4", tibki.MapConfig(num_class=4, resolution=0.1, ell=0.2, max_range=30.0))):
        m = tibki.BKIMap(cfg)
        labels = np.random.default_rng(0).integers(1, cfg.num_class, len(scans[1][0]))
        train = m.training_from_scan(scans[1][0], origin=scans[1][1], labels=labels)
        m.insert_training(train.points, train.labels)
        sync()
        t, _ = _timed(lambda: (m.insert_training(train.points, train.labels), sync()))
        out[f"{name}_training_points_per_s"] = len(train.points) / t
        out[f"{name}_bytes_per_voxel"] = m.stats()["bytes_per_observed_voxel"]
        m.destroy()

    # scaling over points per call
    base = tibki.BKIMap(tibki.MapConfig(max_range=30.0))
    train = base.training_from_scan(scans[1][0], origin=scans[1][1])
    sizes = [10**3, 10**4] if tiny else [10**4, 10**5, 10**6, 4 * 10**6]
    out["scaling"] = []
    for n in sizes:
        reps = int(np.ceil(n / len(train.points)))
        pts = np.tile(train.points, (reps, 1))[:n]
        lab = np.tile(train.labels, reps)[:n]
        base.insert_training(pts[:1000], lab[:1000])
        sync()
        t, _ = _timed(lambda: (base.insert_training(pts, lab), sync()))
        out["scaling"].append({"points": n, "training_points_per_s": n / t})
    base.destroy()

    # the 12 sim_structured scans with the original parameters
    folder = SHARED / "data" / "sim_structured"
    if folder.is_dir():
        from tibki.readers import PcdFolder

        records = list(PcdFolder(folder))
        m = tibki.BKIMap(tibki.preset("la3dm_sim_structured"))
        records[0].insert_into(m)
        t, _ = _timed(lambda: ([r.insert_into(m) for r in records[1:]], sync()))
        out["sim_structured_ms_per_scan"] = 1000 * t / (len(records) - 1)
        m.destroy()

    # 2-D Intel log, counting and BKI at 0.135 m
    log_path = SHARED / "data" / "intel" / "intel-corrected.log.gz"
    if log_path.is_file():
        from bench_insert import INTEL_CONFIG
        from tibki.readers import CarmenLog

        log = CarmenLog(log_path)
        records = [log[i] for i in range(60 if tiny else len(log))]
        for kernel in ("counting", "sparse"):
            cfg = tibki.MapConfig(**INTEL_CONFIG, kernel=kernel)
            m = tibki.BKIMap(cfg)
            records[0].insert_into(m, out_of_extent="drop")
            t, _ = _timed(lambda: [r.insert_into(m, out_of_extent="drop") for r in records[1:]])
            out[f"intel_{kernel}_ms_per_scan"] = 1000 * t / (len(records) - 1)
            m.destroy()

    # standard OctoMap on the same scans (single-threaded library)
    try:
        import pyoctomap

        tree = pyoctomap.OcTree(0.1)
        tree.insertPointCloud(scans[0][0].astype(np.float64), scans[0][1], 30.0)
        times = [_timed(lambda: tree.insertPointCloud(p.astype(np.float64), o, 30.0))[0] for p, o in scans[1:]]
        out["octomap_ms_per_scan"] = 1000 * float(np.median(times))
    except ImportError:
        pass
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def cuda_present() -> bool:
    """Whether Taichi starts on CUDA here (probed in a subprocess: ti.init falls back to the CPU)."""
    code = "import taichi as ti; ti.init(arch=ti.cuda); print(ti.lang.impl.current_cfg().arch == ti.cuda)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return done.returncode == 0 and done.stdout.strip().endswith("True")


TARGETS = [  # (figure, target, how it is judged)
    ("update_training_points_per_s", 3e6, "≥ 3 M training points/s with 2 threads"),
    ("update_vs_numba", 2.0, "update ≥ 2× a numba-parallel scatter"),
    ("update_vs_numpy_oracle", 30.0, "update ≥ 30× the float64 numpy oracle"),
    ("lidar_scans_per_s", 10.0, "≥ 10 scans/s end to end on 130k-point scans"),
    ("octomap_speedup", 10.0, "≥ 10× OctoMap insertPointCloud end to end"),
    ("semantic_k20_training_points_per_s", 1e6, "semantic K = 20 ≥ 1 M training points/s"),
    ("occupancy_bytes_per_voxel", 24.0, "≤ 24 bytes per observed voxel (occupancy)"),
    ("semantic_k20_bytes_per_voxel", 4 * 20 + 16.0, "≤ 4·K + 16 bytes per observed voxel (K = 20)"),
    ("first_scan_overhead_s", 1.0, "first scan of a warm-cached run within 1 s of a steady-state scan"),
]


def main(args=None) -> dict:
    """Run the workers, print the table of figures against the targets, write JSON and PNG."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--out", default=str(HERE / "results"))
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--no-cache", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--extras", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--map-sizes", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--arch", default="cpu", help=argparse.SUPPRESS)
    opts = parser.parse_args(args)
    if opts.worker and opts.map_sizes:  # alone in its process: a 10^8-voxel map needs the memory
        import taichi as ti

        import tibki

        tibki.init("cpu", threads=opts.worker)
        print(json.dumps({"map_size_scaling": map_size_scaling(opts.tiny, ti.sync)}))
        return {}
    if opts.worker:
        print(json.dumps(worker(opts.worker, opts.tiny, cache=not opts.no_cache, extras=opts.extras,
                                arch=opts.arch)))
        return {}
    runs = {}
    # (name, threads, flags): the first process fills the offline cache, the warm ones find it
    # filled, and the cold one compiles everything with the cache off.
    for name, threads, flags in (("2_fill", 2, []), ("2_warm", 2, ["--extras"]), ("1_warm", 1, []),
                                 ("2_cold", 2, ["--no-cache"]), ("2_map_sizes", 2, ["--map-sizes"])):
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(threads), *flags] + \
            (["--tiny"] if opts.tiny else [])
        done = subprocess.run(cmd, capture_output=True, text=True, check=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        runs[name] = json.loads(done.stdout.strip().splitlines()[-1])
    if cuda_present():
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "1", "--arch", "cuda"] + \
            (["--tiny"] if opts.tiny else [])
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        runs["cuda"] = json.loads(done.stdout.strip().splitlines()[-1])
    two = dict(runs["2_warm"])
    two["map_size_scaling"] = runs["2_map_sizes"]["map_size_scaling"]
    two["first_scan_overhead_s"] = two["first_scan_s"] - two["steady_scan_s"]
    two["cold_first_scan_s"] = runs["2_cold"]["first_scan_s"]
    for baseline in ("numpy_oracle", "numba"):
        if f"{baseline}_training_points_per_s" in two:
            two[f"update_vs_{baseline}"] = two["update_training_points_per_s"] / two[f"{baseline}_training_points_per_s"]
    if "octomap_ms_per_scan" in two:
        two["octomap_speedup"] = two["octomap_ms_per_scan"] / two["lidar_ms_per_scan"]
    two["thread_scaling_update"] = two["update_training_points_per_s"] / runs["1_warm"]["update_training_points_per_s"]
    print(f"{'target':<66} {'measured':>12} {'met':>5}")
    verdicts = []
    for key, target, text in TARGETS:
        if key not in two:
            continue
        value = two[key]
        met = value <= target if "bytes" in key or "overhead" in key else value >= target
        verdicts.append({"figure": key, "target": target, "measured": value, "met": bool(met), "text": text})
        print(f"{text:<66} {value:>12.4g} {'yes' if met else 'NO':>5}")
    for row in two.get("map_size_scaling", []):
        print(f"map of {row['voxels']:.3g} voxels: {row['training_points_per_s'] / 1e6:.2f} M training pts/s, "
              f"{row['bytes_per_voxel']:.1f} B/voxel" + (f", extract {row['extract_s']:.2f} s" if "extract_s" in row else ""))
    if "cuda" in runs:
        print(f"CUDA: update {runs['cuda']['update_training_points_per_s'] / 1e6:.2f} M training pts/s, "
              f"{runs['cuda']['lidar_ms_per_scan']:.0f} ms/scan")
    print(f"voxel updates/s {two['voxel_updates_per_s']:.3g}; end-to-end training pts/s "
          f"{two['training_points_per_s_end_to_end']:.3g}; sim_structured {two.get('sim_structured_ms_per_scan', float('nan')):.1f} "
          f"ms/scan; Intel {two.get('intel_counting_ms_per_scan', float('nan')):.1f} / "
          f"{two.get('intel_sparse_ms_per_scan', float('nan')):.1f} ms/scan (counting / BKI); peak RSS "
          f"{two['peak_rss_mb']:.0f} MB")
    print(f"update rate 2 threads / 1 thread: {two['thread_scaling_update']:.2f}; "
          f"cold first scan {two['cold_first_scan_s']:.2f} s; OctoMap {two.get('octomap_ms_per_scan', float('nan')):.0f} "
          f"ms/scan vs tibki {two['lidar_ms_per_scan']:.0f} ms/scan")
    result = {"machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count()},
              "tiny": opts.tiny, "runs": runs, "summary": two, "targets": verdicts}
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "suite_tiny" if opts.tiny else "suite"
    (out / f"{name}.json").write_text(json.dumps(result, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        for threads in (1, 2):
            rows = runs[f"{threads}_warm"]["scaling"]
            ax.semilogx([r["points"] for r in rows], [r["training_points_per_s"] / 1e6 for r in rows], "o-",
                        label=f"tibki, {threads} thread(s)")
        ax.set_xlabel("training points per call")
        ax.set_ylabel("M training points / s")
        ax.legend()
        ax.grid(True, alpha=0.3)
        rows = two.get("map_size_scaling", [])
        ax2.semilogx([r["voxels"] for r in rows], [r["training_points_per_s"] / 1e6 for r in rows], "o-",
                     label="insertion, M training pts/s")
        ax2.semilogx([r["voxels"] for r in rows], [r["bytes_per_voxel"] for r in rows], "s--", label="bytes / voxel")
        ax2.set_xlabel("observed voxels in the map")
        ax2.legend()
        ax2.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / f"{name}_scaling.png", dpi=100)
        plt.close(fig)
    except ImportError:
        pass
    return result


if __name__ == "__main__":
    main()
