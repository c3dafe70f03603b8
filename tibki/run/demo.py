"""`tibki demo`: a simulated drive through a procedural world, fused by tibki and its baselines,
scored against the world's exact geometry, with maps, figures and a table written to a folder.

Needs no downloaded data. The semantic LiDAR labels are corrupted at `label_confusion` to act
like a segmentation network's output.
"""
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import MapConfig
from ..evaluation import experiment
from ..evaluation.report import metrics_table
from ..evaluation.truth import world_truth
from ..io.fileio import write_json


@dataclass
class DemoSize:
    """How much the demo simulates."""

    scans: int = 12
    beams: int = 32
    azimuths: int = 1024


DYNAMIC_WORLD = "dynamic"  # the demo's world name for the street with traffic (tibki.run.demo_dynamic)
SLICE_HEIGHT = 1.0  # metres: the horizontal slice of topdown.png and variance.png
SIZES = {"full": DemoSize(), "tiny": DemoSize(scans=3, beams=12, azimuths=240)}


def demo_configs(max_range: float, num_class: int) -> dict:
    """The maps the demo fuses: tibki's defaults for occupancy and semantics, and the counting
    sensor model on the same grid for both (the discrete baseline)."""
    base = MapConfig(max_range=max_range)
    return {"tibki": base, "tibki-semantic": base.replace(num_class=num_class),
            "counting": base.replace(kernel="counting"),
            "counting-semantic": base.replace(kernel="counting", num_class=num_class)}


def run_demo(outdir, size: str = "full", world_name: str = "default", seed: int = 0, octomap: bool = True,
             label_confusion: float = 0.1, echo=print) -> dict:
    """Simulate, fuse, score and write everything into outdir; returns the metrics dict (also metrics.json).
    world_name "dynamic" runs the street with traffic instead (tibki.run.demo_dynamic)."""
    if world_name == DYNAMIC_WORLD:
        from .demo_dynamic import run_dynamic_demo

        return run_dynamic_demo(outdir, size=size, seed=seed, octomap=octomap, echo=echo)
    from .. import sim
    from ..evaluation.plots import roc_figure, slices_figure
    from ..io.exports import to_ply

    started = time.perf_counter()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    shape = SIZES[size]
    world = sim.make_world(world_name, seed)
    lidar = sim.Lidar(beams=shape.beams, azimuths=shape.azimuths, dropout=0.02, label_confusion=label_confusion)
    start = time.perf_counter()
    scans = sim.simulate(world, lidar, sim.loop_trajectory(world, shape.scans), seed=seed)
    seconds_simulate = time.perf_counter() - start
    points = sum(len(s.points) for s in scans)
    echo(f"world '{world.name}' (seed {seed}): {len(world.primitives)} primitives; {len(scans)} scans of "
         f"{shape.beams}×{shape.azimuths} beams, {points:,} points, simulated in {seconds_simulate:.2f} s")
    world.save(outdir / "world.json")

    configs = demo_configs(lidar.max_range, sim.NUM_CLASSES)
    runs = []
    for name, config in configs.items():
        runs.append(experiment.fuse_bki(scans, config, name, keep=name.startswith("tibki")))
        echo(f"  fused {name:<18} {runs[-1].seconds:6.2f} s")
    if octomap and experiment.octomap_available():
        runs.append(experiment.fuse_octomap(scans, configs["tibki"].resolution, lidar.max_range))
        echo(f"  fused {'octomap':<18} {runs[-1].seconds:6.2f} s")
    elif octomap:
        echo("  OctoMap baseline skipped: pyoctomap is not installed (pip install 'tibki[io]')")
    start = time.perf_counter()
    results = experiment.score_runs(runs, world)
    seconds_score = time.perf_counter() - start

    by_name = {run.name: run for run in runs}
    occupancy, semantic = by_name["tibki"].bki_map, by_name["tibki-semantic"].bki_map
    try:
        occupancy.save(outdir / "tibki.npz")
        semantic.save(outdir / "tibki-semantic.npz")
        to_ply(occupancy, outdir / "tibki-occupied.ply", color_by="height")
        to_ply(semantic, outdir / "tibki-semantic-occupied.ply", color_by="class")
    finally:
        occupancy.destroy()
        semantic.destroy()
    world.save_mesh(outdir / "world.ply")
    roc_figure({k: v for k, v in results.items() if k == "voxels" or not k.endswith("semantic")}, outdir / "roc.png")
    resolution = configs["tibki"].resolution
    half = int(np.ceil(world.half_size / resolution))
    lo, hi = (-half, -half), (half, half)
    keys = by_name["tibki"].scored.keys
    in_slice = keys[keys[:, 2] == int(np.floor(SLICE_HEIGHT / resolution))]  # truth only where the figure shows it
    truth = world_truth(world, in_slice, resolution)
    panels = [("truth", in_slice, np.where(truth.scored, truth.state.astype(np.float64), np.nan))]
    panels += [(run.name, run.scored.keys, run.scored.prob) for run in runs if not run.name.endswith("semantic")]
    slices_figure(panels, outdir / "topdown.png", resolution, SLICE_HEIGHT, lo, hi, "occupancy probability", "RdYlGn_r")
    slices_figure([(run.name, run.scored.keys, run.scored.var) for run in runs if run.scored.var is not None
                   and not run.name.endswith("semantic")],
                  outdir / "variance.png", resolution, SLICE_HEIGHT, lo, hi, "variance of p", "magma")

    summary = {"world": {"name": world.name, "seed": seed, "primitives": len(world.primitives)},
               "lidar": vars(lidar), "scans": len(scans), "points": points,
               "seconds": {"simulate": seconds_simulate, "score": seconds_score,
                           "total": time.perf_counter() - started},
               "results": results}
    write_json(outdir / "metrics.json", summary)
    echo(metrics_table(results, points))
    echo(f"wrote {outdir}/: metrics.json, world.json, world.ply, tibki*.npz, *-occupied.ply, roc.png, topdown.png, "
         f"variance.png ({summary['seconds']['total']:.0f} s in all)")
    return summary
