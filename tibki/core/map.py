"""BKIMap: a Bayesian kernel inference map on a Taichi sparse grid.

Occupancy (num_class = 2: Beta) and semantic (Dirichlet over K classes, 0 = free) maps,
2-D or 3-D, with the sparse kernel or the counting sensor model. The map owns its
SNode trees (FieldsBuilder) and frees them on destroy().
"""
import warnings
import weakref

import numpy as np
import taichi as ti

from .config import DEFAULT_EXTENT_AT_0_1, MapConfig
from .errors import ExtentError, InputWarning, ScanError
from ..kernels import continuous as continuous_kernels
from ..kernels import extract as extract_kernels
from ..kernels import scatter as scatter_kernels
from ..kernels.binned_scatter import BinnedScatter
from ..kernels.grid import PoolFullError, release_grid
from ..kernels.pointer_memory import PointerMemoryError
from ..kernels.hashed import blocks_in_box, blocks_touched, column_bounds, unique_blocks
from ..kernels.storage import HashedPool, default_layout, layout_named, make_grid
from ..models import MapModels
from .runtime import budget_hint, cpu_threads, grid_budget, require_taichi, running_arch
from .scan_input import apply_pose, as_flow, as_labels, as_origin, as_points
from .training import InternalKernelError, ScanStats, TrainingBuilder, TrainingSet
from .voxels import Posterior, VoxelTable

OUT_OF_EXTENT = ("raise", "drop")
# The map origin is map_center rounded to a whole number of this many voxels per axis: grid keys
# stay integral, and down-sampling cells stay aligned with the world's wherever ds_resolution
# divides this many voxels (as in every original config).
ORIGIN_SNAP_VOXELS = 1024


def check_out_of_extent(policy: str) -> None:
    """Raise ValueError unless policy is "raise" or "drop"."""
    if policy not in OUT_OF_EXTENT:
        raise ValueError(f"out_of_extent must be one of {OUT_OF_EXTENT}, got {policy!r}")


