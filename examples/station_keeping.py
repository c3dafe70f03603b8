"""Station keeping: the same area scanned 1, 15, 30 and 60 times from one pose.

A map that adds evidence correctly should settle: the number of occupied voxels and the AUC
against the world's exact truth stay put as the same view is observed again and again, with
fresh range noise and dropouts each time. (Gaussian-process maps are known to drift here.)
tibki is compared with its counting sensor model and, when pyoctomap is installed, OctoMap,
all scored on one voxel set: the union of every snapshot's observed voxels.

    python examples/station_keeping.py [--counts 1,15,30,60] [--beams 32 --azimuths 1024]
"""
import argparse

import tibki
from tibki import sim
from tibki.evaluation import compare_maps, scored_bki, world_truth
from tibki.evaluation.baselines import scored_octomap
from tibki.evaluation.experiment import octomap_available


def snapshots(scans, counts, config):
    """Scored tibki map after the first n scans, for each n in counts (one map, fused incrementally)."""
    from tibki.run.loop import warm_up

    warm_up(config)
    out, bki_map = {}, tibki.BKIMap(config)
    try:
        for i, scan in enumerate(scans, 1):
            scan.insert_into(bki_map)
            if i in counts:
                out[i] = scored_bki(bki_map)
    finally:
        bki_map.destroy()
    return out


def octomap_snapshots(scans, counts, resolution, max_range):
    """Scored OctoMap after the first n scans, for each n in counts."""
    import numpy as np
    import pyoctomap

    tree, out = pyoctomap.OcTree(resolution), {}
    for i, scan in enumerate(scans, 1):
        tree.insertPointCloud(np.asarray(scan.points, np.float64), np.asarray(scan.origin, np.float64), max_range)
        if i in counts:
            out[i] = scored_octomap(tree)
    return out


def main(args=None) -> dict:
    """Run the experiment, print the table, return {method: {n: (occupied voxels, AUC)}}."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--counts", default="1,15,30,60")
    parser.add_argument("--beams", type=int, default=32)
    parser.add_argument("--azimuths", type=int, default=1024)
    parser.add_argument("--threads", type=int, default=0)
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    counts = sorted(int(c) for c in opts.counts.split(","))
    world = sim.make_world("yard", seed=0)
    lidar = sim.Lidar(beams=opts.beams, azimuths=opts.azimuths, range_noise=0.03, dropout=0.05)
    scans = sim.simulate(world, lidar, sim.station_poses(world, counts[-1]), seed=1)
    config = tibki.MapConfig(max_range=lidar.max_range)
    methods = {"tibki": snapshots(scans, counts, config),
               "counting": snapshots(scans, counts, config.replace(kernel="counting"))}
    if octomap_available():
        methods["octomap"] = octomap_snapshots(scans, counts, config.resolution, lidar.max_range)
    maps = {f"{method} {n}": scored for method, shots in methods.items() for n, scored in shots.items()}
    results = compare_maps(maps, lambda keys: world_truth(world, keys, config.resolution))
    table = {method: {n: (results[f"{method} {n}"]["occupied_voxels"], results[f"{method} {n}"]["auc"])
                      for n in counts} for method in methods}
    print(f"station keeping: {lidar.beams}×{lidar.azimuths} beams from one pose; "
          f"{results['voxels']['scored']:,} scored voxels (union of all snapshots)")
    print(f"{'scans':>6} " + "".join(f"{m + ' occupied':>18}{m + ' AUC':>14}" for m in methods))
    for n in counts:
        print(f"{n:>6} " + "".join(f"{table[m][n][0]:>18,}{table[m][n][1]:>14.4f}" for m in methods))
    return table


if __name__ == "__main__":
    main()
