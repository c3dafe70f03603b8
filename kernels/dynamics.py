"""Passes of the temporal models over a map's voxels, once per scan (tibki.dynamics drives them).

D-BKI's scene-flow model keeps a second grid beside the counts, of 3K channels per voxel:
f_k, the flow magnitude of class k; and, filled by scatter.scatter_ball(FLOW_SPEED) within a scan,
S_k = Σ σf·m(d)·|v| over the scan's moving points of class k near the voxel and n_k their number.
- predict_by_flow: α_k ← exp(−f_k²)·α_k where f_k > 0 (the prediction step);
- update_flow: f_k ← γ·v̄_k + (1 − γ)·f_k with v̄_k = S_k / n_k for moving classes, and for the
  others the free-space speed when free space is moving (else 0); then S, n ← 0.
Forgetting and clamping act on the counts alone: scale_counts, clamp_mass.
All iterate over the blocks of one grid slot (axis-0 index in [lo, hi)), as kernels/extract.py does.
"""
import taichi as ti

from .extract import _block_voxel, _in_slot
from .posterior import channel_index
from .scatter import Keys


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
def scale_counts(counts: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32,
                 factor: ti.f32):
    """Every count of the slot times factor (forgetting: observed mass decays towards the prior)."""
    dim = ti.static(len(counts.shape) - 1)
    num_class = ti.static(counts.shape[len(counts.shape) - 1])
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                J = _block_voxel(B, v, leaf)
                for k in range(num_class):
                    counts[channel_index(J, k)] *= factor


@ti.kernel
def clamp_mass(counts: ti.template(), blocks: ti.template(), leaf: ti.template(), lo: ti.i32, hi: ti.i32,
               max_mass: ti.f32):
    """Scale each voxel's counts so that their sum is at most max_mass (OctoMap-style clamping)."""
    dim = ti.static(len(counts.shape) - 1)
    num_class = ti.static(counts.shape[len(counts.shape) - 1])
    for B in ti.grouped(blocks):
        if _in_slot(B, leaf, lo, hi):
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                J = _block_voxel(B, v, leaf)
                total = 0.0
                for k in range(num_class):
                    total += counts[channel_index(J, k)]
                if total > max_mass:
                    scale = max_mass / total
                    for k in range(num_class):
                        counts[channel_index(J, k)] *= scale
