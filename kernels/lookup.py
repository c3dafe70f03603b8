"""Voxel lookups at points: the index of a point's voxel, and its posterior (prior outside the grid)."""
import taichi as ti

from .posterior import beta_variance, voxel_posterior, voxel_state


@ti.func
def voxel_index(p, inv_res, key_lo: ti.template(), bounds_lo: ti.template(), bounds_hi: ti.template()):
    """(grid index of the voxel holding point p, whether it lies within [bounds_lo, bounds_hi)).

    The key is floor(p / resolution) computed in float64, as the host computes keys."""
    dim = ti.static(p.n)
    I = ti.Vector([0] * dim)
    inside = True
    for a in ti.static(range(dim)):
        I[a] = ti.cast(ti.floor(ti.cast(p[a], ti.f64) * inv_res), ti.i32) - key_lo[a]
        if I[a] < bounds_lo[a] or I[a] >= bounds_hi[a]:
            inside = False
    return I, inside


@ti.func
def stored_voxel(address: ti.template(), I, inside, bounds_lo: ti.template()):
    """(field index, weight) of the voxel at grid index I: weight 0 and a valid stand-in index
    (bounds_lo) when it lies outside the grid or holds no storage, so that it reads as the prior."""
    dim = ti.static(I.n)
    J = I
    weight = 0.0
    if inside:
        located, found = address.locate(I)
        if found:
            J = located
            weight = 1.0
    if weight == 0.0:
        for a in ti.static(range(dim)):
            J[a] = bounds_lo[a]
    return J, weight


@ti.func
def index_posterior(counts: ti.template(), address: ti.template(), I, inside, bounds_lo: ti.template(),
                    priors: ti.template(), rule: ti.template()):
    """(prob, var, state, label, observed) of the voxel at grid index I; the prior when not inside.

    rule: a state-rule vector (kernels.posterior)."""
    J, weight = stored_voxel(address, I, inside, bounds_lo)
    prob, var, label, label_alpha, total, mass = voxel_posterior(counts, J, weight, priors)
    state = voxel_state(rule, prob, var, label, beta_variance(label_alpha, total), mass)
    return prob, var, state, label, mass > 0.0
