"""Where a whole fusion process spends its time: imports, Taichi's start, the first scan (which
materialises the kernels: Taichi turns each kernel's Python AST into IR and loads its LLVM code in
every process, even from a warm offline cache), the other scans, extraction and the save.

Run it as a process of its own (it times the imports): the 12 sim_structured scans with their
original parameters when ../shared is present, else simulated scans of the built-in room.

    python benchmarks/bench_startup.py [--tiny] [--json out.json]
"""
import time

START = time.perf_counter()

import argparse  # noqa: E402  (the imports are what is timed)
import json  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402

IMPORTED_TAICHI = time.perf_counter()

import tibki  # noqa: E402
import tibki.run.fusion  # noqa: E402, F401
import tibki.io.mapfile  # noqa: E402, F401
import tibki.readers  # noqa: E402, F401

IMPORTED_TIBKI = time.perf_counter()
SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def scans_and_config(tiny: bool):
    """[(points, origin)] and the map's config: sim_structured when present, else the room."""
    folder = SHARED / "data" / "sim_structured"
    if folder.is_dir():
        from tibki.readers import PcdFolder

        scans = [(s.points, s.origin) for s in PcdFolder(folder)]
        return scans[:3] if tiny else scans, tibki.preset("la3dm_sim_structured")
    from tibki.sim.synthetic import synthetic_scan

    origins = [np.array([x, 0.0, 1.5]) for x in np.linspace(-2.0, 2.0, 3 if tiny else 12)]
    beams, azimuths = (8, 128) if tiny else (16, 256)
    return ([(synthetic_scan(origin=o, beams=beams, azimuths=azimuths)[0], o) for o in origins],
            tibki.MapConfig(max_range=30.0))


def main(args=None) -> dict:
    """Time each phase once; print and return them (seconds)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="3 scans")
    parser.add_argument("--json", help="write the phases to this JSON file")
    opts = parser.parse_args(args)
    phases = {"import numpy and taichi": IMPORTED_TAICHI - START, "import tibki": IMPORTED_TIBKI - IMPORTED_TAICHI}
    mark = time.perf_counter()

    def lap(name):
        nonlocal mark
        if tibki.taichi_initialized():
            ti.sync()
        now = time.perf_counter()
        phases[name] = now - mark
        mark = now

    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=2, offline_cache=True)
    lap("ti.init")
    scans, config = scans_and_config(opts.tiny)
    lap("read the scans")
    bki_map = tibki.BKIMap(config)
    bki_map.insert_scan(scans[0][0], origin=scans[0][1])
    lap("first scan (materialises its kernels)")
    for points, origin in scans[1:]:
        bki_map.insert_scan(points, origin=origin)
    lap(f"the other {len(scans) - 1} scans")
    bki_map.extract()
    lap("extract")
    with tempfile.TemporaryDirectory() as tmp:
        bki_map.save(Path(tmp) / "map.npz")
        lap("save")
    bki_map.destroy()
    phases["total"] = time.perf_counter() - START
    for name, seconds in phases.items():
        print(f"{name:<40} {seconds:6.2f} s")
    if opts.json:
        Path(opts.json).write_text(json.dumps({"scans": len(scans), "phases_s": phases}, indent=1))
    return phases


if __name__ == "__main__":
    main()
