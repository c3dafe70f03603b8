"""The scene-flow model on a family of moving worlds (issue 25, point 1): defaults chosen on some, reported on others.

Worlds: tibki.sim.scenes (street, crossing, parking × a moving and a standing sensor × 32 × 1024 and
16 × 512 beams to 20 m; 20 scans every 0.2 s, 5 % label confusion, 2 % dropout, exact scene flow per point).
The tuning seeds pick a candidate (the one with the most static-BKI ghosts removed on its worst tuning
world among those within 0.005 of static AUC on every tuning world); the held-out seeds report it beside
the defaults. Every map is scored as the dynamic demo scores (tibki.evaluation.dynamic, at the last scan
time): static BKI's ghost voxels removed, moving-object IoU (on what the last scan sees), static AUC
change; and the share removed of static BKI's ghosts farther than ℓ from every surface at that time (the
others lie where the kernel spreads the mass of the road or of a mover now: occupied in any map of ℓ,
moving world or not). For the ghosts a map keeps, `ghost_causes` says where they are: who left them (car or
pedestrian, its speed then), how many scans before the end, and whether any later scan's beam crossed
the voxel (a ray from that scan's origin reached the voxel's centre unblocked, within range and the
LiDAR's field of view).

    python benchmarks/study_dynamic.py [--tune-seeds 0] [--held-out-seeds 1 2] [--candidates default,...]
           [--only street] [--tag dynamic_study] [-o benchmarks/results] [--flow estimate]

With `--flow estimate` the held-out worlds are also fused by the defaults with the flow tibki.sceneflow
estimates from the scans (map "estimated"), and the flow's end-point error is reported (issue 25, point 3).

writes TAG.json and TAG.md (no timings: the fuse and score times are in the JSON
for orientation only).
"""
import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import tibki
from tibki import sim
from tibki.evaluation import experiment
from tibki.evaluation.dynamic import ghost_voxels, motion_truth, score_dynamic
from tibki.evaluation.compare import on_keys, union_of
from tibki.kernels.keys import pack_keys, unpack_keys
from tibki.run.demo_dynamic import LABEL_CONFUSION
from tibki.sim.scenes import SCENE_SCANS, moving_scene, scene_family

BKI = "bki"
# a candidate is "default" (tibki's D-BKI defaults: spatiotemporal, moving classes 0, car, pedestrian) or
# changes to them, "name=value" joined by "+", with these short names for MapConfig's flow fields
SHORT_NAMES = {"sf2": "flow_sf2", "ell": "flow_ell", "gamma": "flow_gamma", "reach": "flow_reach"}
CANDIDATES = ("default", "sf2=64", "gamma=0.5", "reach=0.5")
AUC_TOLERANCE = 0.005
MAX_RANGE = 20.0  # m: the crossing's open streets at 30 m make a map of 2 M new voxels a scan (minutes a world)


def simulate(spec, scans: int = SCENE_SCANS):
    """(world, lidar, scans) of one SceneSpec."""
    world = moving_scene(spec.layout, spec.seed, spec.sensor, scans=scans)
    lidar = sim.Lidar(beams=spec.beams, azimuths=spec.azimuths, dropout=0.02, label_confusion=LABEL_CONFUSION,
                      max_range=MAX_RANGE)
    scans = sim.simulate(world, lidar, world.sensor_poses(scans), seed=spec.seed)
    return world, lidar, scans


def configs_for(world, lidar, candidates) -> dict:
    """Static BKI and each candidate's D-BKI config."""
    base = tibki.MapConfig(max_range=lidar.max_range, num_class=world.num_classes)
    dbki = base.replace(spatiotemporal=True, moving_classes=[0, *sim.MOVING_CLASSES])
    return {BKI: base, **{name: dbki.replace(**candidate_fields(name)) for name in candidates}}


