"""Training data from a scan: free-space samples along beams, and the centroids of down-sampled cells.

Down-sampling keeps one centroid per occupied cell of a grid aligned at 0, as PCL's VoxelGrid does
(cell = floor(x · (1/ds)) in f32); kernels/cell_table.py finds and numbers the cells, finish_centroids
here turns their sums into centroids and majority labels.

Memory safety. Free samples are written once (`free_samples_of_beams`: a count, then a write) and
down-sampled as stored points. (They used to be recomputed from o + dir·d in each pass of the
down-sampling; a sample on a cell face then landed in a cell the first pass never marked, and the
next wrote sums[-1]: heap corruption on long-range scans.)
"""
import taichi as ti

from .scatter import Labels, Points


@ti.kernel
def finish_centroids(sums: ti.types.ndarray(dtype=ti.f64, ndim=2),
                     label_counts: ti.types.ndarray(dtype=ti.i32, ndim=2),
                     centroids: Points, labels: Labels):
    """Centroid and majority label (lowest label on ties) of each slot (a slot without a count keeps
    centroid 0: the caller has already failed the build on its bad count)."""
    for s in range(sums.shape[0]):
        total = 0
        best = 0
        for c in range(label_counts.shape[1]):
            n = label_counts[s, c]
            total += n
            if n > label_counts[s, best]:
                best = c
        for a in range(sums.shape[1]):
            centroids[s, a] = ti.cast(sums[s, a] / ti.max(total, 1), ti.f32)
        labels[s] = best


@ti.func
def _store(out: ti.template(), at, x, dim: ti.template()):
    for a in ti.static(range(dim)):
        out[at, a] = x[a]


@ti.kernel
def free_samples_of_beams(beam_ends: Points, origin: ti.types.ndarray(dtype=ti.f32, ndim=1),
                          free_res: ti.f32, margin: ti.f32, span: ti.f32, hit_beams: ti.i32, write: ti.i32,
                          dim: ti.template(), origin_per_beam: ti.i32,
                          counts: ti.types.ndarray(dtype=ti.i32, ndim=1),
                          origin_flags: ti.types.ndarray(dtype=ti.i32, ndim=1),
                          offsets: ti.types.ndarray(dtype=ti.i32, ndim=1), out: Points,
                          bad: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Free samples of every beam origin → end: at d = r, 2r, … while d < l, one at l − r, plus the origin.

    The first hit_beams beams end at a hit and stop `margin` short of it (l = range − margin;
    margin 0 is the original recipe); the rest are beams without a return, sampled to their end.
    The origin counts once per beam, as in the original code. With span > 0 a beam keeps only
    the samples within span of its end (the same lattice d = k·r, the origin only if l ≤ span).

    With write = 0 (the count pass), counts[b] gets beam b's number of stored samples and
    origin_flags[b] 1 where the beam samples the origin; with write = 1, beam b's samples go to
    out[offsets[b] …] (int32 exclusive prefix sums of the counts: Vulkan has no 64-bit integers; the
    caller sized out from them).
    With origin_per_beam the origin is one of each beam's stored samples; without, it is only
    flagged (the caller stores it once, weighted by the flags' sum: the one cell every beam samples).

    Both passes are this one compiled kernel (write is a runtime argument, not a template), so a
    beam's samples are counted and written by the same code. A beam whose samples would not fill
    exactly its counted rows is counted in bad[0]; nothing is written outside them.
    """
    for b in range(beam_ends.shape[0]):
        # (everything the loop needs is computed inside it: see the hoisting pitfall in TAICHI_NOTES)
        o = ti.Vector([origin[a] for a in ti.static(range(dim))])
        x = ti.Vector([beam_ends[b, a] for a in ti.static(range(dim))])
        length = (x - o).norm()
        direction = (x - o) / ti.max(length, 1e-30)
        if b < hit_beams:
            length -= margin
        n = 0
        room = 0
        at = 0
        if write:
            at, room = offsets[b], counts[b]
        d = free_res
        samples_origin = span <= 0.0 or length <= span
        if samples_origin:
            if origin_per_beam:
                if write and n < room:
                    _store(out, at + n, o, dim)
                n += 1
        else:
            d = ti.max(free_res, ti.ceil((length - span) / free_res) * free_res)
        while d < length:
            if write and n < room:
                _store(out, at + n, o + direction * d, dim)
            n += 1
            d += free_res
        if length > free_res:
            if write and n < room:
                _store(out, at + n, o + direction * (length - free_res), dim)
            n += 1
        if not write:
            counts[b] = n
            origin_flags[b] = 1 if samples_origin else 0
        elif n != room:
            ti.atomic_add(bad[0], 1)
