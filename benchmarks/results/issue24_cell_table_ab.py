# Issue 24, 2026-12-18: alternates main before this change (a worktree at /tmp/base with tibki/kernels linked to ../kernels,
# PYTHONPATH=/tmp/base) with the installed code, child process by child process: insert_scan of the 64 × 2048 scan into a
# fresh map, insert_training of the cpu_limit training set (dump_training.py into /tmp/cpu_limit_data), training_from_scan.
#     ROUNDS=3 python benchmarks/results/issue24_cell_table_ab.py THREADS
# alternate base (PYTHONPATH=/tmp/base) and new (installed) in child processes: insert_scan of the 64x2048 scan, and insert_training
import json, subprocess, sys, os, statistics
CHILD = r'''
import sys, time, json, numpy as np, taichi as ti, tibki
from tibki.sim.synthetic import synthetic_scan
threads = int(sys.argv[1])
tibki.init("cpu", threads=threads)
origin = np.array([0.0, 0.0, 1.5])
points, labels = synthetic_scan(origin=origin, beams=64, azimuths=2048, max_range=30.0)
cfg = tibki.MapConfig(resolution=0.1, ell=0.2, max_range=30.0)
d = "/tmp/cpu_limit_data"; p, l = np.load(f"{d}/points.npy"), np.load(f"{d}/labels.npy")
scan, train, build = [], [], []
for run in range(6):
    m = tibki.BKIMap(cfg)
    t0 = time.perf_counter(); m.insert_scan(points, origin=origin, out_of_extent="drop"); ti.sync(); t1 = time.perf_counter()
    m.destroy(); m = tibki.BKIMap(cfg)
    t2 = time.perf_counter(); m.insert_training(p, l); ti.sync(); t3 = time.perf_counter()
    t4 = time.perf_counter(); m.training_from_scan(points=points, origin=origin, out_of_extent="drop"); t5 = time.perf_counter()
    m.destroy()
    if run: scan.append((t1-t0)*1e3); train.append((t3-t2)*1e3); build.append((t5-t4)*1e3)
print(json.dumps({"scan": scan, "train": train, "build": build}))
'''
open("/tmp/prof/e2e_child.py", "w").write(CHILD)
threads = sys.argv[1]
res = {"base": {"scan": [], "train": [], "build": []}, "new": {"scan": [], "train": [], "build": []}}
for rnd in range(int(os.environ.get("ROUNDS", 3))):
    for name in ("base", "new"):
        env = dict(os.environ)
        if name == "base": env["PYTHONPATH"] = "/tmp/base"
        out = subprocess.run([sys.executable, "/tmp/prof/e2e_child.py", threads], env=env, cwd="/tmp", capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        for k in r: res[name][k] += r[k]
for k in ("scan", "train", "build"):
    b, n = res["base"][k], res["new"][k]
    print(f"{threads} thr {k:6s}: base min {min(b):6.1f} med {statistics.median(b):6.1f} | new min {min(n):6.1f} med {statistics.median(n):6.1f} | ratio(med) {statistics.median(b)/statistics.median(n):.2f}")
