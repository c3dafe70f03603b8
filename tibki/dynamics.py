"""A map's temporal models, run around each scan's update: D-BKI's scene flow, forgetting, clamping.

Per scan, in this order (BKIMap.insert_scan):
1. predict(time): forgetting scales every count by 2^(−Δ / forget_half_life) (Δ = one scan, or the
   seconds since the last scan); the flow model decays α_k by exp(−f_k²) wherever f_k > 0;
2. the scan's training points are scattered, with (propagate) the last scan's moving points at x + v;
3. update_flow(training): the moving points' speeds are smoothed into the flow grid (Matérn-3/2
   within flow_reach), each voxel's flow becomes γ·v̄ + (1 − γ)·f, and this scan's moving points,
   moved by their flow, wait for the next scan; then clamp() caps each voxel's mass at max_mass.

Where this departs from D-BKI's code (src/mapping/bkioctomap.cpp, bki.h, bkioctree_node.cpp) and why:
- the flow kernel sums over every moving point within flow_reach, not over a block and its face
  neighbours, and v̄_k divides by the number of class-k points that reach the voxel, where D-BKI
  divides by all training points of the block's neighbourhood (a count that depends on where the
  block boundaries fall, and that free samples dilute);
- the prediction applies to every voxel with flow before each scan, and every such voxel's flow
  relaxes by (1 − γ) each scan; D-BKI decays only the blocks it updates or that held moving points
  in the previous scan, and leaves other voxels' flow as it was;
- static classes take the free-space speed once (D-BKI adds the running free-space sum again for
  each neighbouring block, counting it up to seven times);
- free-space speed uses the same Matérn kernel as the moving classes (D-BKI: a sparse kernel of
  length 2·resolution and σ0 = 1000);
- decay acts on the observed mass only: the prior stays (D-BKI decays its prior-initialised ms too);
- propagation runs (D-BKI's `prop` flag is never set, so its code adds none): the moved points add
  the map's own kernel mass one scan later, as D-BKI's update would, and their speed goes into that
  scan's flow, so that predicted mass where the object does not show up decays like any other;
  `propagate: false` gives D-BKI's code.
"""
import warnings

import numpy as np
import taichi as ti

from .errors import InputWarning, ScanError
from .kernels import dynamics as dynamics_kernels
from .kernels import scatter as scatter_kernels
from .kernels.grid import release_grid
from .kernels.hashed import blocks_touched, unique_blocks
from .kernels.storage import make_grid
from .runtime import budget_hint, grid_budget

# A scan time at most this many seconds before the last scan's is taken as 0 s elapsed (with a
# warning); one further back is refused: scans out of order, not clock jitter.
TIME_JITTER_S = 1.0


