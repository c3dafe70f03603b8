"""tibki's update beside the C++ yardstick of this CPU (../shared/reference/cpu_limit), as ratios.

The yardstick computes the same exact sums as tibki's scatter with the "halo" design (points
counting-sorted by home block, a private buffer per thread, plain adds, AVX2); see its README.
This script builds it, writes its training set with the yardstick's own dump_training.py (one
64 × 2048 scan of bench_insert: res 0.1, ℓ 0.2, 30 m), and then alternates, for 1 and 2 threads:
tibki's `insert_training` of that set into a fresh map (in a child process, Taichi's threads being
fixed at start) and the C++ `halo4` variant. It reports min and median of each and their ratios;
the C++ program also checks its map against tibki's (voxel count, largest difference).

    python benchmarks/bench_cpu_limit.py [--rounds 3] [--runs 5] [--json results.json]

Without ../shared or a C++ compiler it says so and exits 0. Time it on a quiet machine only.
"""
import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
YARDSTICK = SHARED / "reference" / "cpu_limit"

TIBKI_RUNS = r'''
import json, sys, time
import numpy as np
import tibki
data, threads, runs = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
tibki.init("cpu", threads=threads)
points, labels = np.load(f"{data}/points.npy"), np.load(f"{data}/labels.npy")
config = tibki.MapConfig(resolution=0.1, ell=0.2, max_range=30.0)
times, voxels = [], 0
for run in range(runs + 1):  # the first run compiles (or loads) the kernels: not counted
    m = tibki.BKIMap(config)
    start = time.perf_counter()
    m.insert_training(points, labels)
    elapsed = time.perf_counter() - start
    voxels = m.num_observed()
    m.destroy()
    if run:
        times.append(elapsed * 1e3)
print(json.dumps({"times_ms": times, "voxels": voxels, "points": len(points)}))
'''


def build(workdir: Path) -> Path:
    """The yardstick's binary, built in workdir with its own build line."""
    compiler = shutil.which("g++") or shutil.which("c++")
    if compiler is None:
        raise FileNotFoundError("no C++ compiler (g++ or c++) on PATH")
    binary = workdir / "bki_limit"
    subprocess.run([compiler, "-O3", "-march=native", "-fopenmp", "-std=c++17", "-o", str(binary),
                    str(YARDSTICK / "bki_limit.cpp")], check=True)
    return binary


def tibki_times(data: Path, threads: int, runs: int, workdir: Path) -> dict:
    """insert_training times (ms) of the training set in a child process with `threads` Taichi threads."""
    script = workdir / "tibki_runs.py"
    script.write_text(TIBKI_RUNS)
    out = subprocess.run([sys.executable, str(script), str(data), str(threads), str(runs)], cwd=workdir,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def yardstick_times(binary: Path, data: Path, threads: int, runs: int) -> dict:
    """The C++ halo4 variant's times (ms) and its check against tibki's map."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), OMP_WAIT_POLICY="passive")
    out = subprocess.run([str(binary), str(data), str(runs), "halo4"], env=env, capture_output=True, text=True,
                         check=True).stdout
    timing = re.search(r"^time halo4 .*all:((?: [\d.]+)+)", out, re.M)
    check = re.search(r"^check halo4 +(.*)$", out, re.M)
    if timing is None:
        raise RuntimeError(f"unexpected output of {binary.name}:\n{out}")
    return {"times_ms": [float(t) for t in timing.group(1).split()], "check": check.group(1) if check else ""}


def summary(times: list) -> dict:
    """min and median of a list of times."""
    return {"min_ms": round(min(times), 2), "median_ms": round(statistics.median(times), 2)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="alternations of the two contestants")
    parser.add_argument("--runs", type=int, default=5, help="timed runs of each contestant per round")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    if not (YARDSTICK / "bki_limit.cpp").exists():
        print(f"bench_cpu_limit: {YARDSTICK} is absent: nothing to compare with")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        try:
            binary = build(workdir)
        except (FileNotFoundError, subprocess.CalledProcessError) as exc:
            print(f"bench_cpu_limit: cannot build the yardstick ({exc}): nothing to compare with")
            return 0
        data = workdir / "data"
        subprocess.run([sys.executable, str(YARDSTICK / "dump_training.py"), str(data)], cwd=workdir, check=True,
                       capture_output=True, text=True)
        results = {"rounds": args.rounds, "runs": args.runs, "threads": {}}
        for threads in args.threads:
            ours, theirs, check, info = [], [], "", {}
            for _ in range(args.rounds):  # alternated, so that drifts of the machine hit both alike
                info = tibki_times(data, threads, args.runs, workdir)
                ours += info["times_ms"]
                cpp = yardstick_times(binary, data, threads, args.runs)
                theirs += cpp["times_ms"]
                check = cpp["check"]
            row = {"tibki": summary(ours), "cpp_halo4": summary(theirs),
                   "ratio_min": round(min(ours) / min(theirs), 2),
                   "ratio_median": round(statistics.median(ours) / statistics.median(theirs), 2),
                   "voxels": info["voxels"], "points": info["points"], "check": check}
            results["threads"][threads] = row
            print(f"{threads} thread(s): tibki insert_training min/median {row['tibki']['min_ms']}/"
                  f"{row['tibki']['median_ms']} ms, C++ halo4 {row['cpp_halo4']['min_ms']}/"
                  f"{row['cpp_halo4']['median_ms']} ms: {row['ratio_min']}× / {row['ratio_median']}× "
                  f"({row['points']} points, {row['voxels']} voxels; C++ check: {check})")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
