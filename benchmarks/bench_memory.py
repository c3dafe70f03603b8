"""Memory of many-class (K = 20) maps by measurement: leaf block size and count type.

Workloads (tibki.sim.synthetic, no data download), K = 20 classes faked from the surfaces:
- street: a drive of simulated 64 × 2048 LiDAR scans along an 80 × 24 m corridor with no ceiling in
  range (walls, ground and boxes, like a street), the semantic BKI authors' SemanticKITTI parameters
  (0.3 m, ℓ 0.3 m, σ0 10), 30 m range;
- street-fine: two 32 × 1024 scans of the same street at tibki's defaults (0.1 m, ℓ 0.2 m);
- room: bench_suite's semantic_k20 figure: one 64 × 2048 scan of the room, inserted twice.
Candidates: 2³ and 4³ leaf blocks with f32 counts, and f16 counts (a narrower type, through a
stand-in for the map's count dtype) at both leaf sizes on the street drive. Per candidate: stats()'s bytes per observed
voxel (active leaf blocks × block bytes / observed voxels: a count, deterministic), the growth of the
process's resident memory per observed voxel (indicative: it includes the pointer nodes), training
points/s of the update (2 shared cores: indicative only; candidates alternate in one process, best of
the rounds) and the time to clear the map. Exactness: the counts of every candidate against the
float64 oracle (tibki.core.oracle) over a 4-scan 32 × 1024 street drive.

    python benchmarks/bench_memory.py [--tiny] [--threads 2] [--json out.json]
"""
import argparse
import dataclasses
import gc
import json
import os
import sys
import time

import numpy as np

import tibki
from tibki.kernels.keys import pack_keys
from tibki.kernels import grid as grid_module
from tibki.core.oracle import oracle_counts
from tibki.sim.synthetic import RoomWorld, synthetic_scan

K = 20
CANDIDATES = (("2³ f32", 2, "f32"), ("4³ f32", 4, "f32"), ("2³ f16", 2, "f16"), ("4³ f16", 4, "f16"))


def street_drive(scans: int, beams: int, azimuths: int, labels_seed: int = 0) -> list:
    """(points, labels in 1 … K−1, origin) of scans along the street corridor."""
    world = RoomWorld(half_x=40.0, half_y=12.0, height=200.0)  # the ceiling out of range: open sky
    rng = np.random.default_rng(labels_seed)
    out = []
    for i, x in enumerate(np.linspace(-25.0, 25.0, scans)):
        origin = np.array([x, 0.5 * np.sin(i), 1.7])
        points, surface = synthetic_scan(world, origin, beams, azimuths, noise=0.02, seed=i)
        labels = (surface * 4 + rng.integers(0, 4, len(surface))) % (K - 1) + 1  # 4 classes per surface
        out.append((points, labels, origin))
    return out


def room_scan(beams: int, azimuths: int) -> list:
    """bench_suite's semantic_k20 workload: one room scan, its labels drawn uniformly, inserted twice."""
    origin = np.array([0.0, 0.0, 1.5])
    points, _ = synthetic_scan(origin=origin, beams=beams, azimuths=azimuths)
    labels = np.random.default_rng(0).integers(1, K, len(points))
    return [(points, labels, origin)] * 2


