"""Map-file save and load: speed (MB/s of map = keys + counts bytes), file size and peak memory,
against the old save (extract().sorted() + np.savez_compressed), and the codecs one could use.

Builds a map from simulated 64×2048 LiDAR scans in a large box world (tibki.sim.synthetic), then
  - save: BKIMap.save (keys+counts compaction in block-major order, streamed as stored .npz members),
  - load: BKIMap.load (read + BKIMap.from_counts); then --repeats rounds of save and load
    alternated, timed without tracemalloc (best and median MB/s),
  - old save: the previous version's way, extract().sorted() then np.savez_compressed (--no-old skips it),
  - codecs: compression speed and ratio of the sorted keys (raw and delta-encoded) and counts with
    zlib 1 / 6 and, when installed, zstd (backports.zstd or zstandard) and lz4.
Peak memory is tracemalloc's peak of Python/numpy allocations during the call (Taichi's own grid
is not counted), as a multiple of the map bytes.

    python benchmarks/bench_mapfile.py [--tiny] [--scans 1] [--num-class 2,5] [--range 40] [--no-old] [--repeats 3] [--json out.json]
"""
import argparse
import json
import statistics
import tempfile
import time
import tracemalloc
import zlib
from pathlib import Path

import numpy as np

import tibki
from tibki.core.runtime import taichi_initialized
from tibki.sim.synthetic import RoomWorld, synthetic_scan


def build_map(scans: int, num_class: int, max_range: float, beams: int, azimuths: int):
    """A map of `scans` simulated LiDAR scans along a line through a large box world."""
    world = RoomWorld(half_x=max_range, half_y=0.75 * max_range, height=8.0,
                      boxes=[((x, y, 0.0), (x + 2.0, y + 3.0, 2.5)) for x in range(-40, 41, 8)
                             for y in (-12.0, 9.0)],
                      spheres=[((x, 0.0, 1.0), 1.0) for x in range(-30, 31, 15)])
    extent = [2 * world.half_x + 4, 2 * world.half_y + 4, world.height + 4]
    config = tibki.MapConfig(num_class=num_class, extent=extent, map_center=[0.0, 0.0, world.height / 2])
    bki_map = tibki.BKIMap(config)
    for i, x in enumerate(np.linspace(-0.3 * world.half_x, 0.3 * world.half_x, scans)):
        origin = (float(x), 0.5, 1.7)
        points, labels = synthetic_scan(world, origin, beams, azimuths, max_range=max_range, noise=0.02, seed=i)
        labels = labels if num_class > 2 else None
        if labels is not None:
            labels = np.minimum(labels, num_class - 1)
        bki_map.insert_scan(points, origin=origin, labels=labels, out_of_extent="drop")
    return bki_map


def measured(call):
    """(result, seconds, peak bytes allocated above what was live before the call)."""
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    start = time.perf_counter()
    result = call()
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1] - before
    tracemalloc.stop()
    return result, seconds, peak


def old_save(bki_map, path) -> None:
    """What tibki's save did before: the whole table with posterior columns, sorted, deflated."""
    table = bki_map.extract().sorted()
    points, labels = bki_map.training_points()
    np.savez_compressed(path, format=np.array("tibki-map"), version=np.array(1),
                        config=np.array(bki_map.config.to_yaml()), keys=table.keys.astype(np.int32),
                        counts=table.counts.astype(np.float32), scans_inserted=np.array(bki_map.scans_inserted),
                        training_points=points, training_labels=labels)


def codecs() -> dict:
    """{name: compress(bytes) -> bytes} of the codecs installed here."""
    found = {"zlib-1": lambda b: zlib.compress(b, 1), "zlib-6": lambda b: zlib.compress(b, 6)}
    try:
        from backports import zstd
    except ImportError:
        try:
            import zstandard as zstd_module

            for level in (1, 3):
                found[f"zstd-{level}"] = zstd_module.ZstdCompressor(level=level).compress
        except ImportError:
            pass
    else:
        for level in (1, 3):
            found[f"zstd-{level}"] = lambda b, level=level: zstd.compress(b, level=level)
    try:
        import lz4.frame

        found["lz4"] = lz4.frame.compress
    except ImportError:
        pass
    return found


def codec_table(keys, counts, chunk_bytes: int = 16 << 20) -> list:
    """Speed (MB/s of input) and ratio of each codec on keys, delta-encoded keys and counts, in chunks."""
    delta = keys.copy()
    delta[1:] -= keys[:-1]  # sorted keys: small differences, mostly on the last axis
    inputs = {"keys": keys.tobytes(), "keys_delta": delta.tobytes(), "counts": counts.tobytes()}
    rows = []
    for name, compress in codecs().items():
        row = {"codec": name}
        total_in = total_out = total_s = 0
        for what, data in inputs.items():
            start = time.perf_counter()
            out = sum(len(compress(data[i:i + chunk_bytes])) for i in range(0, len(data), chunk_bytes))
            seconds = time.perf_counter() - start
            row[f"{what}_ratio"] = round(len(data) / max(out, 1), 2)
            row[f"{what}_MB_per_s"] = round(len(data) / 1e6 / seconds, 1)
            if what != "keys_delta":
                total_in, total_out, total_s = total_in + len(data), total_out + out, total_s + seconds
        row["map_ratio"] = round(total_in / total_out, 2)
        row["map_MB_per_s"] = round(total_in / 1e6 / total_s, 1)
        rows.append(row)
    return rows


