"""From a scan to BKI training points: the recipe of the original codes.

1. drop non-finite points (counted); 2. voxel-down-sample the hits at ds_resolution
(centroid per cell, majority label); 3. drop down-sampled hits beyond max_range
(optionally keeping their beams as free space up to max_range); 4. free samples along
each kept beam at d = r, 2r, … < range, one at range − r, and the origin; 5. voxel-
down-sample the free samples. Large point sets are down-sampled by Taichi kernels over a dense table
of cell blocks (kernels/cell_table.py), small ones in numpy (host_cell_centroids, the kernels' twin).
"""
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..kernels import cell_table
from ..kernels import downsample as ds_kernels


@dataclass
class ScanStats:
    """What happened to the points of one scan."""

    points_in: int = 0
    dropped_nonfinite: int = 0
    dropped_out_of_extent: int = 0
    dropped_max_range: int = 0
    dropped_sensor_origin: int = 0  # returns at the sensor itself (see readers.Scan)
    hits: int = 0
    free: int = 0
    free_beams: int = 0  # beams without a return, used as free space only

    @property
    def training_points(self) -> int:
        """Hits plus free samples inserted."""
        return self.hits + self.free



@dataclass
class TrainingSet:
    """Training points with class labels (0 = free space) and the scan's statistics."""

    points: np.ndarray  # (N, dim) float32
    labels: np.ndarray  # (N,) int32
    stats: ScanStats = field(default_factory=ScanStats)
    flow: Optional[np.ndarray] = None  # (N, dim) float32 scene flow (0 for free samples), when the scan had it


def _cut_beams(ends: np.ndarray, origin: np.ndarray, max_range: float) -> np.ndarray:
    """Beam ends moved towards the origin so that no beam is longer than max_range."""
    offsets = ends - origin
    lengths = np.linalg.norm(offsets, axis=1, keepdims=True)
    return (origin + offsets * np.minimum(1.0, max_range / np.maximum(lengths, 1e-30))).astype(np.float32)


def host_cell_centroids(points: np.ndarray, labels: np.ndarray, inv_ds, num_labels: int, values=None,
                        weights=None):
    """(centroids float32, majority labels) per cell floor(x · inv_ds) (float32 arithmetic, as the
    kernels); sums in float64; ties go to the lowest label. The numpy twin of kernels/cell_table.py.

    With values ((N, m), e.g. scene flow) a third result: their mean per cell, float32, over all the
    cell's points (as PCL's VoxelGrid averages every field). weights (N,) integers count each point
    that many times (the down-sampled free samples' origin)."""
    from ..kernels.keys import unique_rows

    if len(points) == 0:
        empty = np.empty((0, points.shape[1]), np.float32), np.empty(0, np.int32)
        return empty if values is None else empty + (np.empty((0, np.shape(values)[1]), np.float32),)
    cells = np.floor(points * np.float32(inv_ds)).astype(np.int64)
    _, inverse = unique_rows(cells)
    count = int(inverse.max()) + 1
    w = None if weights is None else np.asarray(weights, np.float64)
    totals = np.bincount(inverse, weights=w, minlength=count).astype(np.float64)
    centroids = np.column_stack([np.bincount(inverse, weights=points[:, a].astype(np.float64) * (1 if w is None else w),
                                             minlength=count) for a in range(points.shape[1])]) / totals[:, None]
    votes = np.bincount(inverse * num_labels + labels, weights=w, minlength=count * num_labels).reshape(count, num_labels)
    result = centroids.astype(np.float32), votes.argmax(axis=1).astype(np.int32)
    if values is None:
        return result
    means = np.column_stack([np.bincount(inverse, weights=values[:, a].astype(np.float64), minlength=count)
                             for a in range(values.shape[1])]) / totals[:, None]
    return result + (means.astype(np.float32),)


# Point sets of at most this many points are down-sampled in numpy (host_cell_centroids, the cell table's twin):
# below it the kernels' launches and tables cost more than numpy's sort. (A 64 × 2048 scan's 131,072 hits, 2
# threads: 48–50 ms for the training set with the table against 59–62 with numpy.)
HOST_DOWNSAMPLING_POINTS = 65536