def resident_bytes() -> int:
    """Resident memory of this process (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


class _CountDtype:
    """Stands in for the taichi module in tibki.core.map while a map is made: its f32 is the candidate's
    count dtype (tibki has no count-dtype option; this measures what f16 would give)."""

    def __init__(self, taichi, dtype):
        self._taichi, self._dtype = taichi, dtype

    def __getattr__(self, name):
        return self._dtype if name == "f32" else getattr(self._taichi, name)


def make_map(config, leaf: int, dtype: str):
    """A map with leaf^3 blocks (through grid.SMALL_LEAF_CHANNELS) and f32 or f16 counts."""
    import taichi as ti

    import tibki.core.map as map_module

    small = grid_module.SMALL_LEAF_CHANNELS
    grid_module.SMALL_LEAF_CHANNELS = K if leaf == 2 else K + 1
    map_module.ti = _CountDtype(ti, getattr(ti, dtype))
    try:
        bki_map = tibki.BKIMap(config)
    finally:
        map_module.ti, grid_module.SMALL_LEAF_CHANNELS = ti, small
    assert bki_map.stats()["leaf_block"] == leaf
    return bki_map


def trainings(config, scans) -> list:
    """The training points of each scan, built once and shared by every candidate."""
    # one class more than the candidates: its own arena, so that no candidate's tree is built before it runs
    builder = tibki.BKIMap(dataclasses.replace(config, num_class=K + 1))
    out = [builder.training_from_scan(p, origin=o, labels=labels) for p, labels, o in scans]
    out = [(t.points.copy(), t.labels.copy()) for t in out]
    builder.destroy()
    return out


def run_candidate(config, training, leaf: int, dtype: str) -> dict:
    """Insert every scan's training points into a new map; memory, update rate, clear time."""
    import taichi as ti

    gc.collect()
    before = resident_bytes()
    bki_map = make_map(config, leaf, dtype)
    empty = resident_bytes()
    first = None
    seconds = 0.0
    for i, (points, labels) in enumerate(training):
        start = time.perf_counter()
        bki_map.insert_training(points, labels)
        ti.sync()
        if i:  # the first call compiles
            seconds += time.perf_counter() - start
        if first is None:
            first = bki_map.stats()
    stats = bki_map.stats()
    itemsize = 2 if dtype == "f16" else 4  # stats() counts f32 blocks
    grown = resident_bytes() - before
    start = time.perf_counter()
    bki_map.destroy()
    clear = time.perf_counter() - start
    points = sum(len(p) for p, _ in training[1:])
    return {"observed_voxels": stats["observed_voxels"], "active_blocks": stats["active_blocks"],
            "bytes_per_observed_voxel": stats["bytes_per_observed_voxel"] * itemsize / 4,
            "bytes_per_observed_voxel_first_scan": first["bytes_per_observed_voxel"] * itemsize / 4,
            "block_fill": stats["observed_voxels"] / (stats["active_blocks"] * leaf ** 3),
            "rss_bytes_per_observed_voxel": grown / stats["observed_voxels"],
            "rss_empty_map_mb": (empty - before) / 2 ** 20,
            "training_points_per_s": points / seconds if seconds else float("nan"), "clear_ms": 1e3 * clear}


def memory_rows(workloads: dict, rounds: int) -> list:
    """The candidates of every workload, alternating, `rounds` times (best rate kept).
    workloads: name → (config, scans, candidates)."""
    rows = []
    for name, (config, scans, candidates) in workloads.items():
        training = trainings(config, scans)
        best = {}
        for round_ in range(rounds):
            order = candidates if round_ % 2 == 0 else candidates[::-1]
            for label, leaf, dtype in order:
                print(f"{name}, round {round_ + 1}: {label}", file=sys.stderr, flush=True)
                row = run_candidate(config, training, leaf, dtype)
                if label in best:  # memory from the first round: later rounds reuse the tree's nodes
                    best[label]["training_points_per_s"] = max(row["training_points_per_s"],
                                                               best[label]["training_points_per_s"])
                    best[label]["clear_ms"] = min(row["clear_ms"], best[label]["clear_ms"])  # the first compiles
                else:
                    best[label] = row
        for label, leaf, dtype in candidates:
            rows.append({"workload": name, "candidate": label, "leaf": leaf, "dtype": dtype,
                         "training_points": sum(len(p) for p, _ in training), **best[label]})
    return rows


