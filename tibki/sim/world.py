"""Procedural worlds of solid primitives with exact signed distances and exact ray casting.

A world is a list of closed primitives — rotated boxes (ground slab, walls, boxes, ramps),
vertical cylinders (poles) and spheres — each with a semantic class. Geometry is exact:
`World.sdf` evaluates the primitives' analytic signed distances (negative inside), and
`World.raycast` intersects rays with the same analytic surfaces (a Taichi kernel, see
raycast.py); meshes (trimesh) are only for viewing. A seed makes a world
reproducible; `to_json` / `from_json` store one.
"""
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import TibkiError
from .raycast import cast_rays, half_extents, pack_primitives

CLASS_NAMES = ("free", "ground", "wall", "box", "pole", "sphere", "ramp")
NUM_CLASSES = len(CLASS_NAMES)  # free space is class 0
GROUND, WALL, BOX, POLE, SPHERE, RAMP = range(1, NUM_CLASSES)
KINDS = ("box", "cylinder", "sphere")
MESH_RESOLUTION = 64  # segments of a sphere / cylinder in the viewing mesh (world.ply)


@dataclass
class Primitive:
    """One closed solid.

    kind "box": center, size = full edge lengths, rotated by yaw (about z) then pitch (about
    the box's own y axis); "cylinder": vertical, size = (radius, radius, height); "sphere":
    size = (radius, radius, radius).
    """

    kind: str
    center: tuple
    size: tuple
    label: int
    yaw: float = 0.0
    pitch: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise TibkiError(f"primitive kind must be one of {KINDS}, got {self.kind!r}")
        if len(self.center) != 3 or len(self.size) != 3 or min(self.size) <= 0:
            raise TibkiError(f"primitive {self.kind}: center and size need 3 values, sizes > 0; "
                             f"got center {self.center}, size {self.size}")

    @property
    def rotation(self) -> np.ndarray:
        """3×3 body-to-world rotation, Rz(yaw)·Ry(pitch)."""
        cy, sy, cp, sp = math.cos(self.yaw), math.sin(self.yaw), math.cos(self.pitch), math.sin(self.pitch)
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        return rz @ ry

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (m) of (N, 3) points to this solid; negative inside."""
        local = (np.asarray(points, np.float64) - np.asarray(self.center)) @ self.rotation
        if self.kind == "sphere":
            return np.linalg.norm(local, axis=1) - self.size[0]
        if self.kind == "cylinder":
            q = np.column_stack([np.hypot(local[:, 0], local[:, 1]) - self.size[0],
                                 np.abs(local[:, 2]) - self.size[2] / 2])
        else:
            q = np.abs(local) - np.asarray(self.size) / 2
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def bounding_radius(self) -> float:
        """Radius of a sphere about `center` that holds the solid."""
        if self.kind == "box":
            return float(np.linalg.norm(self.size) / 2)
        if self.kind == "cylinder":
            return float(np.hypot(self.size[0], self.size[2] / 2))
        return float(self.size[0])

    def bounding_box(self, margin: float = 0.0):
        """(lo, hi): corners of an axis-aligned box in the world frame that holds the solid, widened
        by `margin` metres on every side (exact for a box; for a cylinder or sphere, that of its
        enclosing body-frame box)."""
        half = np.abs(self.rotation) @ np.asarray(half_extents(self)) + margin
        return np.asarray(self.center) - half, np.asarray(self.center) + half

    def mesh(self):
        """This solid as a closed trimesh.Trimesh in the world frame (MESH_RESOLUTION segments), for
        viewing: ray casting uses the exact surfaces (tibki.sim.raycast)."""
        import trimesh

        if self.kind == "sphere":
            mesh = trimesh.creation.uv_sphere(self.size[0], count=[MESH_RESOLUTION, MESH_RESOLUTION])
        elif self.kind == "cylinder":
            mesh = trimesh.creation.cylinder(self.size[0], self.size[2], sections=MESH_RESOLUTION)
        else:
            mesh = trimesh.creation.box(extents=self.size)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = self.rotation, self.center
        return mesh.apply_transform(pose)


@dataclass
class World:
    """Solid primitives on a square site of half-width `half_size` metres; ground top at z = 0."""

    primitives: list
    half_size: float
    name: str = "custom"
    seed: int = 0
    _packed: dict = field(default=None, init=False, repr=False, compare=False)  # primitives as ray-cast arrays

    @property
    def labels(self) -> np.ndarray:
        """Class of each primitive."""
        return np.array([p.label for p in self.primitives], np.int32)

    def sdf(self, points, exact_within: float = 1.0):
        """(signed distance of the union, index of the nearest primitive surface) at (N, 3) points.

        The union's distance is the minimum of the primitives' exact distances (exact outside
        every solid); the nearest surface is the primitive of smallest |distance|. Only points
        within `exact_within` metres of a primitive's bounding sphere get its exact distance;
        farther ones get the distance to that sphere, a lower bound that is itself above
        exact_within — so distances below exact_within, and the nearest surface there, are exact.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        union = np.full(len(points), np.inf)
        nearest = np.zeros(len(points), np.int32)
        nearest_abs = np.full(len(points), np.inf)
        for i, primitive in enumerate(self.primitives):
            distance = np.linalg.norm(points - np.asarray(primitive.center), axis=1) - primitive.bounding_radius()
            near = np.flatnonzero(distance < exact_within)
            distance[near] = primitive.sdf(points[near])
            np.minimum(union, distance, out=union)
            closer = np.abs(distance) < nearest_abs
            nearest[closer], nearest_abs[closer] = i, np.abs(distance[closer])
        return union, nearest

    def cast(self, origins, directions):
        """Distance to the first surface along each ray (inf when none) and the index of its
        primitive (−1 when none). Exact (tibki.sim.raycast, a Taichi kernel)."""
        if self._packed is None:
            self._packed = pack_primitives(self.primitives)
        return cast_rays(self._packed, origins, directions)

    def raycast(self, origins, directions):
        """Distance to the first surface along each ray (inf when none) and that surface's class (0 when none).

        Exact: rays meet the primitives' analytic surfaces (tibki.sim.raycast, a Taichi kernel).
        """
        distance, which = self.cast(origins, directions)
        labels = np.zeros(len(which), np.int32)
        labels[which >= 0] = self.labels[which[which >= 0]]
        return distance, labels

    def mesh(self):
        """All primitives as one trimesh.Trimesh, faces coloured by class (tab10)."""
        import matplotlib
        import trimesh

        parts = [primitive.mesh() for primitive in self.primitives]
        colors = [np.tile(np.round(255 * np.array(matplotlib.colormaps["tab10"](p.label % 10))).astype(np.uint8),
                          (len(part.faces), 1)) for p, part in zip(self.primitives, parts)]
        mesh = trimesh.util.concatenate(parts)
        mesh.visual.face_colors = np.vstack(colors)
        return mesh

    def save_mesh(self, path) -> None:
        """Write mesh() as a binary PLY, atomically."""
        from ..io.fileio import atomic_write

        data = self.mesh().export(file_type="ply")
        atomic_write(path, lambda handle: handle.write(data))

    # --- files -------------------------------------------------------------------
    def to_json(self) -> str:
        """The world as JSON text."""
        return json.dumps({"name": self.name, "seed": self.seed, "half_size": self.half_size,
                           "primitives": [asdict(p) for p in self.primitives]}, indent=1)

    def save(self, path) -> None:
        """Write the world as JSON, atomically."""
        from ..io.fileio import atomic_write

        text = self.to_json().encode()
        atomic_write(path, lambda handle: handle.write(text))

    @classmethod
    def load(cls, path) -> "World":
        """A world from a JSON file written by save(); a bad file raises TibkiError naming it."""
        path = Path(path)
        try:
            values = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise TibkiError(f"cannot read world file '{path}': {exc}") from None
        if isinstance(values, dict) and "movers" in values:
            raise TibkiError(f"world file '{path}' is a moving world (tibki demo --world dynamic): only static "
                             f"worlds load as a World; its truth changes with time")
        try:
            primitives = [Primitive(kind=p["kind"], center=tuple(p["center"]), size=tuple(p["size"]),
                                    label=int(p["label"]), yaw=float(p.get("yaw", 0)), pitch=float(p.get("pitch", 0)))
                          for p in values["primitives"]]
            return cls(primitives, float(values["half_size"]), values.get("name", "custom"), int(values.get("seed", 0)))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise TibkiError(f"cannot read world file '{path}': {exc}") from None


