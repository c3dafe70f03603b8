"""`tibki demo --world dynamic`: a drive down a street with traffic (tibki.sim.traffic), fused by
static semantic BKI, D-BKI (the scene-flow model), forgetting and OctoMap, scored at the last
scan time against the exact moving world (tibki.evaluation.dynamic): ghost voxels, the moving
objects' IoU at their current place, and the static scene's AUC and IoU. Writes metrics.json,
world.json and topdown.png (the last scan time seen from above, maps beside the truth).
"""
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import MapConfig
from ..io.fileio import write_json

BKI, DBKI, FORGETTING = "bki", "d-bki", "forgetting"
FORGET_HALF_LIFE = 2.0  # scans
# D-BKI runs with tibki's defaults (flow_sf2 chosen on a family of moving worlds: benchmarks/study_dynamic.py).
COLUMN_LO, COLUMN_HI = 0.3, 1.8  # metres: topdown.png shows the voxels between, above the road up to the cars' tops
SHOWN_ACROSS = 13.0     # metres either side of the street's axis in topdown.png (the buildings' backs)
LABEL_CONFUSION = 0.05  # the share of points whose class is wrong (a segmentation network's mistakes)
CONFIG_FIELDS = ("num_class", "spatiotemporal", "moving_classes", "flow_sf2", "flow_ell", "propagate", "forget_half_life")


@dataclass
class DynamicDemoSize:
    """How much the dynamic demo simulates: scans taken every scan_period seconds."""

    scans: int
    beams: int
    azimuths: int
    scan_period: float


DYNAMIC_SIZES = {"full": DynamicDemoSize(scans=20, beams=32, azimuths=1024, scan_period=0.2),
                 "tiny": DynamicDemoSize(scans=6, beams=16, azimuths=360, scan_period=0.5)}


def dynamic_demo_configs(max_range: float, num_class: int, moving_classes) -> dict:
    """The tibki maps the demo fuses: static semantic BKI, D-BKI (moving classes and free space
    depleted by the flow) and forgetting (no flow; every count decays with a half-life in scans)."""
    base = MapConfig(max_range=max_range, num_class=num_class)
    return {BKI: base, DBKI: base.replace(spatiotemporal=True, moving_classes=[0, *moving_classes]),
            FORGETTING: base.replace(forget_half_life=FORGET_HALF_LIFE)}


def run_dynamic_demo(outdir, size: str = "full", seed: int = 0, octomap: bool = True,
                     label_confusion: float = LABEL_CONFUSION, echo=print) -> dict:
    """Simulate the street, fuse, score and write into outdir; returns the summary (also metrics.json)."""
    from .. import sim
    from ..evaluation import experiment
    from ..evaluation.dynamic import score_dynamic
    from ..evaluation.report import dynamic_table

    started = time.perf_counter()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    shape = DYNAMIC_SIZES[size]
    world = sim.street(seed, scan_period=shape.scan_period)
    lidar = sim.Lidar(beams=shape.beams, azimuths=shape.azimuths, dropout=0.02, label_confusion=label_confusion)
    start = time.perf_counter()
    scans = sim.simulate(world, lidar, world.sensor_poses(shape.scans), seed=seed)
    seconds_simulate = time.perf_counter() - start
    points = sum(len(s.points) for s in scans)
    moving = sum(int(np.isin(s.labels, sim.MOVING_CLASSES).sum()) for s in scans)
    echo(f"world 'street' (seed {seed}): {len(world.static.primitives)} static primitives, {len(world.movers)} "
         f"moving; {len(scans)} scans every {shape.scan_period:g} s of {shape.beams}×{shape.azimuths} beams, "
         f"{points:,} points ({moving:,} labelled moving), simulated in {seconds_simulate:.2f} s")
    world.save(outdir / "world.json")

    configs = dynamic_demo_configs(lidar.max_range, world.num_classes, sim.MOVING_CLASSES)
    runs = []
    for name, config in configs.items():
        runs.append(experiment.fuse_bki(scans, config, name))
        echo(f"  fused {name:<12} {runs[-1].seconds:6.2f} s")
    if octomap and experiment.octomap_available():
        runs.append(experiment.fuse_octomap(scans, configs[BKI].resolution, lidar.max_range))
        echo(f"  fused {experiment.OCTOMAP:<12} {runs[-1].seconds:6.2f} s")
    elif octomap:
        echo("  OctoMap baseline skipped: pyoctomap is not installed (pip install 'tibki[io]')")

    start = time.perf_counter()
    resolution = configs[BKI].resolution
    times = [s.timestamp for s in scans]
    results = score_dynamic({run.name: run.scored for run in runs}, world, resolution, times, baseline=BKI,
                            seen_now=scans[-1].points)
    for run in runs:
        results[run.name]["seconds_fuse"] = run.seconds
    seconds_score = time.perf_counter() - start
    _topdown(runs, world, times[-1], resolution, outdir / "topdown.png")

    summary = {"world": {"name": world.name, "seed": seed, "static_primitives": len(world.static.primitives),
                         "movers": len(world.movers), "scan_period": shape.scan_period},
               "lidar": vars(lidar), "scans": len(scans), "points": points, "moving_points": moving,
               "configs": {name: {field: getattr(c, field) for field in CONFIG_FIELDS} for name, c in configs.items()},
               "seconds": {"simulate": seconds_simulate, "score": seconds_score,
                           "total": time.perf_counter() - started},
               "results": results}
    write_json(outdir / "metrics.json", summary)
    echo(dynamic_table(results, BKI))
    echo(f"wrote {outdir}/: metrics.json, world.json, topdown.png ({summary['seconds']['total']:.0f} s in all)")
    return summary


def _topdown(runs, world, t: float, resolution: float, path) -> None:
    """The street from above at time t: per column of voxels between COLUMN_LO and COLUMN_HI metres
    (above the road, up to the cars' and pedestrians' tops), occupied (1) where any voxel of it is
    OCCUPIED, else free (0) where one is FREE; the truth at t beside each map."""
    from ..evaluation.compare import union_of
    from ..evaluation.dynamic import motion_truth
    from ..evaluation.plots import occupied_columns, slices_figure
    from ..kernels.keys import pack_keys, unpack_keys

    z_lo, z_hi = int(np.floor(COLUMN_LO / resolution)), int(np.floor(COLUMN_HI / resolution))
    union = unpack_keys(union_of(pack_keys(run.scored.keys) for run in runs))
    in_band = union[(union[:, 2] >= z_lo) & (union[:, 2] <= z_hi)]  # truth only where the figure shows it
    truth = motion_truth(world, in_band, resolution, [t]).truth
    panels = [(f"truth at t = {t:g} s", *occupied_columns(in_band, truth.state, z_lo, z_hi))]
    panels += [(run.name, *occupied_columns(run.scored.keys, run.scored.state, z_lo, z_hi)) for run in runs]
    half, across = int(np.ceil(world.half_size / resolution)), int(np.ceil(SHOWN_ACROSS / resolution))
    slices_figure(panels, path, resolution, (z_lo + 0.5) * resolution, (-half, -across), (half, across),
                  "free (0) or occupied (1)", "RdYlGn_r", where=f"in a column from {COLUMN_LO:g} to {COLUMN_HI:g} m")
