"""A map inside a host Taichi program: the host's own fields, MapView lookups and ray casts, interop."""
import numpy as np
import pytest
import taichi as ti

import tibki
from tibki import MapConfig
from tibki.kernels.grid import trees_can_be_destroyed


def wall_map(make_map):
    """Hits on the plane x = 2.05 seen from (0, 0, 0.5)."""
    m = make_map(MapConfig(resolution=0.1, ell=0.2))
    ys, zs = np.meshgrid(np.arange(-1, 1, 0.05), np.arange(0, 1, 0.05))
    m.insert_scan(np.column_stack([np.full(ys.size, 2.05), ys.ravel(), zs.ravel()]), origin=(0, 0, 0.5))
    return m


@ti.kernel
def _look(view: ti.template(), p: ti.types.ndarray(dtype=ti.f32, ndim=2), out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for i in range(p.shape[0]):
        x = ti.Vector([p[i, 0], p[i, 1], p[i, 2]])
        out[i, 0] = view.probability(x)
        out[i, 1] = view.variance(x)
        out[i, 2] = view.state(x)
        out[i, 3] = view.label(x)


@ti.kernel
def _cast(view: ti.template(), origins: ti.types.ndarray(dtype=ti.f32, ndim=2),
          dirs: ti.types.ndarray(dtype=ti.f32, ndim=2), max_distance: ti.f32,
          out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    for i in range(dirs.shape[0]):
        o = ti.Vector([origins[i, 0], origins[i, 1], origins[i, 2]])
        d = ti.Vector([dirs[i, 0], dirs[i, 1], dirs[i, 2]])
        r = view.raycast(o, d, max_distance)
        for a in ti.static(range(3)):
            out[i, a] = r[a]


def test_map_after_host_fields_and_view_lookups_equal_query(make_map, rng):
    builder = ti.FieldsBuilder()  # the host's own fields, placed and used before any map exists
    host = ti.field(ti.f32)
    builder.dense(ti.i, 16).place(host)
    host_tree = builder.finalize()

    @ti.kernel
    def fill(v: ti.f32):
        for i in host:
            host[i] = v * i

    fill(2.0)
    maps = [wall_map(make_map), make_map(MapConfig(resolution=0.2, ell=0.5))]
    maps[1].insert_scan(rng.uniform(-3, 3, (400, 3)), origin=(0, 0, 0))
    maps.append(make_map(MapConfig(num_class=4)))  # semantic: the largest-α state rule, compiled into the view
    maps[2].insert_scan(rng.uniform(-1, 2, (600, 3)), origin=(0, 0, 0.5), labels=rng.integers(1, 4, 600))
    points = rng.uniform([-1, -1.5, -0.5], [3.5, 1.5, 1.5], (4000, 3)).astype(np.float32)
    points[:10] = [600.0, 0.0, 0.0]  # outside every extent: the prior, as query gives
    for m in maps:
        out = np.zeros((len(points), 4), np.float32)
        _look(m.view(), points, out)
        expected = m.query(points)
        np.testing.assert_allclose(out[:, 0], expected.prob, atol=2e-6)
        np.testing.assert_allclose(out[:, 1], expected.var, rtol=1e-3, atol=1e-7)
        np.testing.assert_array_equal(out[:, 2], expected.state)
        np.testing.assert_array_equal(out[:, 3], expected.label)
    fill(3.0)
    assert host[5] == 15.0  # the host's fields are untouched by the maps
    if trees_can_be_destroyed():  # not on Metal or OpenGL (Taichi 1.7.4)
        host_tree.destroy()


def test_raycast_hand_case_and_against_fine_sampling(make_map, rng):
    m = wall_map(make_map)
    view = m.view()
    states = m.query(np.column_stack([np.arange(0, 2.5, 0.1) + 0.05, np.zeros(25), np.full(25, 0.55)])).state
    first_occupied = np.argmax(states == tibki.OCCUPIED) * 0.1
    first_not_free = np.argmax(states != tibki.FREE) * 0.1
    out = np.zeros((2, 3), np.float32)
    _cast(view, np.array([[0.0, 0.0, 0.5]] * 2, np.float32), np.array([[1, 0, 0], [-1, 0, 0]], np.float32), 10.0, out)
    np.testing.assert_allclose(out[0], [1.0, first_occupied, first_not_free], atol=1e-5)
    assert out[1][0] == 0.0 and out[1][1] == 10.0    # nothing behind the sensor

    n = 300
    dirs = rng.normal(size=(n, 3)) * [1.0, 0.3, 0.2] + [1.5, 0, 0]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.tile([0.03, 0.01, 0.52], (n, 1))
    out = np.zeros((n, 3), np.float32)
    _cast(view, origins.astype(np.float32), dirs.astype(np.float32), 4.0, out)
    step = 0.002
    t = np.arange(0, 4.0, step)
    agree = 0
    for i in range(n):
        samples = m.query(origins[i] + t[:, None] * dirs[i]).state
        occupied = np.flatnonzero(samples == tibki.OCCUPIED)
        expected_hit = len(occupied) > 0
        expected = t[occupied[0]] if expected_hit else 4.0
        agree += (out[i, 0] == expected_hit) and abs(out[i, 1] - expected) <= step + 1e-4
    assert out[:, 0].sum() > 100
    assert agree >= 0.98 * n   # fine sampling can miss a corner clipped by less than its step


def test_torch_tensors_go_in_without_a_copy(make_map, rng):
    torch = pytest.importorskip("torch")
    points = rng.uniform(-2, 2, (500, 3)).astype(np.float32)
    a, b = make_map(MapConfig()), make_map(MapConfig())
    a.insert_scan(points, origin=(0, 0, 0))
    b.insert_scan(torch.from_numpy(points), origin=torch.zeros(3))
    ta, tb = a.extract().sorted(), b.extract().sorted()
    np.testing.assert_array_equal(ta.keys, tb.keys)
    np.testing.assert_allclose(ta.counts, tb.counts, rtol=1e-6)
    from tibki.core.scan_input import host_array

    tensor = torch.from_numpy(points)
    assert np.shares_memory(host_array(tensor), points)


def test_taichi_ndarray_input(make_map, rng):
    points = rng.uniform(-2, 2, (300, 3)).astype(np.float32)
    device_points = ti.ndarray(ti.f32, (300, 3))
    device_points.from_numpy(points)
    a, b = make_map(MapConfig()), make_map(MapConfig())
    a.insert_scan(points, origin=(0, 0, 0))
    b.insert_scan(device_points, origin=(0, 0, 0))
    np.testing.assert_allclose(a.extract().sorted().counts, b.extract().sorted().counts, rtol=1e-6)
