"""Passes of the temporal models over a map's voxels, once per scan (tibki/models/ drives them).

D-BKI's scene-flow model keeps a second grid beside the counts, of 3K channels per voxel:
f_k, the flow magnitude of class k; and, filled by scatter_flow_speed within a scan,
S_k = Σ σf·m(d)·|v| over the scan's moving points of class k near the voxel and n_k their number.
- predict_by_flow: α_k ← exp(−f_k²)·α_k where f_k > 0 (the prediction step);
- update_flow: f_k ← γ·v̄_k + (1 − γ)·f_k with v̄_k = S_k / n_k for moving classes, and for the
  others the free-space speed when free space is moving (else 0); then S, n ← 0.
Forgetting and clamping act on the counts alone: temper_counts.
All iterate over the blocks of one grid slot (axis-0 index in [lo, hi)), as kernels/extract.py does.
"""
import taichi as ti

from .extract import _block_voxel, _in_slot
from .address import deposit_near
from .posterior import channel_index
from .scatter import Keys, ball_scatter


@ti.func
def matern32_unit(r):
    """Matérn-3/2 correlation (1 + √3·r)·exp(−√3·r) at r = distance / length scale."""
    q = 1.7320508075688772 * r
    return (1.0 + q) * ti.exp(-q)


@ti.func
def deposit_flow_speed(counts: ti.template(), address: ti.template(), near, lo, I, c, d2, inv_ell,
                       params: ti.template(), speed):
    """D-BKI's flow smoothing at one voxel of a flow grid (3K channels): σf·m(d)·|v| to S_c (channel K + c)
    and 1 to n_c (2K + c); with free space moving, a moving point also depletes free space (S_0, n_0).
    params: (σf, 1 / flow ℓ in voxels, K, free space moving)."""
    num_class = ti.cast(params[2], ti.i32)
    w = params[0] * matern32_unit(ti.sqrt(d2) * params[1]) * speed
    deposit_near(counts, address, near, lo, I, num_class + c, w)
    deposit_near(counts, address, near, lo, I, 2 * num_class + c, 1.0)
    if params[3] > 0.0 and c != 0:  # free space is depleted by every moving point
        deposit_near(counts, address, near, lo, I, num_class, w)
        deposit_near(counts, address, near, lo, I, 2 * num_class, 1.0)


# scatter_flow_speed(flow field, address, points, labels, speeds, key_lo, inv_res, reach in voxels, params)
scatter_flow_speed = ball_scatter(deposit_flow_speed, reads_values=True)


@ti.kernel
def predict_by_flow(counts: ti.template(), counts_address: ti.template(), counts_key_lo: Keys,
                    flow: ti.template(), flow_address: ti.template(), flow_blocks: ti.template(), leaf: ti.template(),
                    lo: ti.i32, hi: ti.i32, flow_key_lo: Keys):
    """α_k ← exp(−f_k²)·α_k for every voxel of the flow grid with f_k > 0 (its counts found by key)."""
    dim = ti.static(len(flow.shape) - 1)
    num_class = ti.static(counts.shape[len(counts.shape) - 1])
    for B in ti.grouped(flow_blocks):
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                J = _block_voxel(B, v, leaf)
                I = flow_address.grid_index(J)
                for a in ti.static(range(dim)):
                    I[a] += flow_key_lo[a] - counts_key_lo[a]
                Jc, found = counts_address.locate(I)
                if found:
                    for k in range(num_class):
                        f = flow[channel_index(J, k)]
                        if f > 0.0:
                            counts[channel_index(Jc, k)] *= ti.exp(-f * f)


@ti.kernel
def update_flow(flow: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32,
                moving: ti.types.ndarray(dtype=ti.i32, ndim=1), free_moving: ti.i32, free_sample: ti.i32,
                gamma: ti.f32):
    """f_k ← γ·v̄_k + (1 − γ)·f_k in every voxel of the flow grid, and the scan's sums cleared."""
    dim = ti.static(len(flow.shape) - 1)
    num_class = ti.static(flow.shape[len(flow.shape) - 1] // 3)
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                J = _block_voxel(B, v, leaf)
                n0 = flow[channel_index(J, 2 * num_class)]
                free_speed = 0.0
                if free_moving != 0 and n0 > 0.0:
                    free_speed = flow[channel_index(J, num_class)] / n0
                for k in range(num_class):
                    speed = free_speed  # static classes take the moving points' speed (0 unless free space moves)
                    if moving[k] != 0 and k != 0:
                        n = flow[channel_index(J, 2 * num_class + k)]
                        speed = flow[channel_index(J, num_class + k)] / n if n > 0.0 else 0.0
                    f = gamma * speed + (1.0 - gamma) * flow[channel_index(J, k)]
                    if k == 0 and free_sample == 0:
                        f = 0.0
                    flow[channel_index(J, k)] = f
                    flow[channel_index(J, num_class + k)] = 0.0
                    flow[channel_index(J, 2 * num_class + k)] = 0.0


@ti.kernel
def read_flow(flow: ti.template(), flow_address: ti.template(), keys: ti.types.ndarray(dtype=ti.i32, ndim=2),
              flow_key_lo: Keys, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
    """out[m, k] = f_k of the voxel at local key keys[m] (0 where the flow grid holds none)."""
    dim = ti.static(len(flow.shape) - 1)
    num_class = ti.static(flow.shape[len(flow.shape) - 1] // 3)
    for m in range(keys.shape[0]):
        I = ti.Vector([0] * dim)
        for a in ti.static(range(dim)):
            I[a] = keys[m, a] - flow_key_lo[a]
        J, found = flow_address.locate(I)
        for k in range(num_class):
            out[m, k] = 0.0
            if found:  # (a conditional expression would read both sides: J is no index when not found)
                out[m, k] = flow[channel_index(J, k)]


@ti.kernel
def temper_counts(counts: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32,
                  factor: ti.f32, max_mass: ti.f32):
    """Every voxel of the slot: counts times factor (forgetting: observed mass decays towards the prior),
    then, when max_mass > 0, scaled down so that their sum is at most max_mass (OctoMap-style clamping)."""
    dim = ti.static(len(counts.shape) - 1)
    num_class = ti.static(counts.shape[len(counts.shape) - 1])
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                J = _block_voxel(B, v, leaf)
                total = 0.0
                for k in range(num_class):
                    total += counts[channel_index(J, k)]
                scale = factor
                if max_mass > 0.0 and total * factor > max_mass:
                    scale = max_mass / total
                if scale != 1.0:
                    for k in range(num_class):
                        counts[channel_index(J, k)] *= scale
