"""Which parameters map best? A reproducible study on simulated worlds with exact truth.

Fuses the same simulated scans with the original BGKOctoMap parameters (preset "original") (resolution 0.1 m,
ℓ 0.2, σ0 1, free samples every 0.5 m along the whole beam) and with one change at a time —
ℓ, σ0, free_resolution, free samples only near the hit (free_span), a free margin before the
hit, beams without a return as free space — plus combinations, on three procedural worlds
(seeds the demo does not use) and two sensors. Every map is a 7-class semantic map, whose
occupancy marginal is the occupancy map; within one world and sensor all maps are scored on
the union of their observed voxels (missing voxels p = 0.5).

    python benchmarks/study_defaults.py [--tiny] [-o benchmarks/results]

writes defaults_study.json and defaults_study.md (mean AUC, mIoU and the rest per configuration).
"""
import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import tibki
from tibki import sim
from tibki.evaluation import experiment

WORLDS = (("yard", 11), ("warehouse", 12), ("forest", 13))
SENSORS = {"32x1024": dict(beams=32, azimuths=1024, range_noise=0.02, dropout=0.02, label_confusion=0.1),
           "16x512-noisy": dict(beams=16, azimuths=512, range_noise=0.05, dropout=0.05, label_confusion=0.2)}

# name → (MapConfig changes from the original parameters, use beams without a return as free space)
CANDIDATES = {
    "original": ({}, False),
    "ell=0.3": ({"ell": 0.3}, False),
    "ell=0.5": ({"ell": 0.5}, False),
    "sf2=0.1": ({"sf2": 0.1}, False),
    "sf2=10": ({"sf2": 10.0}, False),
    "free_res=0.25": ({"free_resolution": 0.25}, False),
    "free_res=1.0": ({"free_resolution": 1.0}, False),
    "free_span=3": ({"free_span": 3.0}, False),
    "free_margin=0.1": ({"free_margin": 0.1}, False),
    "no-return free": ({}, True),
    "ell=0.3 free_res=0.25": ({"ell": 0.3, "free_resolution": 0.25}, False),
    "ell=0.3 free_margin=0.1": ({"ell": 0.3, "free_margin": 0.1}, False),
    "ell=0.3 free_res=0.25 free_margin=0.1": ({"ell": 0.3, "free_resolution": 0.25, "free_margin": 0.1}, False),
    "ell=0.3 free_margin=0.1 no-return free": ({"ell": 0.3, "free_margin": 0.1}, True),
}
METRICS = ("auc", "auc_common", "miou", "occupied_precision", "occupied_recall", "free_precision", "free_recall", "coverage",
           "seconds_fuse")


def run_set(world, lidar, scans: int, candidates: dict) -> dict:
    """Every candidate fused from the same scans of one world and sensor, scored together."""
    poses = sim.loop_trajectory(world, scans)
    with_no_return = sim.simulate(world, dataclasses.replace(lidar, report_no_return=True), poses, seed=world.seed)
    without = [dataclasses.replace(s, free_beams=None) for s in with_no_return]
    runs = []
    for name, (changes, no_return_free) in candidates.items():
        config = tibki.preset("original", max_range=lidar.max_range, num_class=sim.NUM_CLASSES, **changes)
        runs.append(experiment.fuse_bki(with_no_return if no_return_free else without, config, name))
    return experiment.score_runs(runs, world)


def main(args=None) -> dict:
    """Run the study and write its tables."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="smoke-test size: 2 scans, small sensors, 3 candidates")
    parser.add_argument("-o", "--outdir", default=str(Path(__file__).parent / "results"))
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--only", help="comma-separated candidate names (default: all)")
    parser.add_argument("--seed-shift", type=int, default=0, help="add this to every world's seed (fresh worlds)")
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    scans = 2 if opts.tiny else 8
    candidates = dict(list(CANDIDATES.items())[:3]) if opts.tiny else CANDIDATES
    if opts.only:
        unknown = set(opts.only.split(",")) - set(CANDIDATES)
        if unknown:
            parser.error(f"unknown candidates {sorted(unknown)}; known: {list(CANDIDATES)}")
        candidates = {name: CANDIDATES[name] for name in opts.only.split(",")}
    sensors = {k: {**v, "beams": 8, "azimuths": 128} for k, v in SENSORS.items()} if opts.tiny else SENSORS
    worlds = [(name, seed + opts.seed_shift) for name, seed in (WORLDS[:1] if opts.tiny else WORLDS)]
    started = time.perf_counter()
    sets = {}
    for world_name, seed in worlds:
        world = sim.make_world(world_name, seed)
        for sensor_name, sensor in sensors.items():
            key = f"{world_name}:{seed} {sensor_name}"
            sets[key] = run_set(world, sim.Lidar(**sensor), scans, candidates)
            for results in sets[key].values():
                results.pop("roc", None)
                results.pop("class_iou", None)
            print(f"{key}: " + ", ".join(f"{n} {sets[key][n]['auc']:.3f}" for n in candidates), flush=True)
    summary = {name: {m: float(np.mean([s[name][m] for s in sets.values()])) for m in METRICS} for name in candidates}
    report = {"scans_per_set": scans, "worlds": worlds, "sensors": sensors, "candidates": {
        k: {"changes": v[0], "no_return_free": v[1]} for k, v in candidates.items()},
        "sets": sets, "mean": summary, "seconds": time.perf_counter() - started}
    outdir = Path(opts.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    stem = "defaults_study_tiny" if opts.tiny else "defaults_study" + (f"_seeds+{opts.seed_shift}" if opts.seed_shift else "")
    (outdir / f"{stem}.json").write_text(json.dumps(report, indent=1))
    (outdir / f"{stem}.md").write_text(markdown(report))
    print(markdown(report))
    return report


def markdown(report: dict) -> str:
    """The study's tables: the mean over every world and sensor, then AUC / mIoU per set."""
    names = list(report["candidates"])
    lines = [f"# Defaults study ({len(report['sets'])} world × sensor sets, {report['scans_per_set']} scans each, "
             f"{report['seconds']:.0f} s)", "",
             "Mean over all sets; every map scored on the union of the observed voxels of all candidates of its set.", "",
             "| candidate | " + " | ".join(METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    best = max(names, key=lambda n: report["mean"][n]["auc"])
    for name in names:
        cells = [f"{report['mean'][name][m]:.3f}" for m in METRICS]
        lines.append(f"| {'**' + name + '**' if name == best else name} | " + " | ".join(cells) + " |")
    lines += ["", "AUC / mIoU per set:", "", "| candidate | " + " | ".join(report["sets"]) + " |",
              "|---" * (len(report["sets"]) + 1) + "|"]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{s[name]['auc']:.3f} / {s[name]['miou']:.3f}"
                                                 for s in report["sets"].values()) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
