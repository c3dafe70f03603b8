"""Fuse a short simulated LiDAR drive through a room into an occupancy and a semantic BKI map.

Needs no downloaded data: the room, its boxes and spheres and the LiDAR are analytic
(tibki.sim.synthetic). Prints what each map holds, checks the maps against the known room
geometry, and writes both maps to OUTDIR (default: results/fuse_room).

    python examples/fuse_room.py [-o OUTDIR] [--scans 6] [--threads 2]
"""
import argparse
import time
from pathlib import Path

import numpy as np

import tibki
from tibki.sim.synthetic import NUM_CLASSES, RoomWorld, drive


def fuse(config: tibki.MapConfig, scans, semantic: bool):
    """A map fused from (points, labels, origin) scans, and the seconds it took."""
    bki_map = tibki.BKIMap(config)
    start = time.perf_counter()
    points_in = 0
    for points, labels, origin in scans:
        bki_map.insert_scan(points, origin=origin, labels=labels if semantic else None)
        points_in += len(points)
    return bki_map, time.perf_counter() - start, points_in


def wall_check(bki_map: tibki.BKIMap, world: RoomWorld) -> dict:
    """Occupancy probability on the walls and in the open air of the room, from map queries."""
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-world.half_x * 0.5, world.half_x * 0.5, 500),
                            np.full(500, world.half_y - 0.02), rng.uniform(0.5, 3.0, 500)])
    air = np.column_stack([rng.uniform(-world.half_x * 0.5, world.half_x * 0.5, 500),
                           rng.uniform(-1.0, 1.0, 500), rng.uniform(1.2, 1.8, 500)])
    on_wall, in_air = bki_map.query(wall.astype(np.float32)), bki_map.query(air.astype(np.float32))
    return {"wall p(occ)": float(np.mean(on_wall.prob[on_wall.observed])),
            "air p(occ)": float(np.mean(in_air.prob[in_air.observed]))}


def main(args=None) -> None:
    """Fuse the drive into the three maps, print the table, write the maps."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-o", "--outdir", default="results/fuse_room")
    parser.add_argument("--scans", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    world = RoomWorld()
    scans = drive(world, scans=opts.scans, beams=32, azimuths=1024)
    outdir = Path(opts.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    runs = [("occupancy", tibki.MapConfig(max_range=30.0), False),
            ("semantic", tibki.MapConfig(max_range=30.0, num_class=NUM_CLASSES), True),
            ("counting", tibki.MapConfig(max_range=30.0, kernel="counting"), False)]
    print(f"{'map':<10} {'points':>8} {'seconds':>8} {'voxels':>9} {'free':>8} {'occupied':>9} "
          f"{'unknown':>8} {'wall p':>7} {'air p':>6}")
    for name, config, semantic in runs:
        bki_map, seconds, points_in = fuse(config, scans, semantic)
        table = bki_map.extract()
        states = np.bincount(table.state, minlength=3)
        check = wall_check(bki_map, world)
        print(f"{name:<10} {points_in:>8} {seconds:>8.2f} {len(table):>9} {states[0]:>8} {states[1]:>9} "
              f"{states[2]:>8} {check['wall p(occ)']:>7.2f} {check['air p(occ)']:>6.2f}")
        if semantic:
            occupied = table.state == tibki.OCCUPIED
            classes = np.bincount(table.label[occupied], minlength=NUM_CLASSES)
            print(f"{'':<10} occupied voxels by class (floor, wall, box, sphere): {classes[1:].tolist()}")
        bki_map.save(outdir / f"{name}.npz")
        bki_map.destroy()
    print(f"maps written to {outdir}/")


if __name__ == "__main__":
    main()
