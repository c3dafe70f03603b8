"""Moving objects in real LiDAR decaying from the map with estimated scene flow (issue 25, point 3).

The data: the six consecutive KITTI scans (sequence 00, frames 0–5, HDL-64 at 10 Hz) that
url-kaist/patchwork-plusplus ships in data/ (000000.bin … 000005.bin): put them in DIR/velodyne/. They
come without poses or labels, so:
- poses: tibki's odometry (KISS-ICP, tibki[odometry]);
- labels: 1 (ground) below GROUND_Z in the sensor frame (the LiDAR sits 1.73 m above the road), 2 (object)
  above: a height rule, not a segmentation network; every object may move;
- flow: tibki.sceneflow, objects of class 2 registered between consecutive scans.
Static semantic BKI and D-BKI (the defaults, moving classes 0 and 2) fuse the same scans; the figure shows
both from above (a column occupied where a voxel from COLUMN_LO to COLUMN_HI metres above the first
scan's sensor is) on the road ahead; the JSON counts the clusters the flow moved by more than MOVED_M a
scan (listing those of LISTED points or more) and the columns occupied in one map but not the other.

    python benchmarks/kitti_moving_objects.py DIR [-o benchmarks/results/kitti_moving_objects]
"""
import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import tibki
from tibki.evaluation import experiment
from tibki.evaluation.metrics import OCCUPIED
from tibki.evaluation.plots import occupied_columns, slices_figure
from tibki.kernels.keys import pack_keys, unpack_keys
from tibki.odometry import OdometrySettings
from tibki.run.fusion import plan_run
from tibki.sceneflow import FlowEstimation, object_points, with_estimated_flow

GROUND, OBJECT = 1, 2
GROUND_Z = -1.2  # m, sensor frame: below is ground (0.5 m above the road: its rings move with the sensor)
MIN_RANGE, MAX_RANGE = 3.0, 40.0  # m: the ego car's own returns, and the range fused
COLUMN_LO, COLUMN_HI = -1.2, 0.5  # m above the sensor: the figure's column (cars, people; not the road)
MOVED_M = 0.3  # m per scan: an object the flow moved this far is counted as moving …
LISTED = 20  # … and listed in the JSON from this many points
SHOWN = ((12.0, -6.0), (40.0, 10.0))  # m: the figure's window (x forward): the road ahead, where a car drives off


def labelled_scans(folder: Path, outdir: Path) -> list:
    """The folder's scans with KISS-ICP poses, cut to MIN_RANGE … MAX_RANGE, labelled by the height rule."""
    plan = plan_run(folder, odometry=OdometrySettings("kiss-icp"), outdir=outdir / "odometry")
    scans = []
    for index in plan.indices:
        scan = plan.reader[index]
        points = np.asarray(scan.points)
        distance = np.linalg.norm(points[:, :2], axis=1)
        keep = (distance > MIN_RANGE) & (distance < MAX_RANGE)
        labels = np.where(points[keep, 2] < GROUND_Z, GROUND, OBJECT)
        scans.append(replace(scan, points=points[keep], labels=labels))
    return scans


def moving_objects(scans, estimated) -> list:
    """The clusters of class OBJECT whose mean estimated flow exceeds MOVED_M: scan, points, centre, flow."""
    found = []
    settings = FlowEstimation((OBJECT,))
    for index, (scan, moved) in enumerate(zip(scans, estimated)):
        world = np.asarray(scan.points, np.float64) @ scan.pose[:3, :3].T + scan.pose[:3, 3]
        objects = object_points(world, scan.labels, settings)
        flow = np.asarray(moved.flow, np.float64) @ scan.pose[:3, :3].T
        for cluster, points in objects.clusters(OBJECT):
            where = objects.where[OBJECT][objects.members[OBJECT] == cluster]
            mean = flow[where].mean(axis=0)
            if np.linalg.norm(mean) > MOVED_M:  # (listed in the JSON from LISTED points)
                found.append({"scan": index, "points": int(len(where)), "centre": points.mean(axis=0).round(2).tolist(),
                              "flow": mean.round(3).tolist()})
    return found


def in_window(packed_columns, resolution: float) -> np.ndarray:
    """Which packed (x, y) column keys lie in the figure's window."""
    centres = (unpack_keys(np.array(sorted(packed_columns), np.int64), 2) + 0.5) * resolution
    return np.all((centres >= SHOWN[0]) & (centres < SHOWN[1]), axis=1)


def main(argv=None) -> dict:
    """Fuse, draw and write (see the module's docstring); returns what the JSON holds."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a folder with velodyne/000000.bin … (KITTI layout)")
    parser.add_argument("-o", "--outdir", type=Path, default=Path("benchmarks/results/kitti_moving_objects"))
    parser.add_argument("--resolution", type=float, default=0.2)
    args = parser.parse_args(argv)
    tibki.init("cpu")
    args.outdir.mkdir(parents=True, exist_ok=True)
    scans = labelled_scans(args.folder, args.outdir)
    started = time.perf_counter()
    estimated = with_estimated_flow(scans, (OBJECT,))
    seconds_flow = time.perf_counter() - started
    base = tibki.MapConfig(resolution=args.resolution, ell=2 * args.resolution, num_class=3, max_range=MAX_RANGE)
    runs = [experiment.fuse_bki(scans, base, "static semantic BKI"),
            experiment.fuse_bki(estimated, base.replace(spatiotemporal=True, moving_classes=[0, OBJECT]),
                                "D-BKI, estimated flow")]
    z_lo, z_hi = int(np.floor(COLUMN_LO / args.resolution)), int(np.floor(COLUMN_HI / args.resolution))
    columns = [occupied_columns(run.scored.keys, run.scored.state, z_lo, z_hi) for run in runs]
    panels = [(run.name, keys, value) for run, (keys, value) in zip(runs, columns)]
    lo, hi = (np.floor(np.asarray(SHOWN) / args.resolution).astype(int))
    slices_figure(panels, args.outdir / "topdown.png", args.resolution, (z_lo + 0.5) * args.resolution, lo, hi,
                  "free (0) or occupied (1)", "RdYlGn_r",
                  where=f"in a column from {COLUMN_LO:g} to {COLUMN_HI:g} m above the sensor")
    moved = moving_objects(scans, estimated)
    occupied = [set(pack_keys(keys[value == 1.0][:, :2]).tolist()) for keys, value in columns]
    changed = {"occupied only in static BKI": occupied[0] - occupied[1],
               "occupied only in D-BKI": occupied[1] - occupied[0]}
    counts = {name: {"all": len(keys), "in the figure": int(in_window(keys, args.resolution).sum())}
              for name, keys in changed.items()}
    sizes = np.array([o["points"] for o in moved], np.int64)
    out = {"scans": len(scans), "points": int(sum(len(s.points) for s in scans)),
           "moving_objects": [o for o in moved if o["points"] >= LISTED],
           "moving_clusters_by_size": {"1-2 points": int((sizes <= 2).sum()),
                                       f"3-{LISTED - 1}": int(((sizes >= 3) & (sizes < LISTED)).sum()),
                                       f"{LISTED}+": int((sizes >= LISTED).sum())},
           "occupied_columns": [len(o) for o in occupied], "changed_columns": counts,
           "voxels_occupied": [int((run.scored.state == OCCUPIED).sum()) for run in runs],
           "seconds": {"flow": seconds_flow, **{run.name: run.seconds for run in runs}}}
    (args.outdir / "kitti_moving_objects.json").write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
