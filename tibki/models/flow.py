"""D-BKI's scene-flow model (Unnikrishnan et al., 2021): each voxel keeps a flow magnitude f_k per
class in a grid of its own (3K channels: f, and a scan's sums S and counts n; kernels/dynamics.py).
1. before the scan, α_k decays by exp(−f_k²) wherever f_k > 0 (the prediction);
2. with `propagate`, the last scan's moving points, moved by their flow, join this scan's scatter;
3. after it, the moving points' speeds are smoothed into the flow grid (Matérn-3/2 within
   flow_reach), each voxel's flow becomes γ·v̄ + (1 − γ)·f, and this scan's moving points, moved by
   their flow, wait for the next scan.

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
import numpy as np

from ..core.errors import ScanError
from ..kernels import dynamics as dynamics_kernels
from ..kernels import scatter as scatter_kernels
from ..kernels.grid import release_grid
from ..kernels.hashed import blocks_touched, unique_blocks
from .base import MapModel


class SceneFlow(MapModel):
    """The flow grid, the prediction by flow, and the moving points waiting to be propagated."""

    inputs = frozenset({"flow"})
    merges = False

    @classmethod
    def enabled(cls, config) -> bool:
        """On for spatiotemporal maps."""
        return bool(config.spatiotemporal)

    def __init__(self, config, host):
        super().__init__(config, host)
        self.num_class = config.num_class
        self.flow_grid = host.new_grid(3 * self.num_class)
        moving = np.zeros(self.num_class, np.int32)
        moving[list(config.moving_classes or [])] = 1
        self.moving = moving
        self.pending = None  # (points, labels, flow) of the last scan's moving points at x + v
        self._propagated = None  # what added_training gave this scan

    def destroy(self) -> None:
        """Give the flow grid back."""
        if self.flow_grid is not None:
            release_grid(self.flow_grid)
            self.flow_grid = None

    def before_scan(self, time) -> None:
        """α_k ← exp(−f_k²)·α_k wherever the flow grid holds f_k > 0."""
        g, f = self.host.counts_grid, self.flow_grid
        dynamics_kernels.predict_by_flow(g.field, g.address, self.host.counts_key_lo, f.field, f.address, f.blocks,
                                         f.leaf, f.index_lo, f.index_hi, f.field_key_lo)

    def added_training(self):
        """The last scan's moving points where their flow took them (used once), or None."""
        self._propagated, self.pending = self.pending, None
        return None if self._propagated is None else self._propagated[:2]

    def moving_points(self, training):
        """(points, labels, flow) of the training set's points of moving classes ≥ 1 (free samples never move)."""
        if training.flow is None or len(training.points) == 0:
            return None
        moving = (training.labels > 0) & (self.moving[training.labels] != 0)
        if not moving.any():
            return None
        return (np.ascontiguousarray(training.points[moving]), np.ascontiguousarray(training.labels[moving]),
                np.ascontiguousarray(training.flow[moving]))

    def after_scatter(self, training) -> None:
        """Smooth this scan's moving speeds (and those of the points propagated into it, so that the
        mass they placed decays like observed mass unless the object is seen there) into the flow
        grid, relax every voxel's flow, and keep the moving points at x + v for the next scan (those
        that stay inside the map)."""
        cfg, f, host = self.config, self.flow_grid, self.host
        observed = self.moving_points(training)
        parts = [part for part in (observed, self._propagated) if part is not None]
        self._propagated = None
        if parts:
            points, labels, flow = (np.ascontiguousarray(np.concatenate(column)) for column in zip(*parts))
            # a flow ball wider than ℓ must stay inside the grid too (the moving points are inside for ℓ)
            keep = host.inside(points, max(cfg.flow_reach_m, cfg.ell))
            if keep.any():
                points, labels = np.ascontiguousarray(points[keep]), np.ascontiguousarray(labels[keep])
                speeds = np.linalg.norm(flow[keep].astype(np.float64), axis=1).astype(np.float32)
                resolution = host.resolution
                inv_res = 1.0 / resolution
                reach = cfg.flow_reach_m / resolution
                host.reserve(lambda lo, leaf: blocks_touched(points, inv_res, lo, reach, leaf, f.shape), f)
                free_moving = 1.0 if self.moving[0] else 0.0
                params = np.array([cfg.flow_sf2, resolution / cfg.flow_ell, self.num_class, free_moving], np.float32)
                dynamics_kernels.scatter_flow_speed(f.field, f.address, points, labels, speeds, f.field_key_lo,
                                                    inv_res, np.float32(reach), params)
        if cfg.propagate and observed is not None:  # only what was seen moves on, not what was predicted
            points, labels, flow = observed
            ahead = (points.astype(np.float64) + flow).astype(np.float32)
            keep = host.inside(ahead)
            if keep.any():
                self.pending = (np.ascontiguousarray(ahead[keep]), labels[keep], np.ascontiguousarray(flow[keep]))
        dynamics_kernels.update_flow(f.field, f.blocks, f.leaf, f.index_lo, f.index_hi, self.moving,
                                     int(self.moving[0]), int(cfg.free_sample), np.float32(cfg.flow_gamma))

    def state(self) -> dict:
        """The flow of every voxel that has some (world keys) and the moving points waiting to be
        propagated (local frame)."""
        f = self.flow_grid
        keys, values, _, _ = f.compact(f.field_key_lo)
        state = {"temporal_flow_keys": keys + self.host.origin_key.astype(np.int32),
                 "temporal_flow": values[:, :self.num_class]}  # (the scan sums are 0 between scans)
        if self.pending is not None:
            (state["temporal_pending_points"], state["temporal_pending_labels"],
             state["temporal_pending_flow"]) = self.pending
        return state

    def restore(self, arrays: dict) -> None:
        """Take back what state() gave."""
        if "temporal_pending_points" in arrays:
            self.pending = (np.ascontiguousarray(arrays["temporal_pending_points"], np.float32),
                            np.ascontiguousarray(arrays["temporal_pending_labels"], np.int32),
                            np.ascontiguousarray(arrays["temporal_pending_flow"], np.float32))
        keys = arrays.get("temporal_flow_keys")
        if keys is not None and len(keys):
            f = self.flow_grid
            local = np.ascontiguousarray(np.asarray(keys, np.int64) - self.host.origin_key, np.int32)
            values = np.zeros((len(local), 3 * self.num_class), np.float32)
            values[:, :self.num_class] = arrays["temporal_flow"]
            self.host.reserve(lambda lo, leaf: unique_blocks((local - lo) // leaf), f)
            rejected = np.zeros(3, np.int32)
            lo = np.asarray(f.key_lo, np.int32)
            scatter_kernels.add_voxel_counts(f.field, f.address, local, values, f.field_key_lo, lo,
                                             lo + np.array(f.shape, np.int32), rejected)
            if rejected[:2].any():
                raise ScanError(f"the stored flow holds {int(rejected[0])} bad value(s) and {int(rejected[1])} "
                                f"key(s) outside the map")

    def voxel_flow(self, local_keys: np.ndarray) -> np.ndarray:
        """(M, K) flow magnitudes of the voxels at local keys (M, dim)."""
        out = np.zeros((len(local_keys), self.num_class), np.float32)
        if len(local_keys):
            f = self.flow_grid
            dynamics_kernels.read_flow(f.field, f.address, np.ascontiguousarray(local_keys, np.int32),
                                       f.field_key_lo, out)
        return out
