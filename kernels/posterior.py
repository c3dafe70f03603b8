"""Per-voxel posterior of a count grid: Beta / Dirichlet mean, variance, state and class.

The grid stores the kernel mass each voxel received; priors are added here. The
occupancy probability is 1 − mean of channel 0 (free space), so K = 2 is exactly
the Beta occupancy model (channel 1 = α, channel 0 = β).

The state rule is one small vector (rule, free_thresh, occupied_thresh, var_thresh), an
ndarray for host kernels or a tuple of constants compiled into a MapView:
- THRESHOLDS (BGKOctoMap): OCCUPIED when p > occupied_thresh and var < var_thresh, FREE when
  p < free_thresh and var < var_thresh, else UNKNOWN (p and var of the occupancy marginal).
- LARGEST_ALPHA (semantic BKI's `Semantics::update`): FREE when the class of largest α is 0
  (free space), else OCCUPIED; UNKNOWN where the voxel received no mass or the variance of
  that class's Dirichlet component is not below var_thresh (the original reads no threshold;
  the default var_thresh of 1 never binds, a component's variance is at most 1/4).
"""
import taichi as ti

from .states import FREE, FREE_THRESH, LARGEST_ALPHA, OCCUPIED, OCCUPIED_THRESH, RULE, UNKNOWN, VAR_THRESH

# Columns of the float and integer posterior tables the kernels fill.
PROB, VAR, LABEL_PROB, LABEL_VAR = 0, 1, 2, 3
STATE, LABEL, OBSERVED = 0, 1, 2

Priors = ti.types.ndarray(dtype=ti.f32, ndim=1)  # (K,)
FloatTable = ti.types.ndarray(dtype=ti.f32, ndim=2)  # (M, 4)
IntTable = ti.types.ndarray(dtype=ti.i32, ndim=2)  # (M, 3)
StateRule = ti.types.ndarray(dtype=ti.f32, ndim=1)  # (4,): rule, free_thresh, occupied_thresh, var_thresh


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
def entry(values: ti.template(), c):
    """values[c] of an ndarray or field, or of a Python tuple of constants (compiled in)."""
    value = ti.cast(0.0, ti.f32)
    if ti.static(isinstance(values, tuple)):
        for j in ti.static(range(len(values))):
            if c == j:
                value = values[j]
    else:
        value = values[c]
    return value


@ti.func
def voxel_state(rule: ti.template(), prob, var, best, best_var, mass):
    """FREE, OCCUPIED or UNKNOWN of a voxel by the state-rule vector `rule` (see the module doc)."""
    state = UNKNOWN
    if ti.cast(entry(rule, RULE), ti.i32) == LARGEST_ALPHA:
        if mass > 0.0 and best_var < entry(rule, VAR_THRESH):
            state = FREE if best == 0 else OCCUPIED
    else:
        state = classify(prob, var, entry(rule, FREE_THRESH), entry(rule, OCCUPIED_THRESH), entry(rule, VAR_THRESH))
    return state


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
        a = raw + entry(priors, c)
        mass += raw
        total += a
        if a > best_alpha:
            best_alpha = a
            best = c
    alpha_free = weight * counts[channel_index(I, 0)] + entry(priors, 0)
    prob = 1.0 - alpha_free / total
    return prob, beta_variance(alpha_free, total), best, best_alpha, total, mass


@ti.func
def write_posterior(m, counts: ti.template(), I, weight, priors: ti.template(), rule: ti.template(),
                    table_f: ti.template(), table_i: ti.template()):
    """Fill row m of the posterior tables for the voxel at field index I, its counts times weight.

    weight 0 gives the prior alone (a point outside the grid); rule: a state-rule vector;
    returns the raw mass.
    """
    prob, var, best, best_alpha, total, mass = voxel_posterior(counts, I, weight, priors)
    best_var = beta_variance(best_alpha, total)
    table_f[m, PROB] = prob
    table_f[m, VAR] = var
    table_f[m, LABEL_PROB] = best_alpha / total
    table_f[m, LABEL_VAR] = best_var
    table_i[m, STATE] = voxel_state(rule, prob, var, best, best_var, mass)
    table_i[m, LABEL] = best
    table_i[m, OBSERVED] = 1 if mass > 0.0 else 0
    return mass