class TemporalModel:
    """What a temporal map keeps between scans: its flow grid (when spatiotemporal), the moving points
    waiting to be propagated, and the time of its last scan."""

    def __init__(self, config, layout, n_vox, key_lo, at_least):
        self.config = config
        self.dim, self.num_class = config.dim, config.num_class
        self.flow_grid = None
        if config.spatiotemporal:
            try:
                self.flow_grid = make_grid(layout, self.dim, n_vox, key_lo, 3 * self.num_class, ti.f32,
                                           at_least=at_least, pool_blocks=config.pool_blocks, budget=grid_budget())
            except (ValueError, RuntimeError) as exc:
                raise type(exc)(budget_hint(exc)) from None
        moving = np.zeros(self.num_class, np.int32)
        moving[list(config.moving_classes or [])] = 1
        self.moving = moving
        self.pending = None  # (points, labels, flow) of the last scan's moving points at x + v
        self.last_time = None
        self.steps_back = 0  # scans whose time was a little before the last scan's (see forget_factor)

    def destroy(self) -> None:
        """Give the flow grid back."""
        if self.flow_grid is not None:
            release_grid(self.flow_grid)
            self.flow_grid = None

    # --- the prediction step -----------------------------------------------------------
    def forget_factor(self, time) -> float:
        """The factor forgetting scales the counts by before this scan (1 when forgetting is off);
        ScanError for a time that is not finite, missing where needed, or before the last scan's."""
        cfg = self.config
        if time is not None and not np.isfinite(time):
            raise ScanError(f"time must be a finite number of seconds, got {time}")
        if cfg.forget_half_life <= 0:
            return 1.0
        if cfg.forget_unit == "scans":
            return 0.5 ** (1.0 / cfg.forget_half_life)
        if time is None:
            raise ScanError("this map forgets per second (forget_unit 'seconds'): give insert_scan(..., time=) in "
                            "seconds")
        if self.last_time is None:
            return 1.0
        elapsed = float(time) - self.last_time
        if elapsed < -TIME_JITTER_S:
            raise ScanError(f"scan time {time} s is {-elapsed:.3g} s before the last scan's ({self.last_time} s): "
                            f"scans must come in time order (steps back of up to {TIME_JITTER_S} s are taken as 0 s)")
        if elapsed < 0:
            self._step_back(time)
            return 1.0
        return 0.5 ** (elapsed / cfg.forget_half_life)

    def _step_back(self, time) -> None:
        # Real logs jitter: the Intel CARMEN log has a record 0.11 s before the one ahead of it. Such
        # a scan forgets nothing, and the clock stays at the latest time (a warning, the first time).
        self.steps_back += 1
        if self.steps_back == 1:
            warnings.warn(InputWarning(f"scan time {time} s is {self.last_time - float(time):.3g} s before the "
                                       f"last scan's ({self.last_time} s): taken as 0 s elapsed; later steps back "
                                       f"are counted (steps_back) without a warning"), stacklevel=4)

    def predict(self, counts_grid, counts_key_lo, time) -> None:
        """Forgetting and the flow decay, before the scan's mass goes in; a bad time raises first."""
        factor = self.forget_factor(time)
        if time is not None:  # the clock never runs back (see forget_factor)
            self.last_time = float(time) if self.last_time is None else max(self.last_time, float(time))
        g = counts_grid
        if factor < 1.0:
            dynamics_kernels.temper_counts(g.field, g.blocks, g.leaf, g.index_lo, g.index_hi, np.float32(factor),
                                           np.float32(0.0))
        f = self.flow_grid
        if f is not None:
            dynamics_kernels.predict_by_flow(g.field, g.address, counts_key_lo, f.field, f.address, f.blocks, f.leaf,
                                             f.index_lo, f.index_hi, f.field_key_lo)

    # --- after the update ------------------------------------------------------------------
    def moving_points(self, training):
        """(points, labels, flow) of the training set's points of moving classes ≥ 1 (free samples never move)."""
        if self.flow_grid is None or training.flow is None or len(training.points) == 0:
            return None
        moving = (training.labels > 0) & (self.moving[training.labels] != 0)
        if not moving.any():
            return None
        return (np.ascontiguousarray(training.points[moving]), np.ascontiguousarray(training.labels[moving]),
                np.ascontiguousarray(training.flow[moving]))

    def update_flow(self, training, propagated, inv_res: float, resolution: float, reserve, inside) -> None:
        """Smooth this scan's moving speeds into the flow grid, relax every voxel's flow, and keep the
        moving points at x + v for the next scan's propagation (those that stay inside the map).

        propagated: the last scan's points this scan added at x + v (points, labels, flow), or None;
        their speeds count too, so that the mass they placed decays like observed mass unless the
        object is seen there."""
        cfg, f = self.config, self.flow_grid
        if f is None:
            return
        observed = self.moving_points(training)
        parts = [part for part in (observed, propagated) if part is not None]
        if parts:
            points, labels, flow = (np.ascontiguousarray(np.concatenate(column)) for column in zip(*parts))
            # a flow ball wider than ℓ must stay inside the grid too (the moving points are inside for ℓ)
            keep = inside(points, max(cfg.flow_reach_m, cfg.ell))
            if keep.any():
                points, labels = np.ascontiguousarray(points[keep]), np.ascontiguousarray(labels[keep])
                speeds = np.linalg.norm(flow[keep].astype(np.float64), axis=1).astype(np.float32)
                reach = cfg.flow_reach_m / resolution
                reserve(lambda lo, leaf: blocks_touched(points, inv_res, lo, reach, leaf, f.shape), f)
                free_moving = 1.0 if self.moving[0] else 0.0
                params = np.array([cfg.flow_sf2, resolution / cfg.flow_ell, self.num_class, free_moving], np.float32)
                scatter_kernels.scatter_ball(f.field, f.address, points, labels, speeds, f.field_key_lo, inv_res,
                                             np.float32(reach), params, scatter_kernels.FLOW_SPEED)
        self.pending = None
        if cfg.propagate and observed is not None:  # only what was seen moves on, not what was predicted
            points, labels, flow = observed
            ahead = (points.astype(np.float64) + flow).astype(np.float32)
            keep = inside(ahead)
            if keep.any():
                self.pending = (np.ascontiguousarray(ahead[keep]), labels[keep], np.ascontiguousarray(flow[keep]))
        dynamics_kernels.update_flow(f.field, f.blocks, f.leaf, f.index_lo, f.index_hi, self.moving,
                                     int(self.moving[0]), int(cfg.free_sample), np.float32(cfg.flow_gamma))

    def clamp(self, counts_grid) -> None:
        """OctoMap-style clamping of each voxel's observed mass, when max_mass is set."""
        if self.config.max_mass > 0:
            g = counts_grid
            dynamics_kernels.temper_counts(g.field, g.blocks, g.leaf, g.index_lo, g.index_hi, np.float32(1.0),
                                           np.float32(self.config.max_mass))

    def take_pending(self):
        """The last scan's moving points at x + v (points, labels, flow), or None; they are used once."""
        pending, self.pending = self.pending, None
        return pending

    def state(self, origin_key) -> dict:
        """What a map file keeps of this model, named arrays: the flow of every voxel that has some (world
        keys), the moving points waiting to be propagated (local frame) and the last scan's time."""
        state = {"temporal_last_time": np.array(np.nan if self.last_time is None else self.last_time)}
        if self.flow_grid is not None:
            f = self.flow_grid
            keys, values, _, _ = f.compact(f.field_key_lo)
            state["temporal_flow_keys"] = keys + origin_key.astype(np.int32)
            state["temporal_flow"] = values[:, :self.num_class]  # (the scan sums are 0 between scans)
        if self.pending is not None:
            (state["temporal_pending_points"], state["temporal_pending_labels"],
             state["temporal_pending_flow"]) = self.pending
        return state

    def restore(self, arrays: dict, origin_key, reserve) -> None:
        """Take back what state() gave (arrays as read from a map file)."""
        last = arrays.get("temporal_last_time")
        self.last_time = None if last is None or not np.isfinite(float(last)) else float(last)
        if "temporal_pending_points" in arrays:
            self.pending = (np.ascontiguousarray(arrays["temporal_pending_points"], np.float32),
                            np.ascontiguousarray(arrays["temporal_pending_labels"], np.int32),
                            np.ascontiguousarray(arrays["temporal_pending_flow"], np.float32))
        keys = arrays.get("temporal_flow_keys")
        if self.flow_grid is not None and keys is not None and len(keys):
            f = self.flow_grid
            local = np.ascontiguousarray(np.asarray(keys, np.int64) - origin_key, np.int32)
            values = np.zeros((len(local), 3 * self.num_class), np.float32)
            values[:, :self.num_class] = arrays["temporal_flow"]
            reserve(lambda lo, leaf: unique_blocks((local - lo) // leaf), f)
            rejected = np.zeros(3, np.int32)
            lo = np.asarray(f.key_lo, np.int32)
            scatter_kernels.add_voxel_counts(f.field, f.address, local, values, f.field_key_lo, lo,
                                             lo + np.array(f.shape, np.int32), rejected)
            if rejected[:2].any():
                raise ScanError(f"the stored flow holds {int(rejected[0])} bad value(s) and {int(rejected[1])} "
                                f"key(s) outside the map")

    def flow_at(self, local_keys: np.ndarray) -> np.ndarray:
        """(M, K) flow magnitudes of the voxels at local keys (M, dim)."""
        out = np.zeros((len(local_keys), self.num_class), np.float32)
        if self.flow_grid is not None and len(local_keys):
            f = self.flow_grid
            dynamics_kernels.read_flow(f.field, f.address, np.ascontiguousarray(local_keys, np.int32),
                                       f.field_key_lo, out)
        return out