def candidate_fields(name: str) -> dict:
    """MapConfig fields of a candidate name ("default", or e.g. "sf2=64+reach=0.5")."""
    if name == "default":
        return {}
    fields = {}
    for part in name.split("+"):
        key, value = part.split("=")
        fields[SHORT_NAMES.get(key, key)] = float(value)
    return fields


def ghost_causes(world, lidar, scans, keys, resolution: float, ell: float) -> dict:
    """Where a map's ghost voxels (integer keys (G, 3)) come from: counts by who left the voxel (car or
    pedestrian, fast ≥ 2 m/s or slow), how many scans before the last it was last swept (1, 2–3, ≥ 4),
    whether a later scan's beam crossed it (seen free) or none did (unseen: occluded, out of view), and three
    kinds that overlap the others: within the kernel's ℓ of a moving object now (its blur: the kernel
    spreads the points' mass ℓ around them) or of the static scene (the road's blur), and where the mover
    that left it stood still for a scan or more while it held the voxel (mass gathered while standing)."""
    if len(keys) == 0:
        return {"ghosts": 0}
    centres = (np.asarray(keys) + 0.5) * resolution
    band = math.sqrt(3) / 2 * resolution
    times = [s.timestamp for s in scans]
    last_scan = np.full(len(keys), -1)
    who = np.full(len(keys), -1)
    stood = np.zeros(len(keys), bool)
    for i, t in enumerate(times):
        for m, mover in enumerate(world.movers):
            near = mover.at(t).sdf(centres) <= band
            last_scan[near], who[near] = i, m
            if i + 1 < len(times) and np.linalg.norm(mover.displacement(t, times[i + 1])) < 1e-6:
                stood |= near
    blur_now = np.min([m.at(times[-1]).sdf(centres) for m in world.movers], axis=0) <= ell
    blur_static = world.static.sdf(centres)[0] <= ell
    seen_after = np.zeros(len(keys), bool)
    up, down = math.radians(lidar.fov_up), math.radians(lidar.fov_down)
    for j, scan in enumerate(scans):
        later = last_scan < j
        if not later.any():
            continue
        origin = np.asarray(scan.pose)[:3, 3]
        offset = centres[later] - origin
        distance = np.linalg.norm(offset, axis=1)
        elevation = np.arcsin(offset[:, 2] / np.maximum(distance, 1e-9))
        hit, _ = world.at(times[j]).cast(origin, offset / distance[:, None])
        crossed = (hit >= distance - 0.5 * resolution) & (distance < lidar.max_range) & (elevation <= up) \
            & (elevation >= down)
        seen_after[np.flatnonzero(later)[crossed]] = True
    ago = len(times) - 1 - last_scan
    out = {"ghosts": int(len(keys))}
    for m in np.unique(who):
        mover = world.movers[m]
        t = times[int(np.max(last_scan[who == m]))]
        speed = np.linalg.norm(mover.displacement(t, t + world.scan_period)) / world.scan_period
        kind = "car" if mover.primitive.label == sim.CAR else "pedestrian"
        pick = who == m
        key = f"{kind} {'fast' if speed >= 2.0 else 'slow'}"
        out[key] = out.get(key, 0) + int(pick.sum())
    out["left 1 scan ago"] = int(np.sum(ago == 1))
    out["left 2-3 scans ago"] = int(np.sum((ago >= 2) & (ago <= 3)))
    out["left >=4 scans ago"] = int(np.sum(ago >= 4))
    out["seen free since"] = int(seen_after.sum())
    out["unseen since"] = int((~seen_after).sum())
    out["within ell of a mover now"] = int(blur_now.sum())
    out["within ell of the static scene"] = int((blur_static & ~blur_now).sum())
    out["stood still there"] = int((stood & ~blur_now & ~blur_static).sum())
    out["other"] = int((~stood & ~blur_now & ~blur_static).sum())
    return out


ESTIMATED = "estimated"  # --flow estimate: the defaults with the flow tibki.sceneflow estimates from the scans


