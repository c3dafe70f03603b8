"""Scatter kernels: every training point adds k(d)·y to the voxels within ℓ.

Parallel over training points; each point visits only the voxels of its ℓ-ball
(per-row index ranges, ~33 voxels for ℓ = 2 voxels instead of 125 candidates) and
adds its mass with one atomic per voxel. Per-point set-up runs in f64 so that the
distance arithmetic, done in voxel units relative to the point's own voxel, keeps
f32 precision far from the origin.
"""
import numpy as np
import taichi as ti

from .address import deposit, deposit_near
from .posterior import channel_index
from .sparse_kernel import sparse_kernel_unit

Points = ti.types.ndarray(dtype=ti.f32, ndim=2)  # (N, dim)
Labels = ti.types.ndarray(dtype=ti.i32, ndim=1)  # (N,)
Keys = ti.types.ndarray(dtype=ti.i32, ndim=1)  # (dim,)


@ti.func
def cell_and_fraction(x, inv_res):
    """The voxel floor(x·inv_res) of a coordinate and x's fraction within it, computed in f64."""
    q = ti.cast(x, ti.f64) * inv_res
    cell = ti.cast(ti.floor(q), ti.i32)
    return cell, ti.cast(q - cell, ti.f32)


@ti.func
def row_range(frac, radius):
    """Offsets o with |o + 0.5 − frac| ≤ radius, as [first, last]."""
    return ti.cast(ti.ceil(frac - 0.5 - radius), ti.i32), ti.cast(ti.floor(frac - 0.5 + radius), ti.i32)


@ti.func
def _ball_corner(x, y, z, dim: ti.template()):
    """The lowest voxel of a point's ℓ-ball on every axis (what the address caches per point)."""
    return ti.Vector([x, y, z][:dim])


@ti.func
def deposit_sparse_mass(counts: ti.template(), address: ti.template(), near, lo, I, c, d2, inv_ell,
                        params: ti.template(), value):
    """The BKI update: σ0·k(d) to channel c (params: (σ0,); the radius is ℓ; value unused)."""
    w = params[0] * sparse_kernel_unit(1.0 - ti.sqrt(d2) * inv_ell)
    if w > 0.0:
        deposit_near(counts, address, near, lo, I, c, w)


