"""What should a CARMEN beam without a return do? Measured on a real log against its hits-only map.

Fuses the log once with no-return beams skipped (the hits-only map) and once per policy
("free": free space up to the no-return range, cut at max_range; "free:R": up to R metres), and
counts, of the voxels OCCUPIED in the hits-only map, how many stay occupied, turn free or turn
unknown under each policy (walls kept), and how many voxels each policy observes that the
hits-only map does not (what the free rays add). Two parameter sets: tibki fuse's defaults at
0.135 m (what `tibki fuse LOG --resolution 0.135 --no-return P` builds), and the lecture
example's BKI map at 0.135 m (examples/intel_mapping_lecture.py, max_range 20 m).

    python benchmarks/study_no_return.py [LOG] [-o benchmarks/results] [--threads 2]

writes no_return_<log>.json / .md, and <log>_no_return_skip_vs_free.png (the maps' states side
by side: free white, occupied black, unknown grey, unobserved blue; hits-only walls lost in red).
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import tibki
from tibki.kernels.states import FREE, OCCUPIED, UNKNOWN
from tibki.readers import CarmenLog

POLICIES = ("free", "free:1", "free:2", "free:3", "free:5", "free:10")


def lecture_example():
    """examples/intel_mapping_lecture.py as a module (its log path and model parameters)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "intel_mapping_lecture.py"
    spec = importlib.util.spec_from_file_location("intel_mapping_lecture", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


LECTURE = lecture_example()
CONFIGS = {
    "fuse defaults, 0.135 m": tibki.MapConfig(dim=2, resolution=0.135),
    "lecture BKI, 0.135 m": LECTURE.model_config("sparse", 0.135, 0.3),
}
PALETTE = {FREE: (255, 255, 255), OCCUPIED: (0, 0, 0), UNKNOWN: (150, 150, 150)}
UNOBSERVED, LOST = (216, 226, 236), (220, 30, 30)


def fuse(log_path, policy: str, config, scans: int = 0) -> dict:
    """Voxel keys and states of the log (its first `scans` records, 0: all) fused with one no-return policy."""
    log = CarmenLog(log_path, no_return=policy)
    bki_map = tibki.BKIMap(config)
    try:
        for index in range(scans or len(log)):
            log[index].insert_into(bki_map, out_of_extent="drop")
        table = bki_map.extract()
        return {"keys": table.keys.astype(np.int64), "state": table.state.astype(np.int8),
                "no_return": log.summary()["no_return"], "policy": policy}
    finally:
        bki_map.destroy()


def compare(reference: dict, other: dict) -> dict:
    """Of the reference's occupied voxels: how many are occupied / free / unknown (or unobserved) in other."""
    index = {tuple(k): s for k, s in zip(other["keys"].tolist(), other["state"].tolist())}
    walls = reference["keys"][reference["state"] == OCCUPIED]
    states = np.array([index.get(tuple(k), UNKNOWN) for k in walls.tolist()])
    known = {tuple(k) for k in reference["keys"].tolist()}
    return {"walls": int(len(walls)), "occupied": int((states == OCCUPIED).sum()), "free": int((states == FREE).sum()),
            "unknown": int((states == UNKNOWN).sum()),
            "voxels": int(len(other["keys"])), "free_voxels": int((other["state"] == FREE).sum()),
            "new_voxels": int(sum(tuple(k) not in known for k in other["keys"].tolist()))}


def state_image(run: dict, reference: dict, lo, hi) -> np.ndarray:
    """(rows, columns, 3) uint8 image of a map's states over keys lo … hi − 1 (north up);
    the reference's occupied voxels that are not occupied here in red."""
    image = np.empty((hi[1] - lo[1], hi[0] - lo[0], 3), np.uint8)
    image[:] = UNOBSERVED
    keys = run["keys"]
    inside = np.all((keys >= lo) & (keys < hi), axis=1)
    for state, colour in PALETTE.items():
        at = inside & (run["state"] == state)
        image[keys[at, 1] - lo[1], keys[at, 0] - lo[0]] = colour
    index = {tuple(k): s for k, s in zip(keys.tolist(), run["state"].tolist())}
    walls = reference["keys"][reference["state"] == OCCUPIED]
    lost = np.array([index.get(tuple(k)) != OCCUPIED for k in walls.tolist()], bool)
    image[walls[lost, 1] - lo[1], walls[lost, 0] - lo[0]] = LOST
    return image[::-1]


def picture(path, runs: list, reference: dict, margin: int = 60, scale: int = 2) -> None:
    """The runs' state images side by side, over the reference map's bounds plus a margin
    (voxels), as a small palette PNG."""
    from PIL import Image, ImageDraw

    lo, hi = reference["keys"].min(axis=0) - margin, reference["keys"].max(axis=0) + 1 + margin
    gap = np.full((hi[1] - lo[1], 6, 3), 60, np.uint8)
    images = [state_image(run, reference, lo, hi) for run in runs]
    row = np.concatenate([part for image in images for part in (image, gap)][:-1], axis=1)
    combined = Image.fromarray(row)
    combined = combined.resize((row.shape[1] * scale, row.shape[0] * scale), Image.NEAREST)
    draw = ImageDraw.Draw(combined)
    for number, run in enumerate(runs):
        draw.text((8 + number * (images[0].shape[1] + gap.shape[1]) * scale, 8), f"--no-return {run['policy']}",
                  fill=(0, 0, 0))
    combined.quantize(colors=8).save(path, optimize=True)


def table(results: dict) -> str:
    """The study as Markdown."""
    lines = []
    for name, rows in results["configs"].items():
        walls = rows["skip"]["walls"]
        lines += [f"### {name}", "", f"{walls} voxels are occupied in the hits-only map (`skip`).", "",
                  "| policy | stay occupied | turn free | turn unknown | voxels | free voxels "
                  "| voxels beyond hits-only |",
                  "|---|---|---|---|---|---|---|"]
        for policy, row in rows.items():
            lines.append(f"| `{policy}` | {row['occupied']} ({100 * row['occupied'] / walls:.1f} %) | {row['free']} | "
                         f"{row['unknown']} | {row['voxels']} | {row['free_voxels']} | {row['new_voxels']} |")
        lines.append("")
    return "\n".join(lines)


def main(args=None) -> int:
    """Run the study on one log; returns an exit code."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", nargs="?", default=str(LECTURE.DEFAULT_LOG))
    parser.add_argument("-o", "--outdir", default="benchmarks/results")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--scans", type=int, default=0, help="use only the first N scans (0: all)")
    parser.add_argument("--pictures", default="skip,free", help="policies to draw side by side (first config)")
    opts = parser.parse_args(args)
    if not Path(opts.log).is_file():
        print(f"log not found at {opts.log}; pass its path", file=sys.stderr)
        return 1
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    outdir = Path(opts.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    stem = Path(opts.log).name.split(".")[0]
    command = " ".join(["python benchmarks/study_no_return.py", *(sys.argv[1:] if args is None else args)])
    results = {"log": Path(opts.log).name, "command": command, "configs": {}}
    started = time.perf_counter()
    for number, (name, config) in enumerate(CONFIGS.items()):
        runs = {policy: fuse(opts.log, policy, config, opts.scans) for policy in ("skip", *POLICIES)}
        results["no_return"] = runs["skip"]["no_return"]
        results["configs"][name] = {policy: compare(runs["skip"], run) for policy, run in runs.items()}
        print(table({"configs": {name: results["configs"][name]}}), flush=True)
        if number == 0:
            drawn = opts.pictures.split(",")
            picture(outdir / f"{stem}_no_return_{'_vs_'.join(p.replace(':', '') for p in drawn)}.png",
                    [runs[p] for p in drawn], runs["skip"])
    results["seconds"] = time.perf_counter() - started
    (outdir / f"no_return_{stem}.json").write_text(json.dumps(results, indent=1))
    (outdir / f"no_return_{stem}.md").write_text(f"# No-return policies on {Path(opts.log).name}\n\n"
                                                 f"`{results['command']}`; no-return value "
                                                 f"{results['no_return']['value']} in "
                                                 f"{results['no_return']['readings']} readings.\n\n" + table(results))
    print(f"wrote {outdir}/no_return_{stem}.md in {results['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