def flow_error(scans, estimated) -> dict:
    """End-point error (m) of the estimated flow against the exact flow, on the points of moving classes (the
    only flow the model uses): mean, median and 90th percentile on points that move, mean on those that do
    not (parked cars, mislabelled points of the static scene), and the mean speed of those that move."""
    exact = np.concatenate([s.flow[np.isin(s.labels, sim.MOVING_CLASSES)] for s in scans]).astype(np.float64)
    guess = np.concatenate([e.flow[np.isin(s.labels, sim.MOVING_CLASSES)] for s, e in zip(scans, estimated)])
    error, speed = np.linalg.norm(guess - exact, axis=1), np.linalg.norm(exact, axis=1)
    moves = speed > 0.01
    def stat(f, values):
        return float(f(values)) if len(values) else float("nan")
    return {"points": int(len(error)), "moving": int(moves.sum()), "speed_mean": stat(np.mean, speed[moves]),
            "epe_mean": stat(np.mean, error[moves]), "epe_median": stat(np.median, error[moves]),
            "epe_p90": stat(lambda v: np.percentile(v, 90), error[moves]), "epe_still": stat(np.mean, error[~moves])}


def study_world(spec, candidates, analyse: tuple, scans: int = SCENE_SCANS, estimate: bool = False) -> dict:
    """Fuse and score one world; ghost causes of the maps named in `analyse`; with `estimate`, also the
    defaults with estimated flow (map ESTIMATED) and the flow's end-point error."""
    from tibki.sceneflow import with_estimated_flow

    started = time.perf_counter()
    world, lidar, scans = simulate(spec, scans)
    configs = configs_for(world, lidar, candidates)
    runs = [experiment.fuse_bki(scans, config, name) for name, config in configs.items()]
    error = None
    if estimate:
        began = time.perf_counter()
        estimated = with_estimated_flow(scans, sim.MOVING_CLASSES)
        error = {**flow_error(scans, estimated), "seconds_estimate": time.perf_counter() - began}
        runs.append(experiment.fuse_bki(estimated, configs["default"], ESTIMATED))
        configs[ESTIMATED] = configs["default"]
    resolution = configs[BKI].resolution
    times = [s.timestamp for s in scans]
    results = score_dynamic({run.name: run.scored for run in runs}, world, resolution, times, baseline=BKI,
                            seen_now=scans[-1].points)
    row = {"world": spec.name, "movers": len(world.movers), "points": int(sum(len(s.points) for s in scans)),
           "moving_points": int(sum(np.isin(s.labels, sim.MOVING_CLASSES).sum() for s in scans)),
           "maps": {}}
    if error is not None:
        row["flow_error"] = error
    union = union_of([pack_keys(run.scored.keys) for run in runs])
    motion = motion_truth(world, unpack_keys(union), resolution, times)
    ghosts = {}
    for run in runs:
        _, state, _, _ = on_keys(run.scored, pack_keys(run.scored.keys), union)
        ghosts[run.name] = ghost_voxels(state, motion.truth.state, motion.swept)
    beyond = np.zeros(len(union), bool)  # static BKI's ghosts farther than ℓ from every surface at t
    candidates_at = ghosts[BKI]
    centres = (unpack_keys(union[candidates_at]) + 0.5) * resolution
    if len(centres):
        ell = configs[BKI].ell
        near_mover = np.min([m.at(times[-1]).sdf(centres) for m in world.movers], axis=0) <= ell
        beyond[np.flatnonzero(candidates_at)[~near_mover & (world.static.sdf(centres)[0] > ell)]] = True
    for run in runs:
        r = results[run.name]
        row["maps"][run.name] = {"ghosts": r["ghosts"], "ghosts_removed": r["ghosts_removed"],
                                 "moving_iou": r["moving_iou"], "moving_fn": r["moving_fn"],
                                 "static_auc": r["static_auc"],
                                 "static_auc_change": r["static_auc"] - results[BKI]["static_auc"],
                                 "ghosts_beyond_ell": int((ghosts[run.name] & beyond).sum()),
                                 "removed_beyond_ell": float(1.0 - (ghosts[run.name] & beyond).sum() / beyond.sum())
                                 if beyond.any() else float("nan"),
                                 "seconds_fuse": run.seconds}
        if run.name in analyse or run.name == BKI:
            row["maps"][run.name]["causes"] = ghost_causes(world, lidar, scans, unpack_keys(union[ghosts[run.name]]),
                                                           resolution, configs[BKI].ell)
    row["seconds"] = time.perf_counter() - started
    return row