# --- procedural worlds -----------------------------------------------------------------
def _ground(half: float) -> Primitive:
    return Primitive("box", (0.0, 0.0, -0.25), (2 * half + 2, 2 * half + 2, 0.5), GROUND)


def _clear_of_path(x: float, y: float, reach: float, path_radius: float, clearance: float) -> bool:
    """True when a footprint of radius `reach` at (x, y) stays `clearance` away from the circular drive."""
    return abs(math.hypot(x, y) - path_radius) > reach + clearance


def _scatter(rng, count: int, half: float, path_radius: float, reach: float, make) -> list:
    """`count` primitives from make(x, y) at random spots clear of the drive (rejection sampling)."""
    out, tries = [], 0
    while len(out) < count and tries < 1000 * count:
        tries += 1
        x, y = rng.uniform(-half + reach + 0.5, half - reach - 0.5, 2)
        if _clear_of_path(x, y, reach, path_radius, 1.2):
            out.append(make(x, y))
    return out


def yard(seed: int = 0, half: float = 16.0) -> World:
    """An outdoor yard: ground, a broken boundary wall, boxes, poles, spheres and ramps."""
    rng = np.random.default_rng(seed)
    path = 0.45 * half
    prims = [_ground(half)]
    for side in range(4):  # a wall on each side, with a gap
        gap = rng.uniform(-0.5 * half, 0.5 * half)
        for lo, hi in ((-half, gap - 1.5), (gap + 1.5, half)):
            length, mid = hi - lo, (hi + lo) / 2
            x, y = ((mid, half - 0.2) if side % 2 == 0 else (half - 0.2, mid))
            sign = 1 if side < 2 else -1
            size = (length, 0.4, 2.5) if side % 2 == 0 else (0.4, length, 2.5)
            prims.append(Primitive("box", (sign * x, sign * y, 1.25), size, WALL))
    prims += _scatter(rng, 10, half, path, 1.6, lambda x, y: _resting_box(x, y, rng, (0.6, 2.5), (0.4, 2.2)))
    prims += _scatter(rng, 8, half, path, 0.2, lambda x, y: Primitive(
        "cylinder", (x, y, 1.75), (0.12, 0.12, 3.5), POLE))
    prims += _scatter(rng, 4, half, path, 1.0, lambda x, y: Primitive(
        "sphere", (x, y, rng.uniform(0.6, 1.5)), (r := rng.uniform(0.4, 1.0), r, r), SPHERE))
    prims += _scatter(rng, 2, half, path, 2.2, lambda x, y: _ramp(x, y, rng))
    return World(prims, half, "yard", seed)


