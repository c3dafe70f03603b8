"""Per-voxel posterior of a count grid: Beta / Dirichlet mean, variance, state and class.

The grid stores the kernel mass each voxel received; priors are added here. The
occupancy probability is 1 − mean of channel 0 (free space), so K = 2 is exactly
the Beta occupancy model (channel 1 = α, channel 0 = β).
"""
import taichi as ti

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
STATE_NAMES = ("free", "occupied", "unknown")

# Columns of the float and integer posterior tables the kernels fill.
PROB, VAR, LABEL_PROB, LABEL_VAR = 0, 1, 2, 3
STATE, LABEL, OBSERVED = 0, 1, 2

Priors = ti.types.ndarray(dtype=ti.f32, ndim=1)  # (K,)
FloatTable = ti.types.ndarray(dtype=ti.f32, ndim=2)  # (M, 4)
IntTable = ti.types.ndarray(dtype=ti.i32, ndim=2)  # (M, 3)


@ti.func
def beta_variance(a, total):
    """Variance of a Dirichlet component with pseudocount a out of total."""
    return a * (total - a) / (total * total * (total + 1.0))


@ti.func
def classify(prob, var, free_thresh, occupied_thresh, var_thresh):
    """FREE, OCCUPIED or UNKNOWN from the occupancy probability and its variance."""
    state = UNKNOWN
    if var < var_thresh:
        if prob < free_thresh:
            state = FREE
        elif prob > occupied_thresh:
            state = OCCUPIED
    return state


@ti.func
def channel_index(I, c):
    """Index (I…, c) of channel c of the voxel at spatial index I (of a field or an ndarray)."""
    dim = ti.static(I.n)
    J = ti.Vector([0] * (dim + 1))
    for a in ti.static(range(dim)):
        J[a] = I[a]
    J[dim] = c
    return J


@ti.func
def prior_of(priors: ti.template(), c):
    """Prior of class c from an ndarray or field, or from a Python tuple of constants (compiled in)."""
    value = ti.cast(0.0, ti.f32)
    if ti.static(isinstance(priors, tuple)):
        for j in ti.static(range(len(priors))):
            if c == j:
                value = priors[j]
    else:
        value = priors[c]
    return value


@ti.func
def voxel_posterior(counts: ti.template(), I, weight, priors: ti.template()):
    """(prob, var, label, label alpha, total alpha, raw mass) of the voxel at field index I.

    priors: anything indexable by class (an ndarray, a field, or a Python tuple of constants);
    weight 0 gives the prior alone (a point outside the grid).
    """
    num_class = counts.shape[ti.static(len(counts.shape) - 1)]
    total = ti.cast(0.0, ti.f32)
    mass = ti.cast(0.0, ti.f32)
    best = 0
    best_alpha = ti.cast(-1.0, ti.f32)
    for c in range(num_class):
        raw = weight * counts[channel_index(I, c)]
        a = raw + prior_of(priors, c)
        mass += raw
        total += a
        if a > best_alpha:
            best_alpha = a
            best = c
    alpha_free = weight * counts[channel_index(I, 0)] + prior_of(priors, 0)
    prob = 1.0 - alpha_free / total
    return prob, beta_variance(alpha_free, total), best, best_alpha, total, mass


@ti.func
def write_posterior(m, counts: ti.template(), I, weight, priors: ti.template(), free_thresh, occupied_thresh,
                    var_thresh, table_f: ti.template(), table_i: ti.template()):
    """Fill row m of the posterior tables for the voxel at field index I, its counts times weight.

    weight 0 gives the prior alone (a point outside the grid); returns the raw mass.
    """
    prob, var, best, best_alpha, total, mass = voxel_posterior(counts, I, weight, priors)
    table_f[m, PROB] = prob
    table_f[m, VAR] = var
    table_f[m, LABEL_PROB] = best_alpha / total
    table_f[m, LABEL_VAR] = beta_variance(best_alpha, total)
    table_i[m, STATE] = classify(prob, var, free_thresh, occupied_thresh, var_thresh)
    table_i[m, LABEL] = best
    table_i[m, OBSERVED] = 1 if mass > 0.0 else 0
    return mass
