"""Update cost of the temporal models next to the static map, on the same scans in the same run.

Scans: the built-in procedural world seen by a 32 × 1024-beam LiDAR (64 × 2048 without --tiny)
along its loop; boxes and spheres are declared moving and given a scene flow of 0.3 m per scan
(the geometry does not move: this measures cost, not quality — `tibki demo --world dynamic` does
that). Contestants, alternated round by round, each a fresh map fusing every scan:
static (semantic BKI, K = 7), D-BKI (spatiotemporal, moving boxes, spheres and free space),
forgetting (half-life 10 scans) and clamping. Reports min and median seconds per round and the
cost per training point as a ratio to the static map.

    python benchmarks/bench_dynamics.py [--tiny] [--rounds 5] [--threads 2] [--json out.json]
"""
import argparse
import json
import platform
import statistics
import time

import numpy as np

import tibki
from tibki import MapConfig


def simulated_scans(tiny: bool):
    """(scans, moving classes): the demo world's loop, with flow on the moving classes' points."""
    from tibki import sim

    world = sim.make_world("default", 0)
    beams, azimuths, count = (16, 512, 2) if tiny else (64, 2048, 6)
    lidar = sim.Lidar(beams=beams, azimuths=azimuths)
    scans = sim.simulate(world, lidar, sim.loop_trajectory(world, count, fraction=0.25), seed=0)
    moving = [sim.world.BOX, sim.world.SPHERE]
    for scan in scans:
        flow = np.zeros_like(scan.points, dtype=np.float32)
        flow[np.isin(scan.labels, moving), 0] = 0.3
        scan.flow = flow
    return scans, moving


def contestants(moving) -> dict:
    """The maps compared: the static semantic map and the temporal models on the same grid."""
    base = MapConfig(num_class=7, max_range=30.0)
    return {"static": base,
            "dbki": base.replace(spatiotemporal=True, moving_classes=[0] + moving),
            "forgetting": base.replace(forget_half_life=10.0),
            "clamping": base.replace(max_mass=20.0)}


def fuse_round(scans, config) -> tuple:
    """(seconds, training points) of one fresh map fusing every scan."""
    import taichi as ti

    bki_map = tibki.BKIMap(config)
    try:
        ti.sync()
        start = time.perf_counter()
        training = 0
        for scan in scans:
            training += scan.insert_into(bki_map).training_points
        ti.sync()
        return time.perf_counter() - start, training
    finally:
        bki_map.destroy()


def main(argv=None) -> dict:
    """Alternate the contestants, print the table, return (and with --json write) the results."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="a small run (a smoke test)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", help="write the results here")
    opts = parser.parse_args(argv)
    tibki.init("cpu", threads=opts.threads)
    scans, moving = simulated_scans(opts.tiny)
    configs = contestants(moving)
    moving_share = float(np.mean(np.concatenate([np.isin(s.labels, moving) for s in scans])))
    times = {name: [] for name in configs}
    training = {}
    for name, config in configs.items():  # compile every kernel first
        fuse_round(scans[:1], config)
    for _ in range(max(opts.rounds, 1)):
        for name, config in configs.items():
            seconds, training[name] = fuse_round(scans, config)
            times[name].append(seconds)
    base = min(times["static"]) / training["static"]
    rows = []
    for name in configs:
        per_point = min(times[name]) / training[name]
        rows.append({"map": name, "min_s": min(times[name]), "median_s": statistics.median(times[name]),
                     "training_points": training[name], "cost_per_point_vs_static": per_point / base})
    print(f"{len(scans)} scans, {sum(len(s.points) for s in scans):,} points ({100 * moving_share:.1f} % moving), "
          f"{opts.rounds} alternated rounds, {opts.threads} threads")
    print(f"{'map':<12}{'min s':>9}{'median s':>10}{'training pts':>14}{'cost/pt vs static':>19}")
    for row in rows:
        print(f"{row['map']:<12}{row['min_s']:9.3f}{row['median_s']:10.3f}{row['training_points']:14,}"
              f"{row['cost_per_point_vs_static']:19.2f}")
    result = {"machine": platform.processor() or platform.machine(), "threads": opts.threads, "scans": len(scans),
              "points": int(sum(len(s.points) for s in scans)), "moving_share": moving_share, "rounds": opts.rounds,
              "rows": rows}
    if opts.json:
        with open(opts.json, "w") as handle:
            json.dump(result, handle, indent=1)
    return result


if __name__ == "__main__":
    main()