class TrainingBuilder:
    """Turns scans into training sets."""

    def __init__(self, config):
        self.config = config
        # where the backend cannot run the cell table (no f64 atomics) cells are reduced in numpy, with the same arithmetic
        self.host_downsampling = not cell_table.supported()
        self.dim = config.dim
        self.ds = float(config.ds_resolution)
        self._inv_ds = np.float32(1.0) / np.float32(self.ds) if self.ds > 0 else np.float32(1.0)
        self._key_lo = np.zeros(self.dim, np.int32)
        self._extent = np.ones(self.dim, np.int64)

    def _cover(self, origin: np.ndarray, *ends: np.ndarray) -> None:
        # The cell table covers this scan's cells only (free samples lie between origin and ends).
        if self.ds > 0:
            # floor(x · inv_ds) is monotonic in x, so the corner cells come from the corner points
            # (column by column: numpy's min(axis=0) of an (N, 3) float32 array is several times slower)
            lo = np.min([origin] + [[e[:, a].min() for a in range(e.shape[1])] for e in ends if len(e)],
                        axis=0).astype(np.float32)
            hi = np.max([origin] + [[e[:, a].max() for a in range(e.shape[1])] for e in ends if len(e)],
                        axis=0).astype(np.float32)
            cell_lo, cell_hi = np.floor(lo * self._inv_ds), np.floor(hi * self._inv_ds)
            self._key_lo = (cell_lo - 1).astype(np.int32)
            self._extent = (cell_hi - cell_lo + 3).astype(np.int64)

    # --- the recipe -------------------------------------------------------------
    def build(self, hits: np.ndarray, origin: np.ndarray, labels: np.ndarray, stats: ScanStats,
              free_beams: np.ndarray = None, flow: np.ndarray = None) -> TrainingSet:
        """Training set of finite, in-extent hits (N, dim) float32 seen from origin (dim,).

        free_beams (M, dim) are ends of beams without a return: free space only, cut at max_range.
        flow (N, dim): the hits' scene flow; down-sampled with them (the mean per cell), 0 for free samples.
        """
        free_beams = np.empty((0, self.dim), np.float32) if free_beams is None else free_beams.astype(np.float32)
        cfg = self.config
        self._cover(origin, hits, free_beams)
        if self.ds > 0 and flow is not None:  # the cells' mean flow too: the numpy twin of the passes
            hits, labels, flow = host_cell_centroids(np.ascontiguousarray(hits, np.float32), np.asarray(labels, np.int32),
                                                     self._inv_ds, cfg.num_class, flow)
        elif self.ds > 0:
            hits, labels = self.downsample(hits, labels, cfg.num_class)
        origin32 = origin.astype(np.float32)
        far_ends = np.empty((0, self.dim), np.float32)
        if cfg.max_range > 0:
            ranges = np.linalg.norm(hits - origin32, axis=1)
            far = ranges > cfg.max_range
            stats.dropped_max_range = int(far.sum())
            if cfg.max_range_free and far.any():
                far_ends = _cut_beams(hits[far], origin32, cfg.max_range)
            hits, labels = hits[~far], labels[~far]
            flow = flow[~far] if flow is not None else None
        if len(free_beams) and cfg.max_range > 0:
            free_beams = _cut_beams(free_beams, origin32, cfg.max_range)
        stats.free_beams = len(free_beams)
        beams = np.ascontiguousarray(np.concatenate([hits, far_ends, free_beams]), dtype=np.float32)
        free = self.free_samples(beams, origin32, len(hits)) if len(beams) else np.empty((0, self.dim), np.float32)
        stats.hits, stats.free = len(hits), len(free)
        points = np.concatenate([hits, free]).astype(np.float32)
        all_labels = np.concatenate([labels, np.zeros(len(free), np.int32)]).astype(np.int32)
        if flow is not None:
            flow = np.concatenate([flow, np.zeros((len(free), self.dim), np.float32)]).astype(np.float32)
        return TrainingSet(points=points, labels=all_labels, stats=stats, flow=flow)

    def downsample(self, points: np.ndarray, labels: np.ndarray, num_class: int, lead_weight: int = 1):
        """Centroid and majority label per ds_resolution cell (points[0] counts lead_weight times)."""
        points = np.ascontiguousarray(points, dtype=np.float32)
        labels = np.ascontiguousarray(labels, dtype=np.int32)
        # Up to HOST_DOWNSAMPLING_POINTS numpy's sort-based twin is faster than the kernels' passes.
        if not self.host_downsampling and len(points) > HOST_DOWNSAMPLING_POINTS:
            result = cell_table.downsample_cells(points, labels, self._inv_ds, self._key_lo, self._extent, num_class,
                                                 lead_weight)
            if result is not None:  # (None: the scan's box or its touched blocks are too large for the table)
                centroids, majority, failed = result
                if failed:
                    raise InternalKernelError(f"down-sampling: {failed}")
                return centroids, majority
        weights = None
        if lead_weight != 1:
            weights = np.ones(len(points), np.int64)
            weights[0] = lead_weight
        return host_cell_centroids(points, labels, self._inv_ds, num_class, weights=weights)

    def free_samples(self, beam_ends: np.ndarray, origin: np.ndarray, hit_beams: int) -> np.ndarray:
        """Free-space samples of the beams origin → beam_ends, down-sampled when ds_resolution > 0.

        The first hit_beams beams end at hits and stop config.free_margin short of them; with
        config.free_span > 0 only the samples within free_span of a beam's end are kept. The samples
        are written once and down-sampled as points (see kernels/downsample.py: why not recomputed).
        """
        downsampled = self.ds > 0
        # Down-sampled, the origin that every beam samples is stored once, weighted by its beams.
        samples, origin_weight = self._write_free_samples(beam_ends, origin, hit_beams, per_beam=not downsampled)
        if not downsampled:
            return samples
        labels = np.zeros(len(samples), np.int32)
        return self.downsample(samples, labels, 1, lead_weight=origin_weight)[0]

    def _write_free_samples(self, beam_ends, origin, hit_beams, per_beam: bool):
        """(samples (M, dim) float32, the origin's weight): every beam's free samples; without
        per_beam the origin comes first, once, and its weight is the number of beams that sample it
        (when none does it is left out and the weight is 1, that of the first sample)."""
        cfg = self.config
        args = (beam_ends, origin, np.float32(cfg.free_resolution), np.float32(cfg.free_margin),
                np.float32(cfg.free_span), np.int32(hit_beams))
        counts = np.zeros(len(beam_ends), np.int32)
        flags = np.zeros(len(beam_ends), np.int32)
        offsets = np.zeros(max(len(beam_ends), 1), np.int32)
        bad = np.zeros(1, np.int32)
        no_points = np.zeros((1, self.dim), np.float32)
        ds_kernels.free_samples_of_beams(*args, 0, self.dim, int(per_beam), counts, flags, offsets, no_points, bad)
        weight = 0 if per_beam else int(flags.sum())
        lead = 1 if weight else 0  # the origin's row
        total = lead + int(counts.sum(dtype=np.int64))
        check_sample_count(total, self.dim)  # (before the int32 prefix sums, which it keeps from overflowing)
        np.cumsum(counts[:-1], dtype=np.int32, out=offsets[1:len(beam_ends)])
        offsets += lead
        out = np.empty((max(total, 1), self.dim), np.float32)
        ds_kernels.free_samples_of_beams(*args, 1, self.dim, int(per_beam), counts, flags, offsets, out, bad)
        if lead:  # after the kernel: on Vulkan the rows it does not write do not come back as they went in
            out[0] = origin
        if bad[0]:
            raise InternalKernelError(f"free samples: {int(bad[0])} beam(s) gave another number of samples when "
                                      f"written than when counted")
        return out[:total], max(weight, 1)


class InternalKernelError(RuntimeError):
    """A kernel found an index it must not use (and used none): a bug in tibki, never the input's fault."""

    def __init__(self, what: str):
        super().__init__(f"internal error in tibki's kernels, nothing was written through it: {what}; "
                         f"please report it with the input that caused it")


# Free samples one build may store: int32 row indices in the kernels that read them.
MAX_FREE_SAMPLES = 2 ** 31 - 1


def check_sample_count(samples: int, dim: int) -> None:
    """Raise MemoryError naming the numbers when a scan's free samples cannot be stored."""
    if samples > MAX_FREE_SAMPLES:
        raise MemoryError(f"the scan's beams give {samples} free samples ({samples * dim * 4 / 2 ** 30:.1f} GiB), "
                          f"over the {MAX_FREE_SAMPLES} one build can hold: raise free_resolution, set max_range "
                          f"or free_span, or split the scan")