def measure(options, num_class: int, beams: int, azimuths: int, scans: int, max_range: float) -> dict:
    """Save, load, the old save and the codecs on one map of num_class classes."""
    bki_map = build_map(scans, num_class, max_range, beams, azimuths)
    result = {"scans": scans, "beams": beams, "azimuths": azimuths, "range_m": max_range,
              "num_class": num_class, "layout": bki_map.layout}
    try:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "map.npz"
            bki_map.save(path)  # compiles the extraction kernels: timed below warm
            (keys, counts), seconds, peak = measured(bki_map.extract_counts)
            map_bytes = keys.nbytes + counts.nbytes
            mb = map_bytes / 1e6
            result.update(voxels=len(keys), map_MB=round(mb, 1),
                          extract_counts_s=round(seconds, 3), extract_counts_peak_x_map=round(peak / map_bytes, 2))
            _, seconds, peak = measured(lambda: bki_map.save(path))
            result.update(save_s=round(seconds, 3), save_MB_per_s=round(mb / seconds, 1),
                          save_peak_x_map=round(peak / map_bytes, 2), file_MB=round(path.stat().st_size / 1e6, 1))
            loaded, seconds, peak = measured(lambda: tibki.BKIMap.load(path))
            try:
                same = loaded.num_observed() == len(keys)
            finally:
                loaded.destroy()
            result.update(load_s=round(seconds, 3), load_MB_per_s=round(mb / seconds, 1),
                          load_peak_x_map=round(peak / map_bytes, 2), load_same_voxels=same)
            # timing rounds without tracemalloc, save and load alternated: min and median
            saves, loads = [], []
            for _ in range(options.repeats):
                start = time.perf_counter()
                bki_map.save(path)
                saves.append(time.perf_counter() - start)
                start = time.perf_counter()
                tibki.BKIMap.load(path).destroy()
                loads.append(time.perf_counter() - start)
            if saves:
                result.update(rounds=len(saves), save_MB_per_s_best=round(mb / min(saves), 1),
                              save_MB_per_s_median=round(mb / statistics.median(saves), 1),
                              load_MB_per_s_best=round(mb / min(loads), 1),
                              load_MB_per_s_median=round(mb / statistics.median(loads), 1))
            if not options.no_old:
                old = Path(folder) / "old.npz"
                _, seconds, peak = measured(lambda: old_save(bki_map, old))
                result.update(old_save_s=round(seconds, 3), old_save_MB_per_s=round(mb / seconds, 1),
                              old_save_peak_x_map=round(peak / map_bytes, 2),
                              old_file_MB=round(old.stat().st_size / 1e6, 1))
                loaded, seconds, _ = measured(lambda: tibki.BKIMap.load(old))
                loaded.destroy()
                result.update(old_file_load_s=round(seconds, 3))
            order = np.lexsort(keys.T[::-1])
            result["codecs"] = codec_table(keys[order], counts[order])
    finally:
        bki_map.destroy()
    return result


def run_alone(args, num_class: int) -> dict:
    """This script's result for one class count, measured in a process of its own."""
    import subprocess
    import sys

    args = list(sys.argv[1:] if args is None else args)
    for flag in ("--num-class", "--json"):  # drop the caller's, with their values
        while flag in args:
            del args[args.index(flag):args.index(flag) + 2]
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "run.json"
        subprocess.run([sys.executable, __file__, *args, "--num-class", str(num_class), "--json", str(out)],
                       check=True, stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def main(args=None) -> dict:
    """Run the measurement for each --num-class; returns (and with --json writes) the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a tiny map (smoke test)")
    parser.add_argument("--scans", type=int, default=1)
    parser.add_argument("--num-class", default="2,5", help="comma-separated class counts, one map each")
    parser.add_argument("--range", type=float, default=40.0, help="LiDAR range and world half-size, m")
    parser.add_argument("--no-old", action="store_true", help="skip the old savez_compressed save (slow)")
    parser.add_argument("--repeats", type=int, default=3, help="timing rounds of save and load (min, median)")
    parser.add_argument("--arch", default="cpu")
    parser.add_argument("--json", type=Path, default=None)
    options = parser.parse_args(args)
    classes = [int(k) for k in options.num_class.split(",")]
    if len(classes) > 1:
        # one process per map: Taichi never returns sparse memory, and several GB of sparse fields
        # in one process can segfault (TAICHI_NOTES)
        result = {"runs": [run_alone(args, k)["runs"][0] for k in classes]}
    else:
        beams, azimuths = (8, 128) if options.tiny else (64, 2048)
        scans, max_range = (1, 10.0) if options.tiny else (options.scans, options.range)
        if not taichi_initialized():
            tibki.init(options.arch)
        result = {"runs": [measure(options, classes[0], beams, azimuths, scans, max_range)]}
    print(json.dumps(result, indent=1))
    if options.json is not None:
        options.json.parent.mkdir(parents=True, exist_ok=True)
        options.json.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
