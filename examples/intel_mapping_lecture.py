"""The four models of the classic mapping lecture on the Intel Research Lab log.

Counting sensor model (CSM) at 0.135 m, and the continuous CSM — Bayesian kernel inference
with the sparse kernel — at grid sizes 0.135, 0.27 and 0.5 m, each with its variance map,
as PNGs in OUTDIR. Needs the log (../shared/data/intel/intel-corrected.log.gz by default).

    python examples/intel_mapping_lecture.py [LOG] [-o OUTDIR] [--threads 2]
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

import tibki
from tibki.io.exports import to_png
from tibki.readers import CarmenLog

DEFAULT_LOG = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "intel" / "intel-corrected.log.gz"

# name, kernel, grid size (m), ℓ (m). Free samples every grid size up to one grid size short of the
# hit (free_margin: the cell of the hit gets no free mass); beams without a return are skipped (the CARMEN
# reader's default, chosen in benchmarks/results/no_return_intel-corrected.md).
MODELS = [("csm_0.135", "counting", 0.135, 0.135), ("bki_0.135", "sparse", 0.135, 0.3),
          ("bki_0.27", "sparse", 0.27, 0.6), ("bki_0.5", "sparse", 0.5, 1.0)]


def model_config(kernel: str, grid: float, ell: float) -> tibki.MapConfig:
    """2-D map parameters of one model."""
    return tibki.MapConfig(dim=2, kernel=kernel, resolution=grid, ell=ell, free_resolution=grid,
                           free_margin=grid, ds_resolution=-1, max_range=20.0, prior_A=0.01, prior_B=0.01,
                           var_thresh=0.05)


def main(args=None) -> int:
    """Fuse the log into each model's map and write one PNG per model; returns an exit code."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", nargs="?", default=str(DEFAULT_LOG))
    parser.add_argument("-o", "--outdir", default="results/intel")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--scans", type=int, default=0, help="use only the first N scans (0: all)")
    opts = parser.parse_args(args)
    if not Path(opts.log).is_file():
        print(f"Intel log not found at {opts.log}; pass its path", file=sys.stderr)
        return 1
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    log = CarmenLog(opts.log)
    scans = [log[i] for i in range(opts.scans or len(log))]
    outdir = Path(opts.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    print(f"{'model':<10} {'scans':>6} {'seconds':>8} {'voxels':>8} {'free':>8} {'occupied':>9} {'unknown':>8}")
    for name, kernel, grid, ell in MODELS:
        bki_map = tibki.BKIMap(model_config(kernel, grid, ell))
        start = time.perf_counter()
        for scan in scans:
            scan.insert_into(bki_map, out_of_extent="drop")
        seconds = time.perf_counter() - start
        states = np.bincount(bki_map.extract().state, minlength=3)
        to_png(bki_map, outdir / f"{name}.png")
        print(f"{name:<10} {len(scans):>6} {seconds:>8.2f} {int(states.sum()):>8} {states[0]:>8} {states[1]:>9} "
              f"{states[2]:>8}")
        bki_map.destroy()
    print(f"pictures written to {outdir}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