def ball_scatter(deposit, reads_values: bool = False):
    """A kernel that, for every voxel whose centre lies within radius_vox voxels of points[n], calls
    deposit(counts, address, near, lo, I, labels[n], d², 1 / radius_vox, params, values[n]): what is
    added there is the deposit function's (deposit_sparse_mass: the BKI update; a map model brings
    its own, e.g. kernels/dynamics.deposit_flow_speed). address locates a voxel's counts
    (kernels/address.py); values (one per point, or a stand-in of one when the deposit reads none)
    and params mean what the deposit function says; reads_values: whether the deposit reads values[n].

    Arguments: (counts field, address, points (N, dim) f32, labels (N,) i32, values f32, key_lo (dim,)
    i32, inv_res f64, radius_vox f32, params f32 ndarray).
    """
    @ti.kernel
    def scatter(counts: ti.template(), address: ti.template(), points: Points, labels: Labels,
                values: ti.types.ndarray(dtype=ti.f32, ndim=1), key_lo: Keys, inv_res: ti.f64, radius_vox: ti.f32,
                params: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        dim = ti.static(len(counts.shape) - 1)
        ell2 = radius_vox * radius_vox
        inv_ell = 1.0 / radius_vox
        for n in range(points.shape[0]):
            c = labels[n]
            value = values[n] if ti.static(reads_values) else 0.0
            ix, fx = cell_and_fraction(points[n, 0], inv_res)
            iy, fy = cell_and_fraction(points[n, 1], inv_res)
            ix -= key_lo[0]
            iy -= key_lo[1]
            iz, fz = 0, ti.cast(0.0, ti.f32)
            if ti.static(dim == 3):
                iz, fz = cell_and_fraction(points[n, 2], inv_res)
                iz -= key_lo[2]
            x0, x1 = row_range(fx, radius_vox)
            lo = _ball_corner(ix + x0, iy + row_range(fy, radius_vox)[0], iz + row_range(fz, radius_vox)[0], dim)
            near = address.near(lo)
            for oi in range(x0, x1 + 1):
                dx = oi + 0.5 - fx
                ry2 = ell2 - dx * dx
                if ry2 > 0.0:
                    y0, y1 = row_range(fy, ti.sqrt(ry2))
                    for oj in range(y0, y1 + 1):
                        dy = oj + 0.5 - fy
                        if ti.static(dim == 2):
                            d2 = dx * dx + dy * dy
                            if d2 < ell2:
                                deposit(counts, address, near, lo, ti.Vector([ix + oi, iy + oj]), c, d2, inv_ell,
                                        params, value)
                        else:
                            rz2 = ry2 - dy * dy
                            if rz2 > 0.0:
                                z0, z1 = row_range(fz, ti.sqrt(rz2))
                                for ok in range(z0, z1 + 1):
                                    dz = ok + 0.5 - fz
                                    d2 = dx * dx + dy * dy + dz * dz
                                    if d2 < ell2:
                                        deposit(counts, address, near, lo, ti.Vector([ix + oi, iy + oj, iz + ok]),
                                                c, d2, inv_ell, params, value)

    return scatter


# scatter_ball(counts, address, points, labels, NO_VALUES, key_lo, inv_res, ℓ in voxels, [σ0]): the BKI update
scatter_ball = ball_scatter(deposit_sparse_mass)
NO_VALUES = np.zeros(1, np.float32)  # the values of a deposit that reads none


@ti.kernel
def scatter_counting(counts: ti.template(), address: ti.template(), points: Points, labels: Labels, key_lo: Keys,
                     inv_res: ti.f64):
    """Counting sensor model: add 1 to channel labels[n] of the voxel that holds points[n]."""
    dim = ti.static(len(counts.shape) - 1)
    for n in range(points.shape[0]):
        I = ti.Vector([0] * dim)
        for a in ti.static(range(dim)):
            I[a] = ti.cast(ti.floor(ti.cast(points[n, a], ti.f64) * inv_res), ti.i32) - key_lo[a]
        deposit(counts, address, I, labels[n], 1.0)


@ti.kernel
def add_voxel_counts(counts: ti.template(), address: ti.template(), keys: ti.types.ndarray(dtype=ti.i32, ndim=2),
                     values: ti.types.ndarray(dtype=ti.f32, ndim=2), key_lo: Keys, keys_lo: Keys, keys_hi: Keys,
                     rejected: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Add values[m, c] to channel c of voxel keys[m] (merge and load); zero values activate nothing.

    A value that is negative or not finite, or a key outside the grid's [keys_lo, keys_hi), is not
    added: rejected[0] counts the values, rejected[1] the keys (per channel); rejected[2] counts the
    rows with positive mass (a loaded map holds that many voxels unless a key came twice)."""
    dim = ti.static(len(counts.shape) - 1)
    num_class = ti.static(counts.shape[dim])  # values has as many columns (the callers check)
    # One thread per row: the key is read, checked and located once, and the row's channels go to one
    # voxel. (With the channels in a dynamic loop, Vulkan — Taichi 1.7.4, Mesa's lavapipe — lost the
    # adds or the row counts of a few rows.)
    for m in range(keys.shape[0]):
        I = ti.Vector([0] * dim)
        inside = True
        for a in ti.static(range(dim)):
            inside = inside and keys_lo[a] <= keys[m, a] and keys[m, a] < keys_hi[a]
            I[a] = keys[m, a] - key_lo[a]
        at = ti.Vector([0] * dim)  # where a lookup is valid (grid indices are ≥ 0)
        if inside:
            at = I
        J, found = address.locate(at)
        positive = 0
        for c in ti.static(range(num_class)):  # (static: with a dynamic loop here Vulkan lost adds)
            v = values[m, c]
            # not finite: all exponent bits set (read from the bits: fast math may fold NaN comparisons away)
            if (ti.bit_cast(v, ti.i32) & 0x7F800000) == 0x7F800000 or v < 0.0:
                ti.atomic_add(rejected[0], 1)
            elif not inside:
                ti.atomic_add(rejected[1], 1)
            elif v != 0.0:
                positive += 1
                if found:
                    counts[channel_index(J, c)] += v
        if positive > 0:  # the row counts when it has mass (a bad row fails the load anyway)
            ti.atomic_add(rejected[2], 1)
