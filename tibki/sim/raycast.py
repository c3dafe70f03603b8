"""Exact ray casting of a World's primitives in Taichi: per-ray analytic intersection, no meshes.

Every primitive is a convex solid, the intersection of slabs and (for cylinders and spheres) a
disc or ball in its own frame, so a ray meets it on one interval [near, far] of its parameter t:
a box is three slabs, a cylinder a disc in (x, y) and a slab in z, a sphere a ball. A ray's first
surface is the smallest positive entry over all primitives (its exit, where the ray starts inside
a solid, as a closed mesh would report). One Taichi kernel, compiled once for every world (the
primitives travel as ndarrays), in float32 so that it runs on every backend, GPUs included;
hits lie within a few 1e-6 m of the exact surface at the LiDAR's ranges.

The host must have called ti.init (tibki.init, or the CLI): the library never does.
"""
import numpy as np
import taichi as ti

from ..core.runtime import require_taichi

BOX, CYLINDER, SPHERE = 0, 1, 2  # kind codes of the packed primitives, in the order of world.KINDS
NO_HIT = -1.0  # distance the kernel writes for a ray that meets nothing
vec3 = ti.types.vector(3, ti.f32)
vec2 = ti.types.vector(2, ti.f32)
PARALLEL = 1e-20  # a direction component (squared, for discs) below this is parallel to the face


@ti.func
def _clip_slab(o: ti.f32, d: ti.f32, half: ti.f32, span: vec2) -> vec2:
    """The part of span = (near, far) where |o + t·d| ≤ half."""
    out = span
    if ti.abs(d) < PARALLEL:
        if ti.abs(o) > half:
            out = vec2(1.0, 0.0)  # parallel to the slab and outside it: empty
    else:
        a, b = (-half - o) / d, (half - o) / d
        out = vec2(ti.max(span[0], ti.min(a, b)), ti.min(span[1], ti.max(a, b)))
    return out


@ti.func
def _ball_span(o, d, radius: ti.f32, span: vec2) -> vec2:
    """The part of span where |o + t·d| ≤ radius (o, d of 2 or 3 components: disc or ball).

    The discriminant comes from the closest approach h = o − (o·d / d·d)·d, which keeps its
    precision for distant origins (b² − a·c cancels there).
    """
    a = d.dot(d)
    out = span
    if a < PARALLEL:
        if o.dot(o) > radius * radius:
            out = vec2(1.0, 0.0)
    else:
        middle = -o.dot(d) / a
        h = o + middle * d
        chord = radius * radius - h.dot(h)
        if chord < 0.0:
            out = vec2(1.0, 0.0)
        else:
            half = ti.sqrt(chord / a)
            out = vec2(ti.max(span[0], middle - half), ti.min(span[1], middle + half))
    return out


@ti.kernel
def _cast(origins: ti.types.ndarray(dtype=ti.f32, ndim=2), directions: ti.types.ndarray(dtype=ti.f32, ndim=2),
          centers: ti.types.ndarray(dtype=ti.f32, ndim=2), rotations: ti.types.ndarray(dtype=ti.f32, ndim=2),
          halves: ti.types.ndarray(dtype=ti.f32, ndim=2), kinds: ti.types.ndarray(dtype=ti.i32, ndim=1),
          distance: ti.types.ndarray(dtype=ti.f32, ndim=1), which: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    for i in range(directions.shape[0]):
        o = vec3(origins[i, 0], origins[i, 1], origins[i, 2])
        d = vec3(directions[i, 0], directions[i, 1], directions[i, 2])
        best, best_index = ti.f32(3.0e38), -1
        for p in range(kinds.shape[0]):
            rel = o - vec3(centers[p, 0], centers[p, 1], centers[p, 2])
            lo, ld = vec3(0.0), vec3(0.0)
            for r in ti.static(range(3)):  # body frame: Rᵀ·x, R stored row-major
                axis = vec3(rotations[p, r], rotations[p, 3 + r], rotations[p, 6 + r])
                lo[r], ld[r] = axis.dot(rel), axis.dot(d)
            half = vec3(halves[p, 0], halves[p, 1], halves[p, 2])
            span = vec2(-3.0e38, 3.0e38)
            if kinds[p] == BOX:
                for r in ti.static(range(3)):
                    span = _clip_slab(lo[r], ld[r], half[r], span)
            elif kinds[p] == CYLINDER:
                span = _clip_slab(lo[2], ld[2], half[2], span)
                span = _ball_span(vec2(lo[0], lo[1]), vec2(ld[0], ld[1]), half[0], span)
            else:
                span = _ball_span(lo, ld, half[0], span)
            if span[0] <= span[1]:
                t = span[0] if span[0] > 0.0 else span[1]  # entry, or exit when the ray starts inside
                if t > 0.0 and t < best:
                    best, best_index = t, p
        distance[i] = best if best_index >= 0 else NO_HIT
        which[i] = best_index


def half_extents(primitive) -> tuple:
    """Box: half edges; cylinder: radius, radius, half height; sphere: radius three times."""
    x, y, z = primitive.size
    if primitive.kind == "box":
        return x / 2, y / 2, z / 2
    if primitive.kind == "cylinder":
        return x, y, z / 2
    return x, y, z


def pack_primitives(primitives) -> dict:
    """The primitives as the kernel's float32 arrays: centres, body-to-world rotations (row-major
    3×3), half extents, and kind codes."""
    codes = {"box": BOX, "cylinder": CYLINDER, "sphere": SPHERE}
    return {"centers": np.array([p.center for p in primitives], np.float32).reshape(-1, 3),
            "rotations": np.array([p.rotation.reshape(9) for p in primitives], np.float32).reshape(-1, 9),
            "halves": np.array([half_extents(p) for p in primitives], np.float32).reshape(-1, 3),
            "kinds": np.array([codes[p.kind] for p in primitives], np.int32)}


def cast_rays(packed: dict, origins, directions):
    """(distance to the first surface, index of its primitive) of each ray; inf and −1 where none.

    origins: (3,) or (N, 3); directions: (N, 3), unit length for distances in metres.
    """
    require_taichi("casting rays")
    directions = np.ascontiguousarray(np.asarray(directions, np.float32).reshape(-1, 3))
    origins = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, np.float32), directions.shape))
    distance = np.empty(len(directions), np.float32)
    which = np.full(len(directions), -1, np.int32)
    if len(directions) and len(packed["kinds"]):
        _cast(origins, directions, packed["centers"], packed["rotations"], packed["halves"], packed["kinds"],
              distance, which)
    out = distance.astype(np.float64)
    out[which < 0] = np.inf
    return out, which
