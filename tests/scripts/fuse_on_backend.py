"""Fuse a small simulated drive on the backend named in argv[1] with the layout in argv[2] and save
the map's keys and counts to argv[3]; prints the backend Taichi actually started (it falls back to
the CPU when a backend is missing). Run in its own process by tests/test_backends.py."""
import sys

import numpy as np

import tibki
from tibki import sim

arch, layout, out = sys.argv[1], sys.argv[2], sys.argv[3]
tibki.init(arch)
import taichi as ti  # noqa: E402

print("started", ti.lang.impl.current_cfg().arch.name)
world = sim.make_world("yard", seed=2)
scans = sim.simulate(world, sim.Lidar(beams=8, azimuths=128, label_confusion=0.1), sim.loop_trajectory(world, 2))
for num_class in (2, 5):
    m = tibki.BKIMap(tibki.MapConfig(extent=[40.0, 40.0, 12.8], max_range=30.0, num_class=num_class, layout=layout))
    for scan in scans:
        labels = None if num_class == 2 else np.minimum(scan.labels, 4)
        m.insert_scan(scan.points, origin=scan.origin, labels=labels, out_of_extent="drop")
    table = m.extract().sorted()
    post = m.query(table.centers[::7])
    np.savez(f"{out}.{num_class}.npz", keys=table.keys, counts=table.counts, prob=post.prob, state=post.state,
             layout=m.stats()["layout"])
    m.destroy()
