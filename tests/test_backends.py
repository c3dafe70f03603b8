"""The same maps on every backend present: the layouts for backends without pointer SNodes (hashed,
dense) on the CPU, and on Vulkan and OpenGL when they are there (in CI, Mesa's software drivers
lavapipe and llvmpipe), each in its own process, against the sparse map of this test session."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tibki
from conftest import assert_counts_close
from tibki import sim
from tibki.core.runtime import pointer_snodes_supported

SCRIPT = Path(__file__).parent / "scripts" / "fuse_on_backend.py"


@pytest.fixture(scope="module")
def sparse_maps():
    if not pointer_snodes_supported():
        pytest.skip("the reference map needs pointer SNodes (a CPU or CUDA session)")
    world = sim.make_world("yard", seed=2)
    scans = sim.simulate(world, sim.Lidar(beams=8, azimuths=128, label_confusion=0.1), sim.loop_trajectory(world, 2))
    out = {}
    for num_class in (2, 5):
        m = tibki.BKIMap(tibki.MapConfig(extent=[40.0, 40.0, 12.8], max_range=30.0, num_class=num_class,
                                         layout="pointer"))
        try:
            for scan in scans:
                labels = None if num_class == 2 else np.minimum(scan.labels, 4)
                m.insert_scan(scan.points, origin=scan.origin, labels=labels, out_of_extent="drop")
            table = m.extract().sorted()
            out[num_class] = (table, m.query(table.centers[::7]))
        finally:
            m.destroy()
    return out


@pytest.mark.parametrize("arch, layout", [("cpu", "hashed"), ("cpu", "dense"),
                                          *[pytest.param(arch, layout, marks=pytest.mark.slow)  # ~25 s each
                                            for arch, layout in (("vulkan", "auto"), ("vulkan", "dense"),
                                                                 ("opengl", "auto"))]])
def test_backend_and_layout_give_the_same_map(sparse_maps, tmp_path, arch, layout):
    env = dict(os.environ)
    env.setdefault("EGL_PLATFORM", "surfaceless")  # OpenGL without a display (Mesa's llvmpipe in CI)
    run = subprocess.run([sys.executable, str(SCRIPT), arch, layout, str(tmp_path / "m")], capture_output=True,
                         text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    started = next(line.split()[1] for line in run.stdout.splitlines() if line.startswith("started"))
    if started.lower() not in (arch, "x64" if arch == "cpu" else arch):
        pytest.skip(f"no {arch} device here (Taichi started {started})")
    for num_class, (table, post) in sparse_maps.items():
        other = np.load(tmp_path / f"m.{num_class}.npz")
        assert str(other["layout"]).startswith("hashed" if layout == "auto" else layout)  # visible in stats()
        if arch == "cpu":
            np.testing.assert_array_equal(other["keys"], table.keys)
            np.testing.assert_allclose(other["counts"], table.counts, rtol=1e-5, atol=1e-5)
        else:
            # Free samples are float32 o + dir·d; another compiler (GLSL, SPIR-V) may round them apart from
            # LLVM's (which may fuse an FMA), and a sample on a cell face then lands in the neighbour cell,
            # which moves its cell's centroid: on OpenGL (llvmpipe) 276 of 1,006,462 voxels are in one map
            # only. Both builds stay in bounds (the samples are stored once, then down-sampled).
            union = assert_counts_close(table.keys, table.counts, other["keys"], other["counts"], rtol=1e-5,
                                        atol=2.0)
            assert 2 * union - len(table.keys) - len(other["keys"]) <= 1e-3 * union
            continue
        np.testing.assert_allclose(other["prob"], post.prob, atol=1e-5)
        assert np.mean(other["state"] == post.state) > 0.999


def test_dense_layout_needs_a_bounded_extent(make_map):
    with pytest.raises(tibki.ExtentError, match="smaller extent"):
        make_map(tibki.MapConfig(layout="dense"))   # 1024 × 1024 × 64 m at 0.1 m would be 27 GB
    with pytest.raises(tibki.ConfigError, match="layout"):
        tibki.MapConfig(layout="octree")