def _resting_box(x: float, y: float, rng, footprint, height) -> Primitive:
    """A box standing on the ground at (x, y), random footprint and height within the given ranges."""
    h = rng.uniform(*height)
    return Primitive("box", (x, y, h / 2), (*rng.uniform(*footprint, 2), h), BOX, yaw=rng.uniform(0, math.pi))


def _ramp(x: float, y: float, rng) -> Primitive:
    """A 4 m plank at 12–20° with its lower edge sunk into the ground."""
    pitch = math.radians(rng.uniform(12, 20))
    length, thickness = 4.0, 0.3
    z = length / 2 * math.sin(pitch) - thickness / 2
    return Primitive("box", (x, y, z), (length, 2.0, thickness), RAMP, yaw=rng.uniform(0, 2 * math.pi), pitch=-pitch)


def warehouse(seed: int = 0, half: float = 14.0) -> World:
    """A closed hall: ground, four walls, rows of shelving blocks, pillars and a ramp."""
    rng = np.random.default_rng(seed)
    path = 0.45 * half
    prims = [_ground(half)]
    for sign in (-1, 1):
        prims.append(Primitive("box", (0, sign * (half - 0.2), 2.0), (2 * half, 0.4, 4.0), WALL))
        prims.append(Primitive("box", (sign * (half - 0.2), 0, 2.0), (0.4, 2 * half, 4.0), WALL))
    for row in np.arange(-half + 2.5, half - 2.0, 3.2):
        for start in np.arange(-half + 2.0, half - 2.0, 4.5):
            length = rng.uniform(2.0, 3.8)
            x, y = start + length / 2, row
            if _clear_of_path(x, y, length / 2 + 0.4, path, 1.0) and rng.uniform() < 0.8:
                h = rng.uniform(1.5, 3.0)
                prims.append(Primitive("box", (x, y, h / 2), (length, 0.9, h), BOX))
    prims += _scatter(rng, 6, half, path, 0.3, lambda x, y: Primitive("cylinder", (x, y, 2.0), (0.25, 0.25, 4.0), POLE))
    prims += _scatter(rng, 1, half, path, 2.2, lambda x, y: _ramp(x, y, rng))
    return World(prims, half, "warehouse", seed)


def forest(seed: int = 0, half: float = 16.0) -> World:
    """Open ground with many trunks (poles) under spherical crowns, boulders and a ramp; no walls."""
    rng = np.random.default_rng(seed)
    path = 0.45 * half
    prims = [_ground(half)]
    for trunk in _scatter(rng, 22, half, path, 1.2, lambda x, y: Primitive(
            "cylinder", (x, y, 1.5), (r := rng.uniform(0.1, 0.3), r, 3.0), POLE)):
        prims.append(trunk)
        crown = rng.uniform(0.8, 1.3)
        prims.append(Primitive("sphere", (trunk.center[0], trunk.center[1], 3.0 + 0.6 * crown), (crown,) * 3, SPHERE))
    prims += _scatter(rng, 6, half, path, 0.8, lambda x, y: _resting_box(x, y, rng, (0.5, 1.5), (0.3, 1.0)))
    prims += _scatter(rng, 1, half, path, 2.2, lambda x, y: _ramp(x, y, rng))
    return World(prims, half, "forest", seed)


WORLDS = {"yard": yard, "warehouse": warehouse, "forest": forest}
WORLDS["default"] = yard


def make_world(name: str = "default", seed: int = 0, **options) -> World:
    """A procedural world by name (see WORLDS), reproducible from its seed."""
    if name not in WORLDS:
        raise TibkiError(f"unknown world {name!r}; choose one of {sorted(WORLDS)}")
    return WORLDS[name](seed=seed, **options)