def pick(rows, candidates) -> str:
    """The candidate whose worst tuning world removes the most ghosts, among those within AUC_TOLERANCE of
    static AUC on every tuning world (the defaults when none is)."""
    def worst(name, key):
        return min(row["maps"][name][key] for row in rows)

    fine = [c for c in candidates if min(-abs(min(0.0, row["maps"][c]["static_auc_change"])) for row in rows)
            >= -AUC_TOLERANCE]
    return max(fine, key=lambda c: (worst(c, "ghosts_removed"), worst(c, "moving_iou"))) if fine else "default"


def table(rows, names) -> str:
    """Markdown: one row per world, removed / moving IoU / AUC change per map."""
    keys = ("ghosts_removed", "removed_beyond_ell", "moving_iou", "static_auc_change")
    formats = ("{:.1%}", "{:.1%}", "{:.3f}", "{:+.4f}")
    head = "| world | static BKI ghosts (beyond ℓ) | " + " | ".join(
        f"{n}: removed, beyond ℓ, moving IoU, ΔAUC" for n in names) + " |"
    lines = [head, "|" + "---|" * (len(names) + 2)]
    for row in rows:
        cells = [", ".join(f.format(row["maps"][n][k]) for k, f in zip(keys, formats)) for n in names]
        lines.append(f"| {row['world']} | {row['maps'][BKI]['ghosts']} ({row['maps'][BKI]['ghosts_beyond_ell']}) | "
                     + " | ".join(cells) + " |")
    for label, agg in (("min", np.nanmin), ("mean", np.nanmean)):
        cells = [", ".join(f.format(agg([r["maps"][n][k] for r in rows])) for k, f in zip(keys, formats)) for n in names]
        lines.append(f"| **{label}** | | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def causes_table(rows, name) -> str:
    """Markdown: where the ghosts of map `name` are, per world."""
    keys = ["ghosts", "car fast", "car slow", "pedestrian fast", "pedestrian slow", "left 1 scan ago",
            "left 2-3 scans ago", "left >=4 scans ago", "seen free since", "unseen since",
            "within ell of a mover now", "within ell of the static scene", "stood still there", "other"]
    lines = ["| world | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
    for row in rows:
        causes = row["maps"][name].get("causes", {})
        lines.append(f"| {row['world']} | " + " | ".join(str(causes.get(k, 0)) for k in keys) + " |")
    return "\n".join(lines)


def error_table(rows) -> str:
    """Markdown: the estimated flow's end-point error per world."""
    keys = ("moving", "speed_mean", "epe_mean", "epe_median", "epe_p90", "epe_still", "seconds_estimate")
    lines = ["| world | points that move | their mean speed (m/scan) | EPE mean | median | 90 % | EPE on still "
             "points | estimate (s) |", "|" + "---|" * (len(keys) + 1)]
    for row in rows:
        e = row["flow_error"]
        lines.append(f"| {row['world']} | {e['moving']} | " + " | ".join(f"{e[k]:.3f}" if k != "seconds_estimate"
                                                                       else f"{e[k]:.1f}" for k in keys[1:]) + " |")
    lines.append("| **mean** | | " + " | ".join(f"{np.nanmean([r['flow_error'][k] for r in rows]):.3f}"
                                               for k in keys[1:]) + " |")
    return "\n".join(lines)


TINY_SCANS = 6  # --tiny: the street with a moving sensor and sparse beams, 6 scans (a smoke test)


def main(argv=None) -> dict:
    """Run the study (see the module's docstring), write TAG.json and TAG.md, return what the JSON holds."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tune-seeds", type=int, nargs="*", default=[0])
    parser.add_argument("--held-out-seeds", type=int, nargs="*", default=[1])
    parser.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated candidate names")
    parser.add_argument("--only", help="only worlds whose name contains this")
    parser.add_argument("-o", "--outdir", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--tag", default="dynamic_study", help="the results' file names: TAG.json, TAG.md")
    parser.add_argument("--tiny", action="store_true", help="one small world to tune on, one to hold out")
    parser.add_argument("--flow", choices=("exact", "estimate"), default="exact",
                        help="estimate: also fuse the held-out worlds with the flow tibki.sceneflow estimates "
                             "(no tuning: the defaults), and report its end-point error")
    args = parser.parse_args(argv)
    scans = TINY_SCANS if args.tiny else SCENE_SCANS
    if args.tiny:
        args.only, args.tag = args.only or "street:", f"{args.tag}_tiny"
    tibki.init("cpu")
    candidates = args.candidates.split(",")
    def specs(seeds):
        chosen = [s for s in scene_family(seeds) if not args.only or args.only in s.name]
        return [s for s in chosen if s.sensor == "moving" and s.beams == 16][:1] if args.tiny else chosen

    tuned = []
    for spec in specs(args.tune_seeds):
        tuned.append(study_world(spec, candidates, analyse=("default",), scans=scans))
        print(json.dumps({k: v for k, v in tuned[-1].items() if k != "maps"}),
              {n: (round(m["ghosts_removed"], 3), round(m["moving_iou"], 3), round(m["static_auc_change"], 4))
               for n, m in tuned[-1]["maps"].items()}, flush=True)
    chosen = pick(tuned, candidates) if tuned else "default"
    shown = ["default"] + ([chosen] if chosen != "default" else [])
    estimate = args.flow == "estimate"
    held = []
    for spec in specs(args.held_out_seeds):
        held.append(study_world(spec, shown, analyse=tuple(shown) + ((ESTIMATED,) if estimate else ()), scans=scans,
                                estimate=estimate))
        print(json.dumps({k: v for k, v in held[-1].items() if k != "maps"}),
              {n: (round(m["ghosts_removed"], 3), round(m["moving_iou"], 3), round(m["static_auc_change"], 4))
               for n, m in held[-1]["maps"].items()}, flush=True)
    args.outdir.mkdir(parents=True, exist_ok=True)
    out = {"candidates": {c: candidate_fields(c) for c in candidates}, "chosen": chosen, "tuning": tuned, "held_out": held}
    (args.outdir / f"{args.tag}.json").write_text(json.dumps(out, indent=1))
    command = f"python benchmarks/study_dynamic.py --tune-seeds {' '.join(map(str, args.tune_seeds))} " \
              f"--held-out-seeds {' '.join(map(str, args.held_out_seeds))} --candidates {args.candidates} " \
              f"--tag {args.tag}" + (" --flow estimate" if estimate else "")
    text = [f"# Dynamic study (`{command}`)\n",
            f"Chosen on the tuning worlds (seeds {args.tune_seeds}): **{chosen}**.\n"]
    if tuned:
        text += ["## Tuning worlds\n", table(tuned, candidates), "\nWhere the defaults' ghosts are:\n",
                 causes_table(tuned, "default")]
    if held:
        maps = shown + ([ESTIMATED] if estimate else [])
        text += [f"\n## Held-out worlds (seeds {args.held_out_seeds})\n", table(held, maps),
                 "\nWhere the ghosts are:\n", causes_table(held, shown[-1])]
        if estimate:
            text += ["\nWith estimated flow, where the ghosts are:\n", causes_table(held, ESTIMATED),
                     "\nThe estimated flow's end-point error (m, points of moving classes):\n", error_table(held)]
    (args.outdir / f"{args.tag}.md").write_text("\n".join(text) + "\n")
    print("\n".join(text))
    return out


if __name__ == "__main__":
    main()
