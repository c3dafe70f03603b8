"""Leaf block size of the sparse grid, by measurement: scatter rate and bytes per observed voxel.

Runs the same training points (one simulated 64 × 2048 LiDAR scan, 0.1 m, ℓ 0.2) into maps
whose 3-D leaf blocks are 4³ and 8³ voxels (16³ would exceed the 8 KB node size that keeps
Taichi 1.7.4 stable, see kernels/grid.py).

    python benchmarks/bench_layout.py [--tiny] [--threads 2]
"""
import argparse
import time

import numpy as np

import tibki
from tibki.kernels import grid as grid_module
from tibki.synthetic import synthetic_scan


def main(args=None) -> list:
    """Measure each leaf size, print the table, return the rows."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    import taichi as ti

    origin = np.array([0.0, 0.0, 1.5])
    beams, azimuths = (8, 256) if opts.tiny else (64, 2048)
    points, _ = synthetic_scan(origin=origin, beams=beams, azimuths=azimuths)
    config = tibki.MapConfig(max_range=30.0)
    results = []
    default_leaf = grid_module.MAX_LEAF_BLOCK[3]
    try:
        for leaf in (4, 8):
            grid_module.MAX_LEAF_BLOCK[3] = leaf
            bki_map = tibki.BKIMap(config)
            training = bki_map.training_from_scan(points, origin=origin)
            bki_map.insert_training(training.points, training.labels)  # compile + fill
            ti.sync()
            best = float("inf")
            for _ in range(1 if opts.tiny else 3):
                start = time.perf_counter()
                bki_map.insert_training(training.points, training.labels)
                ti.sync()
                best = min(best, time.perf_counter() - start)
            stats = bki_map.stats()
            results.append({"leaf": leaf, "training_points_per_s": len(training.points) / best,
                            "bytes_per_observed_voxel": stats["bytes_per_observed_voxel"],
                            "observed_voxels": stats["observed_voxels"]})
            bki_map.destroy()
    finally:
        grid_module.MAX_LEAF_BLOCK[3] = default_leaf
    print(f"{'leaf':>5} {'train pts/s':>12} {'bytes/voxel':>12} {'voxels':>10}")
    for r in results:
        print(f"{r['leaf']:>5} {r['training_points_per_s']:>12.3g} {r['bytes_per_observed_voxel']:>12.1f} "
              f"{r['observed_voxels']:>10}")
    return results


if __name__ == "__main__":
    main()
