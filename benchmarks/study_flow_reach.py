"""What cutting the flow kernel at flow_reach costs (issue 25, point 2).

D-BKI's flow kernel is a Matérn-3/2 of length flow_ell (0.5 m): its weight is 0.72 at the default reach
(flow_reach −1 = ℓ = 0.3 m), 0.48 at flow_ell, 0.14 at 2·flow_ell and 0.03 at 3·flow_ell. This study fuses
the dynamic demo's street (tibki.sim.street, full size: 20 scans every 0.2 s, 32 × 1024 beams) for several
seeds with the scene-flow model at several reaches, and scores each map as the dynamic demo does (ghost
voxels and their removal against static BKI, moving-object IoU, the static scene's AUC), with the number
of moving point–voxel pairs the flow sums visit (what the reach costs; exact, not a timing).

    python benchmarks/study_flow_reach.py [--seeds 0 1 2] [--reaches 0.3 0.5 1.0 1.5] [-o benchmarks/results]

writes flow_reach_study.json and flow_reach_study.md.
"""
import argparse
import json
import math
from pathlib import Path

import numpy as np

import tibki
from tibki import sim
from tibki.evaluation import experiment
from tibki.evaluation.dynamic import score_dynamic
from tibki.run.demo_dynamic import BKI, DBKI, DYNAMIC_SIZES, LABEL_CONFUSION, dynamic_demo_configs


def matern32(r: float, ell: float) -> float:
    """The unit Matérn-3/2 weight at distance r."""
    a = math.sqrt(3.0) * r / ell
    return (1.0 + a) * math.exp(-a)


def pairs_within(reach: float, resolution: float) -> int:
    """Voxel centres within `reach` of a point at a cell's centre: the flow sums' cost per moving point."""
    r = int(math.ceil(reach / resolution))
    offsets = np.arange(-r, r + 1) * resolution
    x, y, z = np.meshgrid(offsets, offsets, offsets, indexing="ij")
    return int(np.count_nonzero(x * x + y * y + z * z < reach * reach))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--reaches", type=float, nargs="+", default=[0.3, 0.5, 1.0, 1.5])
    parser.add_argument("-o", "--outdir", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    tibki.init("cpu")
    shape = DYNAMIC_SIZES["full"]
    rows = []
    for seed in args.seeds:
        world = sim.street(seed, scan_period=shape.scan_period)
        lidar = sim.Lidar(beams=shape.beams, azimuths=shape.azimuths, dropout=0.02, label_confusion=LABEL_CONFUSION)
        scans = sim.simulate(world, lidar, world.sensor_poses(shape.scans), seed=seed)
        configs = dynamic_demo_configs(lidar.max_range, world.num_classes, sim.MOVING_CLASSES)
        runs = [experiment.fuse_bki(scans, configs[BKI], BKI)]
        for reach in args.reaches:
            runs.append(experiment.fuse_bki(scans, configs[DBKI].replace(flow_reach=reach), f"reach {reach:g}"))
        results = score_dynamic({run.name: run.scored for run in runs}, world, configs[BKI].resolution,
                                [s.timestamp for s in scans], baseline=BKI, seen_now=scans[-1].points)
        for run in runs[1:]:
            reach = float(run.name.split()[1])
            values = results[run.name]
            rows.append({"seed": seed, "reach_m": reach, "weight_at_reach": round(matern32(reach, configs[DBKI].flow_ell), 3),
                         "pairs_per_moving_point": pairs_within(reach, configs[DBKI].resolution),
                         "ghosts": values["ghosts"], "static_bki_ghosts": results[BKI]["ghosts"],
                         "ghosts_removed": round(values["ghosts_removed"], 4),
                         "moving_iou": round(values["moving_iou"], 4),
                         "static_auc_change": round(values["static_auc"] - results[BKI]["static_auc"], 4)})
            print(rows[-1], flush=True)
    args.outdir.mkdir(parents=True, exist_ok=True)
    (args.outdir / "flow_reach_study.json").write_text(json.dumps(rows, indent=1))
    lines = ["| reach (m) | Matérn weight there | pairs per moving point | ghosts removed (mean) | moving IoU (mean) | "
             "static AUC change (mean) |", "|---|---|---|---|---|---|"]
    for reach in args.reaches:
        picked = [r for r in rows if r["reach_m"] == reach]
        mean = lambda key: float(np.mean([r[key] for r in picked]))  # noqa: E731
        lines.append(f"| {reach:g} | {picked[0]['weight_at_reach']:.3f} | {picked[0]['pairs_per_moving_point']} | "
                     f"{mean('ghosts_removed'):.1%} | {mean('moving_iou'):.3f} | {mean('static_auc_change'):+.4f} |")
    (args.outdir / "flow_reach_study.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
