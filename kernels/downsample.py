"""Training data from a scan: voxel down-sampling and free-space samples along beams.

Down-sampling keeps one centroid per occupied cell of a grid aligned at 0, as PCL's
VoxelGrid does (cell = floor(x · (1/ds)) in f32). It runs in three parallel passes
over a scratch sparse grid of cell slots: mark the cells, number them, then
accumulate f64 coordinate sums and per-label counts into dense arrays by slot.
Each pass marks its cells with a mark of its own (negative; numbers are positive), so the
cells that earlier passes left behind are simply not this pass's: the grid needs no clearing
between passes (clearing a pointer tree costs some 40 small launches, more than a small scan).

Memory safety. MARK and ACCUMULATE are two compiled kernels that each derive a point's cell, and
ACCUMULATE writes through the slot that MARK's cell was given. So they only ever read *stored*
float32 points, and the cell is one correctly rounded multiply and a floor of that stored value:
no expression that LLVM could contract into an FMA in one kernel and not in the other. (Free
samples used to be recomputed from o + dir·d in each pass; a sample on a cell face then landed in a
cell MARK never marked, and ACCUMULATE wrote sums[-1]: heap corruption on long-range scans.) Free
samples are therefore written once (`free_samples_of_beams`: a count, then a write) and down-sampled
as points. Every index is
checked all the same: a cell outside the scratch grid, a slot that is not this pass's number, or a
label outside the count table is counted in `bad` and never written through.
"""
import taichi as ti

from .scatter import Keys, Labels, Points

# What a pass over stored points does with each one.
MARK, ACCUMULATE = 0, 1


@ti.func
def _slot_index(x, inv_ds, key_lo: ti.template(), dim: ti.template()):
    I = ti.Vector([0] * dim)
    for a in ti.static(range(dim)):
        I[a] = ti.cast(ti.floor(x[a] * inv_ds), ti.i32) - key_lo[a]
    return I


@ti.func
def _in_grid(slots: ti.template(), I, dim: ti.template()) -> ti.i32:
    inside = 1
    for a in ti.static(range(dim)):
        if I[a] < 0 or I[a] >= slots.shape[a]:
            inside = 0
    return inside


@ti.kernel
def visit_points(slots: ti.template(), points: Points, labels: Labels, mode: ti.template(),
                 inv_ds: ti.f32, key_lo: Keys, sums: ti.types.ndarray(dtype=ti.f64, ndim=2),
                 label_counts: ti.types.ndarray(dtype=ti.i32, ndim=2), mark: ti.i32, lead_weight: ti.i32,
                 bad: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """MARK the cell of each point with mark (< 0), or ACCUMULATE its coordinates and label into its
    slot (numbered 1 … sums.shape[0] by number_slots). Point 0 counts lead_weight times (the sensor
    origin, which every beam samples, stored once), the others once.

    bad[0] counts points whose cell lies outside the grid, bad[1] slots that are not a number of
    this pass, bad[2] labels outside label_counts' columns: none is written through."""
    dim = ti.static(len(slots.shape))
    for n in range(points.shape[0]):
        x = ti.Vector([points[n, a] for a in ti.static(range(dim))])
        I = _slot_index(x, inv_ds, key_lo, dim)
        if not _in_grid(slots, I, dim):
            ti.atomic_add(bad[0], 1)
        elif ti.static(mode == MARK):
            slots[I] = mark
        else:
            s = slots[I] - 1
            label = labels[n]
            if s < 0 or s >= sums.shape[0]:
                ti.atomic_add(bad[1], 1)
            elif label < 0 or label >= label_counts.shape[1]:
                ti.atomic_add(bad[2], 1)
            else:
                w = 1
                if n == 0:
                    w = lead_weight
                for a in ti.static(range(dim)):
                    ti.atomic_add(sums[s, a], ti.cast(w, ti.f64) * ti.cast(x[a], ti.f64))
                ti.atomic_add(label_counts[s, label], w)


@ti.kernel
def number_slots(slots: ti.template(), blocks: ti.template(), leaf: ti.template(),
                 counter: ti.types.ndarray(dtype=ti.i32, ndim=1), lo: ti.i32, hi: ti.i32, mark: ti.i32):
    """Number the cells marked `mark` of the blocks with axis-0 index in [lo, hi) 1, 2, …; counter[0]
    starts at 0 and ends as the number of cells. counter[1] counts the blocks looked at, counter[2]
    those holding the mark (what the caller weighs when it decides to clear the grid).

    One atomic per leaf block; the numbering order varies between runs.
    """
    dim = ti.static(len(slots.shape))
    for B in ti.grouped(blocks):
        start = B[0] * leaf
        if lo <= start and start < hi:
            n = 0
            for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                if slots[B * leaf + v] == mark:
                    n += 1
            ti.atomic_add(counter[1], 1)
            if n > 0:
                ti.atomic_add(counter[2], 1)
                next_slot = ti.atomic_add(counter[0], n) + 1
                for v in ti.grouped(ti.ndrange(*([leaf] * dim))):
                    if slots[B * leaf + v] == mark:
                        slots[B * leaf + v] = next_slot
                        next_slot += 1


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
