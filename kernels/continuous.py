"""Continuous BKI: the posterior evaluated exactly at arbitrary test points.

Training points are binned into cubes of side ℓ (sorted by packed cube key), so the
points within ℓ of a test point lie in its cube and the 3^dim neighbours around it.
"""
import taichi as ti

from .posterior import FloatTable, IntTable, Priors, write_posterior
from .sparse_kernel import sparse_kernel

CUBE_BIAS = 1 << 20  # cube coordinates are packed in 21 bits per axis


@ti.func
def pack_cube(c):
    """Pack an integer cube coordinate (2 or 3 axes) into one i64 key."""
    key = ti.cast(0, ti.i64)
    for a in ti.static(range(c.n)):
        key = key * (2 * CUBE_BIAS) + ti.cast(c[a] + CUBE_BIAS, ti.i64)
    return key


@ti.func
def _find(sorted_keys: ti.template(), key):
    """Index of key in the sorted key array, or −1."""
    lo, hi = 0, sorted_keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    found = -1
    if lo < sorted_keys.shape[0] and sorted_keys[lo] == key:
        found = lo
    return found


@ti.kernel
def continuous_mass(queries: ti.types.ndarray(dtype=ti.f32, ndim=2),
                    cube_keys: ti.types.ndarray(dtype=ti.i64, ndim=1),
                    cube_start: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    points: ti.types.ndarray(dtype=ti.f32, ndim=2),
                    labels: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    ell: ti.f64, sf2: ti.f32, dim: ti.template(),
                    mass: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """mass[q, c] = Σ_i k(|x_q − x_i|)·[label_i = c] over the binned training points (mass zeroed)."""
    for q in range(queries.shape[0]):
        x = ti.Vector([ti.cast(queries[q, a], ti.f64) for a in ti.static(range(dim))])
        home = ti.Vector([ti.cast(ti.floor(x[a] / ell), ti.i32) for a in ti.static(range(dim))])
        for off in ti.grouped(ti.ndrange(*([(-1, 2)] * dim))):
            found = _find(cube_keys, pack_cube(home + off))
            if found >= 0:
                for i in range(cube_start[found], cube_start[found + 1]):
                    d2 = ti.cast(0.0, ti.f64)
                    for a in ti.static(range(dim)):
                        diff = x[a] - ti.cast(points[i, a], ti.f64)
                        d2 += diff * diff
                    if d2 < ell * ell:
                        w = sparse_kernel(ti.cast(ti.sqrt(d2) / ell, ti.f32), 1.0, sf2)
                        mass[q, labels[i]] += w


@ti.kernel
def posterior_of_mass(mass: ti.types.ndarray(dtype=ti.f32, ndim=2), priors: Priors,
                      free_thresh: ti.f32, occupied_thresh: ti.f32, var_thresh: ti.f32,
                      table_f: FloatTable, table_i: IntTable):
    """Posterior tables for rows of kernel mass (one row per test point)."""
    for q in range(mass.shape[0]):
        write_posterior(q, mass, ti.Vector([q]), 1.0, priors, free_thresh, occupied_thresh,
                        var_thresh, table_f, table_i)
