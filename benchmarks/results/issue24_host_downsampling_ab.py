import sys, time
import numpy as np
import tibki
tibki.init("cpu", threads=int(sys.argv[1]))
from tibki.sim.synthetic import synthetic_scan
from tibki.core import training as tr
origin = np.array([0.0, 0.0, 1.5])
points, labels = synthetic_scan(origin=origin, beams=64, azimuths=2048, max_range=30.0)
m = tibki.BKIMap(tibki.MapConfig(resolution=0.1, ell=0.2, max_range=30.0))
res = {}
for rnd in range(4):
    for limit in (0, 262144):
        tr.HOST_DOWNSAMPLING_POINTS = limit
        m.training_from_scan(points, origin=origin)
        times = []
        for _ in range(5):
            t = time.perf_counter(); ts = m.training_from_scan(points, origin=origin); times.append(time.perf_counter() - t)
        res.setdefault(limit, []).extend(times)
for limit, ts in res.items():
    print(f"threads {sys.argv[1]} host up to {limit}: min {min(ts)*1e3:.1f} median {np.median(ts)*1e3:.1f} ms")