class BKIMap:
    """A continuous occupancy or semantic map by Bayesian kernel inference.

    Create it after ti.init (or tibki.init); several maps can coexist. Example::

        tibki.init("cpu")
        m = tibki.BKIMap(tibki.MapConfig(resolution=0.1, ell=0.2))
        m.insert_scan(points, origin=(0, 0, 1))
        table = m.extract()          # every observed voxel
        m.destroy()
    """

    def __init__(self, config: MapConfig = None, **overrides):
        require_taichi()
        config = config or MapConfig()
        self.config = config.replace(**overrides) if overrides else config
        cfg = self.config
        self.dim, self.num_class = cfg.dim, cfg.num_class
        self.resolution = float(cfg.resolution)
        self._inv_res = 1.0 / self.resolution
        extent, center = np.array(cfg.extent_m), np.array(cfg.center_m, dtype=np.float64)
        n_vox = np.ceil(extent / self.resolution).astype(np.int64)
        # Far from the world origin (a UTM northing is ~5·10⁶ m) float32 cannot hold coordinates to
        # a voxel: the map works in coordinates relative to a float64 origin near map_center, which
        # is subtracted in float64 before anything becomes float32. Keys the map reports are world
        # keys, floor(x / resolution) = local key + origin_key.
        self._origin_key = (np.round(center / self.resolution / ORIGIN_SNAP_VOXELS).astype(np.int64)
                            * ORIGIN_SNAP_VOXELS)
        self.origin_m = self._origin_key * self.resolution
        key_lo = np.floor((center - self.origin_m) / self.resolution).astype(np.int64) - n_vox // 2
        if np.any(np.abs(key_lo + self._origin_key) + 2 * n_vox >= 2 ** 31 - 1):
            raise ExtentError(f"extent {extent.tolist()} m at resolution {self.resolution} m needs voxel keys "
                              f"beyond int32; use a coarser resolution or a smaller extent")
        default_voxels = np.ceil(np.array(DEFAULT_EXTENT_AT_0_1[self.dim]) / 0.1).astype(np.int64)
        layout = default_layout() if cfg.layout == "auto" else layout_named(cfg.layout)
        try:
            self._grid = make_grid(layout, self.dim, n_vox, key_lo, self.num_class, ti.f32, at_least=default_voxels,
                                   pool_blocks=cfg.pool_blocks, budget=grid_budget())
        except ValueError as exc:
            raise ExtentError(budget_hint(exc)) from None
        except RuntimeError as exc:
            raise RuntimeError(budget_hint(exc)) from None
        self.layout = self._grid.layout  # its name (kernels/storage.py's LAYOUTS)
        self._key_lo = self._grid.key_lo  # local keys, as the kernels see them
        self._field_key_lo = self._grid.field_key_lo  # what kernels index the shared field with (local keys)
        local_lo = self._key_lo * self.resolution
        local_hi = (self._key_lo + np.array(self._grid.shape)) * self.resolution
        self.lo_m, self.hi_m = local_lo + self.origin_m, local_hi + self.origin_m  # world metres
        margin = cfg.ell + self.resolution  # a training point's ℓ-ball stays inside the grid
        self._inner_lo, self._inner_hi = local_lo + margin, local_hi - margin  # local metres
        self._priors = np.asarray(cfg.class_priors, np.float32)
        self._state_rule = np.asarray(cfg.state_rule_vector(), np.float32)
        self._builder = TrainingBuilder(cfg)
        self._binned = BinnedScatter() if running_arch() == "cpu" else None  # the CPU's update (kernels/binned_scatter.py)
        self._models = MapModels.none()
        self._model_grid_request = (layout, n_vox, key_lo, default_voxels)  # what a model's own grid covers
        try:
            self._models = MapModels(self, cfg)  # forgetting, scene flow, clamping: those cfg enables
        except ValueError as exc:
            self._release()
            raise ExtentError(str(exc)) from None
        except BaseException:
            self._release()
            raise
        self._training = []  # kept (points, labels) when config.keep_training
        self._bins = None
        self._views = weakref.WeakSet()  # a hashed pool must not move under their kernels
        self.scans_inserted = 0
        self.training_inserted = 0

    # --- life cycle ---------------------------------------------------------------
    def destroy(self) -> None:
        """Free the map's Taichi fields; the map cannot be used afterwards.

        The SNode tree is kept for the next map of the same geometry (Taichi never returns sparse
        memory to the OS, and building many trees is unsafe in Taichi 1.7.4), its slot cleared for
        that map (at once, or before the tree next serves a map once kernels/grid.defer_clears ran).
        """
        self._release()

    def _release(self) -> None:
        if getattr(self, "_models", None) is not None:
            self._models.destroy()
        if self._grid is not None:
            release_grid(self._grid)
            self._grid = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.destroy()

    @property
    def counts(self) -> ti.Field:
        """The scalar count field (shared by maps of this kind), indexed (voxel key − field_key_lo …, class).

        The hashed layout has no such field (its blocks sit in a pool): read it through view()."""
        self._require_alive()
        if not self._grid.indexed_by_key:
            raise ValueError(f"a {self.layout}-layout map has no field indexed by voxel key; use map.view() in kernels")
        return self._grid.field

    @property
    def storage(self):
        """The map's storage (kernels.storage: PointerGrid, DenseWindow or HashedPool): its field, the
        address kernels locate voxels with, and its index bounds, for kernels that read the map."""
        self._require_alive()
        return self._grid

    @property
    def key_lo(self) -> np.ndarray:
        """World voxel key of the map's first voxel on each axis."""
        return self._key_lo + self._origin_key

    @property
    def field_key_lo(self) -> np.ndarray:
        """Field index of world voxel key k is k − field_key_lo (for host kernels that read `counts`)."""
        return self._field_key_lo + self._origin_key

    def to_local(self, points) -> np.ndarray:
        """World coordinates (float64) → the map's local frame, float64: x − origin_m."""
        return np.asarray(points, dtype=np.float64) - self.origin_m

    def _local_float32(self, points: np.ndarray) -> np.ndarray:
        """to_local(points) as float32; float32 points of a map at the origin as they are (x − 0 is x, and the
        float64 round trip costs more than a scan's update)."""
        if points.dtype == np.float32 and not self._origin_key.any():
            return points
        return self.to_local(points).astype(np.float32)

    def view(self):
        """A MapView: @ti.func lookups and ray casts of this map for the host's own Taichi kernels."""
        from .view import MapView

        self._require_alive()
        view = MapView(self)
        self._views.add(view)
        return view

    @property
    def alive(self) -> bool:
        """Whether the map still holds its fields (False after destroy())."""
        return self._grid is not None

    def _require_alive(self):
        if self._grid is None:
            raise RuntimeError("this map has been destroyed")

    # --- input ---------------------------------------------------------------------
    def insert_scan(self, points, origin=None, pose=None, labels=None, out_of_extent: str = "raise",
                    free_beams=None, flow=None, time=None) -> ScanStats:
        """Fuse one range scan.

        Args:
            points: (N, dim) hit points; in the world frame with `origin`, or in the sensor
                frame with `pose` ((dim+1)×(dim+1) sensor-to-world transform).
            origin: sensor origin in the world frame (with world-frame points).
            pose: sensor pose (with sensor-frame points); its translation is the origin.
            labels: (N,) classes 1 … K−1 of the hits; required for semantic maps (K > 2).
            out_of_extent: "raise" (default) or "drop" hits outside the map's extent.
            free_beams: (M, dim) ends of beams without a return (same frame as points): free
                space along them, no hit; cut at max_range when one is set.
            flow: (N, dim) scene flow of each point (metres per scan interval, ego-motion
                compensated; same frame as points, rotated with `pose`): required by, and only
                taken by, a spatiotemporal map. Points whose flow is not finite are dropped and counted.
            time: the scan's time in seconds (a map that forgets per second needs it).
        Returns:
            ScanStats: points in, dropped by reason, hits and free samples inserted.
        """
        self._require_alive()
        training = self.training_from_scan(points, origin=origin, pose=pose, labels=labels,
                                           out_of_extent=out_of_extent, free_beams=free_beams, flow=flow)
        models = self._models
        models.before_scan(time)  # checks time before it changes anything
        points, labels = training.points, training.labels
        added = models.added_training()  # e.g. the last scan's moving points where their flow took them
        if added is not None:
            points, labels = np.concatenate([points, added[0]]), np.concatenate([labels, added[1]])
        self._scatter(points, labels)
        models.after_scatter(training)
        self.scans_inserted += 1
        return training.stats

    def flow_of(self, points) -> np.ndarray:
        """(N, K) flow magnitudes f_k of the voxels that hold the points (0 where none; all 0 unless spatiotemporal)."""
        self._require_alive()
        local = self.to_local(as_points(points, self.dim, "query points"))
        keys = np.floor(local / self.resolution).astype(np.int64)
        out = np.zeros((len(keys), self.num_class), np.float32)
        inside = np.all((keys >= self._key_lo) & (keys < self._key_lo + np.array(self._grid.shape)), axis=1)
        if inside.any():
            out[inside] = self._models.voxel_flow(keys[inside], self.num_class)
        return out

    def training_from_scan(self, points, origin=None, pose=None, labels=None,
                           out_of_extent: str = "raise", free_beams=None, flow=None) -> TrainingSet:
        """The training set insert_scan would fuse, without touching the map."""
        self._require_alive()
        check_out_of_extent(out_of_extent)
        needs_flow = "flow" in self._models.inputs
        if flow is not None and not needs_flow:
            raise ScanError("flow was given to a map that is not spatiotemporal: create it with "
                            "MapConfig(spatiotemporal=True, moving_classes=[…]) to use scene flow")
        if flow is None and needs_flow and np.size(points) > 0:
            raise ScanError("a spatiotemporal map needs the scene flow of every point: insert_scan(..., flow=(N, dim))")
        has_free = free_beams is not None and np.size(free_beams) > 0
        free_beams = as_points(free_beams, self.dim, "free_beams") if has_free else None
        # a scan may be all no-return beams; otherwise it needs points
        points = np.empty((0, self.dim), np.float32) if has_free and np.size(points) == 0 \
            else as_points(points, self.dim)
        if (origin is None) == (pose is None):
            raise ScanError("give exactly one of origin (world-frame points) or pose (sensor-frame points)")
        if flow is not None:
            flow = as_flow(flow, len(points), self.dim)
        if pose is not None:
            points, origin = apply_pose(points, pose, self.dim)
            if flow is not None:  # a displacement turns with the sensor, it does not move with it
                flow = flow @ np.asarray(pose, np.float64)[:self.dim, :self.dim].T
            if free_beams is not None:
                free_beams, _ = apply_pose(free_beams, pose, self.dim)
        origin = as_origin(origin, self.dim)
        world_origin = origin
        points, origin = self.to_local(points), self.to_local(origin)
        if free_beams is not None:
            free_beams = self.to_local(free_beams)
        if labels is None:
            if self.num_class > 2 and len(points):
                raise ScanError(f"a semantic map (num_class = {self.num_class}) needs labels for every point")
            labels = np.ones(len(points), np.int32)
        labels = as_labels(labels, len(points), 1, self.num_class)
        if not self._inside(origin[None, :])[0]:
            raise ExtentError(f"sensor origin {world_origin.tolist()} lies outside the map extent "
                              f"{self.lo_m.tolist()} … {self.hi_m.tolist()} m; centre the map on the data "
                              f"with MapConfig(map_center=…)")
        stats = ScanStats(points_in=len(points))
        if free_beams is not None:
            free_beams, _, _ = self._finite_inside(free_beams, None, out_of_extent, stats, "free beam end(s)")
        points, labels, flow = self._finite_inside(points, labels, out_of_extent, stats, "point(s)", flow)
        return self._builder.build(points, origin, labels, stats, free_beams, flow)

    def _finite_inside(self, points, labels, out_of_extent: str, stats: ScanStats, what: str, flow=None):
        """Drop (and count) non-finite points (or flow); raise on, or drop and count, points outside the
        extent. Returns (points float32, labels, flow float32 or None)."""
        # Whole-array checks first: the per-row masks and the copies they index cost more than a
        # scan's training set build, and real scans rarely need them.
        if not (np.isfinite(points).all() and (flow is None or np.isfinite(flow).all())):
            finite = np.all(np.isfinite(points), axis=1)
            if flow is not None:
                finite &= np.all(np.isfinite(flow), axis=1)
            stats.dropped_nonfinite += int((~finite).sum())
            points = points[finite]
            labels = labels[finite] if labels is not None else None
            flow = flow[finite] if flow is not None else None
        if not self._all_inside(points):
            inside = self._inside(points)
            if out_of_extent == "raise":
                raise ExtentError(f"{int((~inside).sum())} {what} lie outside the map extent "
                                  f"{(self._inner_lo + self.origin_m).tolist()} … "
                                  f"{(self._inner_hi + self.origin_m).tolist()} m, e.g. "
                                  f"{(points[np.argmin(inside)] + self.origin_m).tolist()}; pass "
                                  f"out_of_extent='drop' to count and drop them, or set MapConfig(extent=…, "
                                  f"map_center=…)")
            stats.dropped_out_of_extent += int((~inside).sum())
            points = points[inside]
            labels = labels[inside] if labels is not None else None
            flow = flow[inside] if flow is not None else None
        flow = np.ascontiguousarray(flow, dtype=np.float32) if flow is not None else None
        return np.ascontiguousarray(points, dtype=np.float32), labels, flow

    def insert_training(self, points, labels, out_of_extent: str = "raise") -> int:
        """Fuse ready training points with classes 0 … K−1 (0 = free space); returns how many."""
        self._require_alive()
        check_out_of_extent(out_of_extent)
        points = as_points(points, self.dim)
        labels = as_labels(labels, len(points), 0, self.num_class)
        if not np.isfinite(points).all():
            raise ScanError(f"training points must be finite: {int((~np.isfinite(points)).any(1).sum())} are not")
        points = self._local_float32(points)
        points, labels, _ = self._finite_inside(points, labels, out_of_extent, ScanStats(), "training point(s)")
        self._scatter(points, labels)
        return len(points)

    def _all_inside(self, points: np.ndarray) -> bool:
        """Whether every (finite) local point is _inside: from the bounding box alone."""
        if len(points) == 0:
            return True
        lo, hi = column_bounds(points)
        return bool(np.all(lo >= self._inner_lo) and np.all(hi <= self._inner_hi))

    def _model_grid(self, channels: int):
        """A grid of the counts grid's layout and extent with `channels` values per voxel, for a map model."""
        layout, n_vox, key_lo, at_least = self._model_grid_request
        try:
            return make_grid(layout, self.dim, n_vox, key_lo, channels, ti.f32, at_least=at_least,
                             pool_blocks=self.config.pool_blocks, budget=grid_budget())
        except (ValueError, RuntimeError) as exc:
            raise type(exc)(budget_hint(exc)) from None

    def _inside(self, points: np.ndarray, reach: float = None) -> np.ndarray:
        """Which local points keep a ball of radius reach (default ℓ) plus a voxel inside the grid."""
        if reach is None:
            return np.all((points >= self._inner_lo) & (points <= self._inner_hi), axis=1)
        extra = reach - self.config.ell
        return np.all((points >= self._inner_lo + extra) & (points <= self._inner_hi - extra), axis=1)

    def _scatter(self, points: np.ndarray, labels: np.ndarray) -> None:
        if len(points) == 0:
            return
        labels = np.ascontiguousarray(labels, dtype=np.int32)
        sparse = self.config.kernel == "sparse"
        radius = self.config.ell / self.resolution if sparse else 0.0  # in voxels
        bounds = column_bounds(points)  # once, for the reservation's bound and the binned scatter
        self._reserve(lambda lo, leaf: blocks_touched(points, self._inv_res, lo, radius, leaf, self._grid.shape),
                      bound_of=lambda lo, leaf: blocks_in_box(points, self._inv_res, lo, radius, leaf,
                                                              self._grid.shape, bounds))
        grid = self._grid
        if not sparse:
            scatter_kernels.scatter_counting(grid.field, grid.address, points, labels, self._field_key_lo,
                                             self._inv_res)
        elif not self._scatter_binned(grid, points, labels, radius, bounds):
            scatter_kernels.scatter_ball(grid.field, grid.address, points, labels, scatter_kernels.NO_VALUES,
                                         self._field_key_lo, self._inv_res, np.float32(radius),
                                         np.array([self.config.sf2], np.float32))
        if self.config.keep_training:
            self._training.append((points.copy(), labels.copy()))
            self._bins = None
        self.training_inserted += len(points)

    def _scatter_binned(self, grid, points: np.ndarray, labels: np.ndarray, radius: float, bounds: tuple) -> bool:
        """The CPU's binned update (kernels/binned_scatter.py); False where it does not apply."""
        if self._binned is None or not self._binned.applies(radius):
            return False
        failed = self._binned(grid, points, labels, self._field_key_lo, self._inv_res, radius, self.config.sf2,
                              cpu_threads(), bounds)
        if failed:
            raise InternalKernelError(f"binned scatter: {failed}")
        return failed is not None

    def _reserve(self, blocks_of, grid=None, bound_of=None) -> None:
        """Storage for the blocks blocks_of(key_lo, leaf) names, before a kernel writes them (the hashed
        layout gives them pool slots; the pointer one checks that Taichi's pointer memory can take them,
        with bound_of(key_lo, leaf) as a cheap upper bound of their number), in the counts grid or the
        grid given."""
        key_lo = self._key_lo.astype(np.int64)
        bound = (lambda leaf: bound_of(key_lo, leaf)) if bound_of is not None else None
        computed = {}  # the blocks by leaf size, computed once (a move to the hashed layout asks again)

        def blocks(leaf):
            if leaf not in computed:
                computed[leaf] = blocks_of(key_lo, leaf)
            return computed[leaf]

        try:
            (grid or self._grid).reserve(blocks,
                                         may_grow=not any(v.alive for v in self._views), budget=grid_budget(),
                                         bound_of=bound)
        except PoolFullError as exc:
            raise ExtentError(f"{exc}, and a view() of this map exists: growing the pool would move the "
                              f"map's fields under kernels compiled against the view. Create the map with "
                              f"MapConfig(pool_blocks=…) of at least {exc.needed}, or drop its views "
                              f"first") from None
        except PointerMemoryError as exc:
            if grid is None and not self._models and not any(v.alive for v in self._views):
                self._move_to_hashed(exc)
                return self._reserve(lambda lo, leaf: blocks(leaf))
            raise ExtentError(f"{exc} (TIBKI_POINTER_BYTES={grid_budget().pointer_bytes} sets this limit)") from None
        except ValueError as exc:
            raise ExtentError(f"{exc}: raise TIBKI_DENSE_BYTES or map less at once") from None

    def _move_to_hashed(self, why: PointerMemoryError) -> None:
        """Move the counts from the pointer grid into a hashed pool of the same extent (the pool lives in
        memory of its own, bounded by TIBKI_DENSE_BYTES, not by Taichi's pointer memory) and go on there."""
        warnings.warn(InputWarning(f"the map outgrows Taichi's pointer memory ({why.figures}; Taichi 1.7.4 "
                                   f"crashes near 2 GiB): it moves to the hashed layout and goes on"))
        keys, counts, _, _ = self._grid.compact(self._field_key_lo)  # local keys
        old = self._grid
        # a pool for the blocks held and those the scatter needs, so that it need not grow at once
        blocks = max(self.config.pool_blocks, old.active_blocks() + why.blocks)
        try:
            self._grid = make_grid(HashedPool, self.dim, old.shape, self._key_lo, self.num_class, ti.f32,
                                   pool_blocks=blocks, budget=grid_budget())
        except ValueError as exc:
            raise ExtentError(budget_hint(exc)) from None
        release_grid(old)
        self.layout = self._grid.layout
        self._field_key_lo = self._grid.field_key_lo
        if len(keys):
            self._add_rows(keys, counts)

    # --- output --------------------------------------------------------------------
    def num_observed(self) -> int:
        """Number of voxels that received kernel mass."""
        self._require_alive()
        return self._grid.observed_count()

    def extract(self) -> VoxelTable:
        """Every observed voxel: keys, centres, counts, α, probability, variance, state, class."""
        self._require_alive()
        keys, counts, table_f, table_i = self._grid.compact(self._field_key_lo, self._priors, self._state_rule)
        keys += self._origin_key.astype(np.int32)  # world keys (they fit int32: checked in __init__)
        return VoxelTable(keys=keys, counts=counts, posterior=Posterior.from_tables(table_f, table_i),
                          resolution=self.resolution, priors=self._priors)

    def query(self, points) -> Posterior:
        """Posterior of the voxel that holds each point (points outside the extent: prior, unobserved)."""
        self._require_alive()
        points = np.ascontiguousarray(self.to_local(as_points(points, self.dim, "query points")), dtype=np.float32)
        table_f, table_i = np.empty((len(points), 4), np.float32), np.empty((len(points), 3), np.int32)
        extract_kernels.query_voxels(self._grid.field, self._grid.address, points, self._inv_res, self._field_key_lo,
                                     *self._grid.index_bounds, self._priors,
                                     self._state_rule, table_f, table_i)
        return Posterior.from_tables(table_f, table_i)

    def query_continuous(self, points) -> Posterior:
        """BKI evaluated exactly at arbitrary points from the kept training points.

        Needs config.keep_training and the sparse kernel. At voxel centres it equals the
        voxel posterior; elsewhere it renders the map at any resolution.
        """
        self._require_alive()
        if self.config.kernel != "sparse":
            raise ValueError("continuous queries need kernel='sparse' (the counting model has no "
                             "continuous form)")
        if not self.config.keep_training:
            raise ValueError("continuous queries need the training points: create the map with "
                             "keep_training=True")
        points = np.ascontiguousarray(self.to_local(as_points(points, self.dim, "query points")), dtype=np.float32)
        mass = np.zeros((len(points), self.num_class), np.float32)
        bins = self._training_bins()
        if bins is not None:
            continuous_kernels.continuous_mass(points, *bins, float(self.config.ell), np.float32(self.config.sf2),
                                               self.dim, mass)
        table_f, table_i = np.empty((len(points), 4), np.float32), np.empty((len(points), 3), np.int32)
        continuous_kernels.posterior_of_mass(mass, self._priors, self._state_rule, table_f, table_i)
        return Posterior.from_tables(table_f, table_i)

    def training_points(self):
        """The kept training points (N, dim), in world coordinates (float64), and labels (N,), or empty arrays."""
        points, labels = self._local_training()
        return points + self.origin_m, labels

    def _local_training(self):
        """The kept training points in the map's local frame (float32) and their labels."""
        if not self._training:
            return np.empty((0, self.dim), np.float32), np.empty(0, np.int32)
        return (np.concatenate([p for p, _ in self._training]), np.concatenate([l for _, l in self._training]))

    def _training_bins(self):
        if self._bins is None and self._training:
            points, labels = self._local_training()
            self._training = [(points, labels)]
            self._bins = continuous_kernels.bin_training(points, labels, self.config.ell)
        return self._bins

    # --- combination ----------------------------------------------------------------
    def compatible_with(self, other: "BKIMap") -> None:
        """Raise ValueError unless `other` has the same grid, classes and kernel."""
        mine, theirs = self.config, other.config
        for name in ("dim", "num_class", "resolution", "kernel", "sf2", "ell"):
            if getattr(mine, name) != getattr(theirs, name):
                raise ValueError(f"cannot merge maps whose '{name}' differ: {getattr(mine, name)} vs "
                                 f"{getattr(theirs, name)}")

    def merge(self, other: "BKIMap") -> None:
        """Add another map's pseudocounts (and kept training points) to this one, exactly."""
        self._require_alive()
        self.compatible_with(other)
        if not (self._models.merges and other._models.merges):
            raise ValueError("maps with a temporal model (spatiotemporal, forgetting or clamping) cannot be merged: "
                             "their scans act in order (decay, flow), so partial maps do not add up; fuse the scans "
                             "into one map in time order")
        table = other.extract()
        self.add_counts(table.keys, table.counts)
        if self.config.keep_training:
            shift = other.origin_m - self.origin_m  # from its local frame to this map's
            self._training.extend(((points + shift).astype(np.float32), labels) for points, labels in other._training)
            self._bins = None
        self.scans_inserted += other.scans_inserted
        self.training_inserted += other.training_inserted

    def add_counts(self, keys, counts) -> None:
        """Add raw pseudocounts (M, K) at integer world voxel keys (M, dim), floor(x / resolution); on bad
        input (shapes, counts not finite and non-negative, keys outside the map) nothing is added."""
        self._require_alive()
        keys, counts = self._counts_rows(keys, counts)
        if not len(keys):
            return
        # (reductions, not element-wise masks: a map passes through here a chunk at a time)
        # a NaN makes the minimum NaN, and an inf the float64 sum; float32 values cannot overflow it
        if not counts.min() >= 0 or not np.isfinite(counts.sum(dtype=np.float64)):
            raise ScanError("counts must be finite and non-negative")
        hi = np.array(self._grid.shape) + self._key_lo
        local_min, local_max = keys.min(axis=0).astype(np.int64), keys.max(axis=0).astype(np.int64)
        if np.any(local_min < self._key_lo) or np.any(local_max >= hi):
            raise self._outside_error()
        self._add_rows(keys, counts)

    def _counts_rows(self, keys, counts):
        """(local keys int32, counts float32) of rows of world keys and counts; ScanError on wrong shapes,
        ExtentError on keys beyond int32 in the local frame."""
        keys = np.asarray(keys)
        counts = np.ascontiguousarray(counts, dtype=np.float32)
        if keys.ndim != 2 or keys.shape[1] != self.dim or counts.shape != (len(keys), self.num_class):
            raise ScanError(f"keys (M, {self.dim}) and counts (M, {self.num_class}) expected, got "
                            f"{keys.shape} and {counts.shape}")
        if keys.dtype == np.int32 and not self._origin_key.any():
            return np.ascontiguousarray(keys), counts  # world keys are local keys: no copy
        local = keys.astype(np.int64) - self._origin_key
        if len(local) and (local.min() < -2 ** 31 or local.max() >= 2 ** 31):
            raise self._outside_error()
        return np.ascontiguousarray(local, dtype=np.int32), counts

    def _outside_error(self) -> ExtentError:
        hi = self._key_lo + np.array(self._grid.shape)
        return ExtentError(f"voxel keys outside this map's key range {self.key_lo.tolist()} … "
                           f"{(hi - 1 + self._origin_key).tolist()}")

    def _add_rows(self, keys, counts) -> np.ndarray:
        """Add rows of local keys and counts; rows the kernel rejects (bad values, keys outside the grid)
        are not added and are counted: (values rejected, keys rejected, rows with positive mass)."""
        self._reserve(lambda lo, leaf: unique_blocks((keys[np.any(counts != 0, axis=1)] - lo) // leaf))
        rejected = np.zeros(3, np.int32)
        lo = np.asarray(self._key_lo, np.int32)
        scatter_kernels.add_voxel_counts(self._grid.field, self._grid.address, keys, counts, self._field_key_lo, lo,
                                         lo + np.array(self._grid.shape, np.int32), rejected)
        return rejected

    # --- files ----------------------------------------------------------------------
    def extract_counts(self):
        """(keys (M, dim) int32 world voxel keys, counts (M, K) float32) of every observed voxel, in
        extraction order: what a map file stores, without extract()'s posterior tables."""
        self._require_alive()
        keys, counts, _, _ = self._grid.compact(self._field_key_lo)
        if self._origin_key.any():
            keys += self._origin_key.astype(np.int32)  # world keys (they fit int32: checked in __init__)
        return keys, counts

    def save(self, path, progress=None) -> None:
        """Write the map to a versioned .npz file, atomically; progress(done, total, stage) as it goes."""
        from ..io.mapfile import save_counts

        keys, counts = self.extract_counts()
        extra = self._models.state()
        save_counts(path, self.config, keys, counts, self.scans_inserted, *self.training_points(), progress=progress,
                    extra=extra, row_blocks=(self._grid.leaf, self.field_key_lo), compacted=True)

    @classmethod
    def load(cls, path, progress=None) -> "BKIMap":
        """Read a map written by save() (Taichi must be initialised); progress(done, total, stage) as it goes."""
        from .errors import MapFileError
        from ..io.mapfile import read_map_file, refuse_duplicate_keys

        arrays = read_map_file(path, progress, check_duplicates=False)  # checked below, on the built map
        training = arrays.get("training_points"), arrays.get("training_labels")
        keys, counts = arrays["keys"], arrays["counts"]
        bki_map, rows_with_mass = cls._built_from_counts(arrays["config"], keys, counts,
                                                         int(arrays.get("scans_inserted", 0)),
                                                         None if training[0] is None else training, progress=progress)
        # A key stored twice would have its rows summed: then the map holds fewer voxels than rows with
        # mass. One count of the built map instead of a pass over the file's keys.
        if bki_map.num_observed() != rows_with_mass:
            bki_map.destroy()
            refuse_duplicate_keys(path, keys)
            raise MapFileError(f"'{path}' does not hold the voxels its rows describe")
        if bki_map._models:  # the flow, the points to propagate and the time of the last scan
            try:
                bki_map._models.restore(arrays)
            except BaseException:
                bki_map.destroy()
                raise
        return bki_map

    @classmethod
    def from_counts(cls, config: MapConfig, keys, counts, scans_inserted: int = 0, training=None,
                    training_inserted: int = 0, progress=None) -> "BKIMap":
        """A new map holding raw pseudocounts (M, K) at world voxel keys (M, dim): a loaded file, a merge.

        training: the kept (points (N, dim) in world coordinates, labels (N,)), used when
        config.keep_training. Rows go in a chunk at a time, so the temporaries stay small;
        progress(rows_done, rows_total, "inserting") after each chunk."""
        return cls._built_from_counts(config, keys, counts, scans_inserted, training, training_inserted, progress)[0]

    @classmethod
    def _built_from_counts(cls, config, keys, counts, scans_inserted=0, training=None, training_inserted=0,
                           progress=None) -> tuple:
        """(from_counts' map, how many rows had positive mass)."""
        bki_map = cls(config)
        rows_with_mass = 0
        try:
            keys, counts = np.asarray(keys), np.asarray(counts)
            step = 1 << 18  # rows per chunk: the temporaries stay ~15 MB
            for start in range(0, max(len(keys), 1), step):  # once at least: the shapes are checked
                # the kernel checks the rows it adds (the map is thrown away if one is bad): no host pass
                rejected = bki_map._add_rows(*bki_map._counts_rows(keys[start:start + step],
                                                                   counts[start:start + step]))
                if rejected[0]:
                    raise ScanError(f"{int(rejected[0])} count(s) are negative or not finite: counts must be finite "
                                    f"and non-negative")
                if rejected[1]:
                    raise bki_map._outside_error()
                rows_with_mass += int(rejected[2])
                if progress is not None:
                    progress(min(start + step, len(keys)), len(keys), "inserting")
        except BaseException:
            bki_map.destroy()
            raise
        bki_map.scans_inserted, bki_map.training_inserted = int(scans_inserted), int(training_inserted)
        if training is not None and bki_map.config.keep_training and len(training[0]):
            points = (np.asarray(training[0], np.float64) - bki_map.origin_m).astype(np.float32)  # local frame
            bki_map._training = [(points, np.asarray(training[1], np.int32))]
        return bki_map, rows_with_mass

    def stats(self) -> dict:
        """Layout and size: observed voxels, active blocks and the bytes they hold."""
        self._require_alive()
        blocks = self._grid.active_blocks()
        observed = self.num_observed()
        block_bytes = self._grid.block_bytes
        return {"layout": self._grid.describe(), "leaf_block": self._grid.leaf, "dim": self.dim,
                "num_class": self.num_class, "observed_voxels": observed, "active_blocks": blocks,
                "block_bytes": blocks * block_bytes,
                "bytes_per_observed_voxel": blocks * block_bytes / observed if observed else 0.0,
                "scans_inserted": self.scans_inserted, "training_points_inserted": self.training_inserted,
                "extent_m": [self.lo_m.tolist(), self.hi_m.tolist()]}
