"""Scatter kernels: every training point adds k(d)·y to the voxels within ℓ.

Parallel over training points; each point visits only the voxels of its ℓ-ball
(per-row index ranges, ~33 voxels for ℓ = 2 voxels instead of 125 candidates) and
adds its mass with one atomic per voxel. Per-point set-up runs in f64 so that the
distance arithmetic, done in voxel units relative to the point's own voxel, keeps
f32 precision far from the origin.
"""
import taichi as ti

from .address import deposit, deposit_near
from .sparse_kernel import sparse_kernel_unit

Points = ti.types.ndarray(dtype=ti.f32, ndim=2)  # (N, dim)
Labels = ti.types.ndarray(dtype=ti.i32, ndim=1)  # (N,)
Keys = ti.types.ndarray(dtype=ti.i32, ndim=1)  # (dim,)


@ti.func
def _cell_and_fraction(x, inv_res):
    q = ti.cast(x, ti.f64) * inv_res
    cell = ti.cast(ti.floor(q), ti.i32)
    return cell, ti.cast(q - cell, ti.f32)


@ti.func
def _row_range(frac, radius):
    """Offsets o with |o + 0.5 − frac| ≤ radius, as [first, last]."""
    return ti.cast(ti.ceil(frac - 0.5 - radius), ti.i32), ti.cast(ti.floor(frac - 0.5 + radius), ti.i32)


@ti.func
def _ball_corner(x, y, z, dim: ti.template()):
    """The lowest voxel of a point's ℓ-ball on every axis (what the address caches per point)."""
    return ti.Vector([x, y, z][:dim])


@ti.kernel
def scatter_sparse(counts: ti.template(), address: ti.template(), points: Points, labels: Labels, key_lo: Keys,
                   inv_res: ti.f64, ell_vox: ti.f32, sf2: ti.f32):
    """Add σ0·k(d) to channel labels[n] of every voxel whose centre is within ℓ of points[n].

    ell_vox is ℓ in voxels (ℓ / resolution); address locates a voxel's counts (kernels/address.py).
    """
    dim = ti.static(len(counts.shape) - 1)
    ell2 = ell_vox * ell_vox
    inv_ell = 1.0 / ell_vox
    for n in range(points.shape[0]):
        c = labels[n]
        ix, fx = _cell_and_fraction(points[n, 0], inv_res)
        iy, fy = _cell_and_fraction(points[n, 1], inv_res)
        ix -= key_lo[0]
        iy -= key_lo[1]
        iz, fz = 0, ti.cast(0.0, ti.f32)
        if ti.static(dim == 3):
            iz, fz = _cell_and_fraction(points[n, 2], inv_res)
            iz -= key_lo[2]
        x0, x1 = _row_range(fx, ell_vox)
        lo = _ball_corner(ix + x0, iy + _row_range(fy, ell_vox)[0], iz + _row_range(fz, ell_vox)[0], dim)
        near = address.near(lo)
        for oi in range(x0, x1 + 1):
            dx = oi + 0.5 - fx
            ry2 = ell2 - dx * dx
            if ry2 > 0.0:
                y0, y1 = _row_range(fy, ti.sqrt(ry2))
                for oj in range(y0, y1 + 1):
                    dy = oj + 0.5 - fy
                    if ti.static(dim == 2):
                        d2 = dx * dx + dy * dy
                        if d2 < ell2:
                            w = sf2 * sparse_kernel_unit(1.0 - ti.sqrt(d2) * inv_ell)
                            if w > 0.0:
                                deposit_near(counts, address, near, lo, ti.Vector([ix + oi, iy + oj]), c, w)
                    else:
                        rz2 = ry2 - dy * dy
                        if rz2 > 0.0:
                            z0, z1 = _row_range(fz, ti.sqrt(rz2))
                            for ok in range(z0, z1 + 1):
                                dz = ok + 0.5 - fz
                                d2 = dx * dx + dy * dy + dz * dz
                                if d2 < ell2:
                                    w = sf2 * sparse_kernel_unit(1.0 - ti.sqrt(d2) * inv_ell)
                                    if w > 0.0:
                                        deposit_near(counts, address, near, lo,
                                                     ti.Vector([ix + oi, iy + oj, iz + ok]), c, w)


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
                     values: ti.types.ndarray(dtype=ti.f32, ndim=2), key_lo: Keys):
    """Add values[m, c] to channel c of voxel keys[m] (merge and load); zero values activate nothing."""
    dim = ti.static(len(counts.shape) - 1)
    for m, c in ti.ndrange(keys.shape[0], values.shape[1]):
        v = values[m, c]
        if v != 0.0:
            I = ti.Vector([0] * dim)
            for a in ti.static(range(dim)):
                I[a] = keys[m, a] - key_lo[a]
            deposit(counts, address, I, c, v)
