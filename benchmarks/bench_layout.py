"""Grid layouts by measurement: the pointer grid's leaf block size, and the three layouts side by side.

1. Leaf blocks (pointer layout only): the same training points (one simulated 64 × 2048 LiDAR scan,
   0.1 m, ℓ 0.3) into maps whose 3-D leaf blocks are 4³ and 8³ voxels (16³ would exceed the 8 KB
   node size that keeps Taichi 1.7.4 stable, see kernels/grid.py).
2. Layouts, in the same process on the same scan: pointer (pointer SNodes; CPU and CUDA only),
   hashed (a pool of blocks behind a hash table; the default without pointer SNodes) and dense
   (a window of the extent), each in a 64 × 64 × 12.8 m map that the dense window can hold.
   "update" re-inserts the training points into blocks that exist; "new map" is insert_scan
   end to end into an empty map (block allocation included); then extract(). Ratios are to
   the pointer layout of the same run.

    python benchmarks/bench_layout.py [--tiny] [--threads 2] [--arch cpu|vulkan|cuda] [--json out.json]
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

import tibki
from tibki.kernels import grid as grid_module
from tibki.core.runtime import pointer_snodes_supported
from tibki.sim.synthetic import synthetic_scan

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_insert import timed  # noqa: E402  (benchmarks/ is a folder of scripts)

LAYOUT_EXTENT = [64.0, 64.0, 12.8]


def best_of(repeats: int, run) -> float:
    """Fastest of `repeats` timed calls of run(), Taichi synchronised inside each."""
    import taichi as ti

    return timed(lambda: (run(), ti.sync()), repeats)


def leaf_rows(points, origin, repeats: int) -> list:
    """Scatter rate and bytes per observed voxel of the pointer layout with 4³ and 8³ leaf blocks."""
    rows = []
    default_leaf = grid_module.MAX_LEAF_BLOCK[3]
    try:
        for leaf in (4, 8):
            grid_module.MAX_LEAF_BLOCK[3] = leaf
            bki_map = tibki.BKIMap(tibki.MapConfig(max_range=30.0, layout="pointer"))
            training = bki_map.training_from_scan(points, origin=origin)
            bki_map.insert_training(training.points, training.labels)  # compile + fill
            seconds = best_of(repeats, lambda: bki_map.insert_training(training.points, training.labels))
            stats = bki_map.stats()
            rows.append({"leaf": leaf, "training_points_per_s": len(training.points) / seconds,
                         "bytes_per_observed_voxel": stats["bytes_per_observed_voxel"],
                         "observed_voxels": stats["observed_voxels"]})
            bki_map.destroy()
    finally:
        grid_module.MAX_LEAF_BLOCK[3] = default_leaf
    return rows


def layout_rows(points, origin, repeats: int) -> list:
    """Update rate, end-to-end insert into a new map and extract time of each layout the backend has."""
    layouts = (["pointer"] if pointer_snodes_supported() else []) + ["hashed", "dense"]
    rows = []
    for layout in layouts:
        config = tibki.MapConfig(max_range=30.0, layout=layout, extent=LAYOUT_EXTENT)
        warm = tibki.BKIMap(config)  # compiles every kernel of this layout
        warm.insert_scan(points, origin=origin)
        warm.extract()
        training = warm.training_from_scan(points, origin=origin)
        update = best_of(repeats, lambda: warm.insert_training(training.points, training.labels))
        warm.destroy()
        fresh = [tibki.BKIMap(config) for _ in range(repeats)]
        queue = list(fresh)
        new_map = best_of(repeats, lambda: queue.pop().insert_scan(points, origin=origin))
        table = [None]
        extract = best_of(1, lambda: table.__setitem__(0, fresh[0].extract()))
        stats = fresh[0].stats()
        for m in fresh:
            m.destroy()
        rows.append({"layout": layout, "training_points": len(training.points),
                     "update_training_points_per_s": len(training.points) / update,
                     "new_map_ms_per_scan": 1e3 * new_map, "extract_ms": 1e3 * extract,
                     "observed_voxels": len(table[0]), "bytes_per_observed_voxel": stats["bytes_per_observed_voxel"]})
    if layouts[0] == "pointer":
        for row in rows:
            row["update_vs_pointer"] = row["update_training_points_per_s"] / rows[0]["update_training_points_per_s"]
            row["new_map_vs_pointer"] = rows[0]["new_map_ms_per_scan"] / row["new_map_ms_per_scan"]
    return rows


def main(args=None) -> dict:
    """Measure leaf sizes (where pointer SNodes exist) and layouts, print both tables, return the rows."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--arch", default="cpu")
    parser.add_argument("--json", help="write the rows here")
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init(opts.arch, threads=opts.threads if opts.arch == "cpu" else 0)
    import taichi as ti

    origin = np.array([0.0, 0.0, 1.5])
    beams, azimuths = (8, 256) if opts.tiny else (64, 2048)
    points, _ = synthetic_scan(origin=origin, beams=beams, azimuths=azimuths)
    repeats = 1 if opts.tiny else 3
    result = {"arch": ti.lang.impl.current_cfg().arch.name, "points": len(points),
              "leaf": leaf_rows(points, origin, repeats) if pointer_snodes_supported() else [],
              "layouts": layout_rows(points, origin, repeats)}
    if result["leaf"]:
        print(f"{'leaf':>5} {'train pts/s':>12} {'bytes/voxel':>12} {'voxels':>10}")
        for r in result["leaf"]:
            print(f"{r['leaf']:>5} {r['training_points_per_s']:>12.3g} {r['bytes_per_observed_voxel']:>12.1f} "
                  f"{r['observed_voxels']:>10}")
    print(f"\n{result['arch']}: {'layout':>7} {'update pts/s':>13} {'× pointer':>9} {'new map ms':>11} "
          f"{'× pointer':>9} {'extract ms':>11} {'bytes/voxel':>12}")
    for r in result["layouts"]:
        print(f"{'':{len(result['arch']) + 1}} {r['layout']:>7} {r['update_training_points_per_s']:>13.3g} "
              f"{r.get('update_vs_pointer', float('nan')):>9.2f} {r['new_map_ms_per_scan']:>11.1f} "
              f"{r.get('new_map_vs_pointer', float('nan')):>9.2f} {r['extract_ms']:>11.1f} "
              f"{r['bytes_per_observed_voxel']:>12.1f}")
    if opts.json:
        with open(opts.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
