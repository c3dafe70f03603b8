"""Continuous BKI: the posterior evaluated exactly at arbitrary test points.

Training points are binned into cubes of side ℓ (sorted by cube coordinates), so the
points within ℓ of a test point lie in its cube and the 3^dim neighbours around it.
"""
import numpy as np
import taichi as ti

from .keys import pack_keys
from .posterior import FloatTable, IntTable, Priors, StateRule, write_posterior
from .sparse_kernel import sparse_kernel


def bin_training(points: np.ndarray, labels: np.ndarray, ell: float) -> tuple:
    """(cube coordinates (n, dim) int32 sorted lexicographically, start row of each cube and the end,
    points and labels in cube order): the bins continuous_mass searches."""
    cubes = np.floor(points.astype(np.float64) / ell).astype(np.int64)
    key = pack_keys(cubes)  # packed keys sort the cubes lexicographically, as _find searches them
    order = np.argsort(key, kind="stable")
    _, start = np.unique(key[order], return_index=True)
    cube_start = np.append(start, len(points)).astype(np.int32)
    cube_coords = np.ascontiguousarray(cubes[order][start], dtype=np.int32)
    return cube_coords, cube_start, np.ascontiguousarray(points[order]), np.ascontiguousarray(labels[order])


@ti.func
def _cube_before(cubes: ti.template(), row, c) -> ti.i32:
    """Whether cube row `row` of the sorted (n, dim) cube coordinates precedes cube c (lexicographic)."""
    before = 0
    decided = 0
    for a in ti.static(range(c.n)):
        if decided == 0 and cubes[row, a] != c[a]:
            decided = 1
            before = 1 if cubes[row, a] < c[a] else 0
    return before


@ti.func
def _find(cubes: ti.template(), c):
    """Row of cube c in the sorted (n, dim) cube coordinates, or −1 (int32 only: OpenGL's GLSL
    from Taichi 1.7.4 miscompiles 64-bit keys)."""
    lo, hi = 0, cubes.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if _cube_before(cubes, mid, c):
            lo = mid + 1
        else:
            hi = mid
    found = -1
    if lo < cubes.shape[0]:
        same = True
        for a in ti.static(range(c.n)):
            if cubes[lo, a] != c[a]:
                same = False
        if same:
            found = lo
    return found


@ti.kernel
def continuous_mass(queries: ti.types.ndarray(dtype=ti.f32, ndim=2),
                    cubes: ti.types.ndarray(dtype=ti.i32, ndim=2),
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
            found = _find(cubes, home + off)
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
def posterior_of_mass(mass: ti.types.ndarray(dtype=ti.f32, ndim=2), priors: Priors, rule: StateRule,
                      table_f: FloatTable, table_i: IntTable):
    """Posterior tables for rows of kernel mass (one row per test point)."""
    for q in range(mass.shape[0]):
        write_posterior(q, mass, ti.Vector([q]), 1.0, priors, rule, table_f, table_i)
