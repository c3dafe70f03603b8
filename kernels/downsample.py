"""Training data from a scan: voxel down-sampling and free-space samples along beams.

Down-sampling keeps one centroid per occupied cell of a grid aligned at 0, as PCL's
VoxelGrid does (cell = floor(x · (1/ds)) in f32). It runs in three parallel passes
over a scratch sparse grid of cell slots: mark the cells, number them, then
accumulate f64 coordinate sums and per-label counts into dense arrays by slot.
Each pass marks its cells with a mark of its own (negative; numbers are positive), so the
cells that earlier passes left behind are simply not this pass's: the grid needs no clearing
between passes (clearing a pointer tree costs some 40 small launches, more than a small scan).
Free samples are generated on the fly in each pass and never stored unless asked.
"""
import taichi as ti

from .scatter import Keys, Labels, Points

# What a pass over points or free samples does with each one.
MARK, ACCUMULATE, COUNT, WRITE = 0, 1, 2, 3


@ti.func
def _slot_index(x, inv_ds, key_lo: ti.template(), dim: ti.template()):
    I = ti.Vector([0] * dim)
    for a in ti.static(range(dim)):
        I[a] = ti.cast(ti.floor(x[a] * inv_ds), ti.i32) - key_lo[a]
    return I


@ti.func
def _visit(slots: ti.template(), x, label, mode: ti.template(), inv_ds, key_lo: ti.template(),
           sums: ti.template(), label_counts: ti.template(), mark, dim: ti.template()):
    I = _slot_index(x, inv_ds, key_lo, dim)
    if ti.static(mode == MARK):
        slots[I] = mark
    else:
        s = slots[I] - 1
        for a in ti.static(range(dim)):
            ti.atomic_add(sums[s, a], ti.cast(x[a], ti.f64))
        ti.atomic_add(label_counts[s, label], 1)


@ti.kernel
def visit_points(slots: ti.template(), points: Points, labels: Labels, mode: ti.template(),
                 inv_ds: ti.f32, key_lo: Keys, sums: ti.types.ndarray(dtype=ti.f64, ndim=2),
                 label_counts: ti.types.ndarray(dtype=ti.i32, ndim=2), mark: ti.i32):
    """MARK the cell of each point with mark (< 0), or ACCUMULATE its coordinates and label into its slot."""
    dim = ti.static(len(slots.shape))
    for n in range(points.shape[0]):
        x = ti.Vector([points[n, a] for a in ti.static(range(dim))])
        _visit(slots, x, labels[n], mode, inv_ds, key_lo, sums, label_counts, mark, dim)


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
    """Centroid and majority label (lowest label on ties) of each slot."""
    for s in range(sums.shape[0]):
        total = 0
        best = 0
        for c in range(label_counts.shape[1]):
            n = label_counts[s, c]
            total += n
            if n > label_counts[s, best]:
                best = c
        for a in range(sums.shape[1]):
            centroids[s, a] = ti.cast(sums[s, a] / total, ti.f32)
        labels[s] = best


@ti.func
def _free_sample(slots: ti.template(), x, n, b, mode: ti.template(), inv_ds, key_lo: ti.template(),
                 sums: ti.template(), label_counts: ti.template(), offsets: ti.template(), out: ti.template(),
                 mark, dim: ti.template()):
    """Sample n of beam b: stored (WRITE), counted only (COUNT), or visited in the slot grid."""
    if ti.static(mode == WRITE):
        for a in ti.static(range(dim)):
            out[offsets[b] + n, a] = x[a]
    elif ti.static(mode != COUNT):
        _visit(slots, x, 0, mode, inv_ds, key_lo, sums, label_counts, mark, dim)


@ti.kernel
def visit_free_samples(slots: ti.template(), beam_ends: Points, origin: ti.types.ndarray(dtype=ti.f32, ndim=1),
                       free_res: ti.f32, margin: ti.f32, span: ti.f32, hit_beams: ti.i32, mode: ti.template(),
                       inv_ds: ti.f32,
                       key_lo: Keys,
                       sums: ti.types.ndarray(dtype=ti.f64, ndim=2),
                       label_counts: ti.types.ndarray(dtype=ti.i32, ndim=2),
                       offsets: ti.types.ndarray(dtype=ti.i32, ndim=1), out: Points, mark: ti.i32,
                       origin_samples: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Free samples of every beam origin → end: at d = r, 2r, … while d < l, one at l − r, plus the origin.

    The first hit_beams beams end at a hit and stop `margin` short of it (l = range − margin;
    margin 0 is the original recipe); the rest are beams without a return, sampled to their end.
    The origin counts once per beam, as in the original code. With span > 0 a beam keeps only
    the samples within span of its end (the same lattice d = k·r, the origin only if l ≤ span). Modes: MARK and
    ACCUMULATE work on slots (MARK with `mark`); COUNT writes each beam's sample count to offsets[b];
    WRITE stores beam b's samples at out[offsets[b]…] (offsets exclusive prefix sums).
    origin_samples[0] (0 on entry) counts the origin's samples in ACCUMULATE mode.

    The origin is one cell that every beam samples: MARK reads it before writing it, and ACCUMULATE
    counts its samples and adds them to its slot once, after the beams, instead of four atomics per
    beam on one cell from every thread (a 131k-beam scan's build: ~5 ms less, alternated A/B).
    n·origin is what n additions of the origin give: n copies of a float32 add up exactly in float64.
    """
    dim = ti.static(len(slots.shape))
    o = ti.Vector([origin[a] for a in ti.static(range(dim))])
    origin_cell = _slot_index(o, inv_ds, key_lo, dim)  # (MARK and ACCUMULATE; the others ignore it)
    for b in range(beam_ends.shape[0]):
        x = ti.Vector([beam_ends[b, a] for a in ti.static(range(dim))])
        length = (x - o).norm()
        direction = (x - o) / ti.max(length, 1e-30)
        if b < hit_beams:
            length -= margin
        n = 0
        d = free_res
        if span <= 0.0 or length <= span:
            if ti.static(mode == MARK):
                if slots[origin_cell] != mark:
                    slots[origin_cell] = mark
            elif ti.static(mode == ACCUMULATE):
                ti.atomic_add(origin_samples[0], 1)
            else:
                _free_sample(slots, o, 0, b, mode, inv_ds, key_lo, sums, label_counts, offsets, out, mark, dim)
            n = 1
        else:
            d = ti.max(free_res, ti.ceil((length - span) / free_res) * free_res)
        while d < length:
            _free_sample(slots, o + direction * d, n, b, mode, inv_ds, key_lo, sums, label_counts, offsets, out, mark, dim)
            n += 1
            d += free_res
        if length > free_res:
            _free_sample(slots, o + direction * (length - free_res), n, b, mode, inv_ds, key_lo, sums,
                         label_counts, offsets, out, mark, dim)
            n += 1
        if ti.static(mode == COUNT):
            offsets[b] = n
    if ti.static(mode == ACCUMULATE):  # the origin's samples, all at once (after the beams' loop)
        if origin_samples[0] > 0:
            s = slots[origin_cell] - 1
            for a in ti.static(range(dim)):
                sums[s, a] += ti.cast(origin_samples[0], ti.f64) * ti.cast(o[a], ti.f64)
            label_counts[s, 0] += origin_samples[0]