def exactness_rows(config, scans) -> list:
    """Largest error of each candidate's counts against the float64 oracle, and class agreement."""
    training = trainings(config, scans)
    points = np.concatenate([p for p, _ in training])
    labels = np.concatenate([lab for _, lab in training])
    keys, counts = oracle_counts(points, labels, config.resolution, config.ell, config.sf2, K)
    packed = pack_keys(keys)
    rows = []
    for label, leaf, dtype in CANDIDATES:
        bki_map = make_map(config, leaf, dtype)
        for p, lab in training:
            bki_map.insert_training(p, lab)
        table = bki_map.extract()
        bki_map.destroy()
        mine = pack_keys(table.keys.astype(np.int64))
        index = np.clip(np.searchsorted(packed, mine), 0, len(packed) - 1)
        found = packed[index] == mine
        got, want = table.counts[found].astype(np.float64), counts[index[found]]
        error = np.abs(got - want)
        big = want > 1e-2 * config.sf2  # relative error where a count is more than a hundredth of σ0
        oracle_only = len(packed) - int(found.sum())
        rows.append({"candidate": label, "training_points": len(points), "oracle_voxels": len(packed),
                     "max_count": float(want.max()), "max_abs_error": float(error.max()),
                     "max_rel_error": float((error[big] / want[big]).max()),
                     "voxels_missing": oracle_only, "voxels_extra": int((~found).sum()),
                     "max_count_of_extra": float(table.counts[~found].max()) if (~found).any() else 0.0,
                     "class_agreement": float(np.mean(np.argmax(got, 1) == np.argmax(want, 1)))})
    return rows


def main(args=None) -> dict:
    """Measure the candidates, print both tables, return (and with --json write) the rows."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the candidates")
    parser.add_argument("--json", help="write the rows here")
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)
    street = tibki.MapConfig(num_class=K, resolution=0.3, ell=0.3, sf2=10.0, max_range=30.0)
    fine = tibki.MapConfig(num_class=K, resolution=0.1, ell=0.2, max_range=30.0)
    # f16 on the street drive only: Taichi 1.7.4 segfaulted in the scatter of an f16 map at 0.1 m once the
    # process held 8 trees (every candidate kind and resolution is a tree of its own)
    f32 = CANDIDATES[:2]
    if opts.tiny:
        workloads = {"street": (street, street_drive(2, 8, 256), CANDIDATES)}
        exact_scans, rounds = street_drive(2, 8, 128), 1
    else:
        workloads = {"street": (street, street_drive(6, 64, 2048), CANDIDATES),
                     "street-fine": (fine, street_drive(2, 32, 1024), f32), "room": (street, room_scan(64, 2048), f32)}
        exact_scans, rounds = street_drive(4, 32, 1024), opts.rounds
    result = {"num_class": K, "target_bytes_per_observed_voxel": 4 * K + 16,
              "memory": memory_rows(workloads, rounds), "exactness": exactness_rows(street, exact_scans)}
    print(f"{'workload':<12} {'candidate':<8} {'B/voxel':>8} {'1st scan':>9} {'fill':>6} {'RSS B/vox':>10} "
          f"{'empty MB':>9} {'train pts/s':>12} {'clear ms':>9}")
    for r in result["memory"]:
        print(f"{r['workload']:<12} {r['candidate']:<8} {r['bytes_per_observed_voxel']:>8.1f} "
              f"{r['bytes_per_observed_voxel_first_scan']:>9.1f} {r['block_fill']:>6.2f} "
              f"{r['rss_bytes_per_observed_voxel']:>10.1f} {r['rss_empty_map_mb']:>9.1f} "
              f"{r['training_points_per_s']:>12.3g} {r['clear_ms']:>9.1f}")
    print(f"\n{'candidate':<8} {'max |err|':>10} {'max rel':>9} {'missing':>8} {'extra':>6} {'class agree':>12}"
          f"   (against the float64 oracle, max count {result['exactness'][0]['max_count']:.1f})")
    for r in result["exactness"]:
        print(f"{r['candidate']:<8} {r['max_abs_error']:>10.3g} {r['max_rel_error']:>9.2g} {r['voxels_missing']:>8} "
              f"{r['voxels_extra']:>6} {r['class_agreement']:>12.6f}")
    if opts.json:
        with open(opts.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
