"""A world that moves: rigid primitives translated along known waypoints, the scene at any time,
and the exact scene flow of a surface point between two times.

A `Mover` is a primitive (its shape, class and orientation) whose centre follows a piecewise-linear
path of (time, position) waypoints; before the first waypoint and after the last it stands still.
Motion is pure translation, so every point of a mover's surface moves by the same displacement:
the scene flow of a LiDAR return on it from time t to time t + Δ is centre(t + Δ) − centre(t),
exactly (0 for the static scene). `DynamicWorld.at(t)` is an ordinary World (static primitives
first, then the movers where they are at t), so exact ray casting and exact voxel truth
(tibki.evaluation.truth.world_truth) apply to the world at any time unchanged.

The moving classes come after the static world's classes, so that static worlds keep their
class numbers: DYNAMIC_CLASS_NAMES = CLASS_NAMES + ("car", "pedestrian").
"""
import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Optional

import numpy as np

from ..core.errors import TibkiError
from .trajectory import pose_matrix
from .world import CLASS_NAMES, Primitive, World

DYNAMIC_CLASS_NAMES = CLASS_NAMES + ("car", "pedestrian")
DYNAMIC_NUM_CLASSES = len(DYNAMIC_CLASS_NAMES)  # free space is class 0
CAR, PEDESTRIAN = len(CLASS_NAMES), len(CLASS_NAMES) + 1
MOVING_CLASSES = (CAR, PEDESTRIAN)


@dataclass
class Waypoints:
    """A piecewise-linear path: position (x, y, z) at each of the strictly increasing times (s);
    held at the first position before the first time and at the last after the last."""

    times: tuple
    positions: tuple

    def __post_init__(self):
        times = np.asarray(self.times, np.float64).reshape(-1)
        positions = np.asarray(self.positions, np.float64)
        if len(times) < 1 or positions.shape != (len(times), 3):
            raise TibkiError(f"waypoints need one (x, y, z) position per time; got {len(times)} times and "
                             f"positions of shape {positions.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))) or np.any(np.diff(times) <= 0):
            raise TibkiError(f"waypoint times must be finite and strictly increasing and positions finite; got "
                             f"times {times.tolist()}")
        self.times, self.positions = tuple(times.tolist()), tuple(map(tuple, positions.tolist()))

    def at(self, t: float) -> np.ndarray:
        """(3,) position at time t."""
        times, positions = np.asarray(self.times), np.asarray(self.positions)
        return np.array([np.interp(t, times, positions[:, axis]) for axis in range(3)])

    def heading(self, t: float) -> float:
        """Yaw (rad) of the direction of travel at time t: of the segment t lies on (the first or last
        segment outside the times); while standing (a segment without horizontal motion), of the last
        moving segment before it, else of the first after it; 0 when the path never moves."""
        if len(self.times) == 1:
            return 0.0
        steps = np.diff(np.asarray(self.positions)[:, :2], axis=0)
        moving = np.flatnonzero(np.hypot(steps[:, 0], steps[:, 1]) > 1e-9)
        if len(moving) == 0:
            return 0.0
        segment = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        earlier = moving[moving <= segment]
        segment = int(earlier[-1]) if len(earlier) else int(moving[0])
        return math.atan2(steps[segment, 1], steps[segment, 0])


def straight(start, velocity, duration: float = 60.0, t0: float = 0.0) -> Waypoints:
    """Constant velocity (m/s) from `start` at time t0 for `duration` seconds (then standing still)."""
    start, velocity = np.asarray(start, np.float64), np.asarray(velocity, np.float64)
    return Waypoints((t0, t0 + duration), (start, start + velocity * duration))


@dataclass
class Mover:
    """A rigid primitive whose centre follows `path` (its own `center` is ignored). It translates,
    keeping the primitive's yaw and pitch; with `turns`, its yaw is the path's heading plus the
    primitive's yaw (a car that steers round a corner; the heading is constant along each segment)."""

    primitive: Primitive
    path: Waypoints
    turns: bool = False

    def yaw_at(self, t: float) -> float:
        """The solid's yaw (rad) at time t."""
        return self.primitive.yaw + (self.path.heading(t) if self.turns else 0.0)

    def at(self, t: float) -> Primitive:
        """The primitive where it is at time t."""
        return replace(self.primitive, center=tuple(self.path.at(t).tolist()), yaw=self.yaw_at(t))

    def displacement(self, t0: float, t1: float, points=None) -> np.ndarray:
        """Displacement from time t0 to t1: (3,) of every point of a solid that does not turn; with
        `points` (N, 3) on the solid at t0, (N, 3) of each: the rigid motion c1 + Rz(Δyaw)(p − c0) − p."""
        c0, c1 = self.path.at(t0), self.path.at(t1)
        if points is None:
            return c1 - c0
        points = np.asarray(points, np.float64).reshape(-1, 3)
        turn = self.yaw_at(t1) - self.yaw_at(t0)
        c, s = math.cos(turn), math.sin(turn)
        offset = points - c0
        moved = np.column_stack([c * offset[:, 0] - s * offset[:, 1], s * offset[:, 0] + c * offset[:, 1],
                                 offset[:, 2]])
        return c1 + moved - points


@dataclass
class DynamicWorld:
    """A static World, the movers in it, the sensor's path, and the scan period (s): scan i is
    taken at time i · scan_period, and its flow is the motion until the next scan."""

    static: World
    movers: list
    sensor_path: Optional[Waypoints] = None
    scan_period: float = 0.1
    name: str = "dynamic"
    seed: int = 0
    num_classes: int = DYNAMIC_NUM_CLASSES
    _frames: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # World at t, cached

    def __post_init__(self):
        if not (math.isfinite(self.scan_period) and self.scan_period > 0):
            raise TibkiError(f"scan_period must be a positive number of seconds, got {self.scan_period}")
        labels = [m.primitive.label for m in self.movers]
        if any(not 1 <= label < self.num_classes for label in [*labels, *self.static.labels.tolist()]):
            raise TibkiError(f"primitive classes must lie in 1 … {self.num_classes - 1}")

    @property
    def half_size(self) -> float:
        """Half-width of the site (m), the static world's."""
        return self.static.half_size

    def scan_time(self, index: int) -> float:
        """Time (s) of scan `index`."""
        return index * self.scan_period

    def at(self, t: float) -> World:
        """The world at time t: the static primitives, then every mover where it is at t."""
        key = float(t)
        if key not in self._frames:
            self._frames[key] = World(list(self.static.primitives) + [m.at(t) for m in self.movers],
                                      self.static.half_size, f"{self.name}@{key:g}s", self.seed)
        return self._frames[key]

    def movers_at(self, t: float) -> World:
        """The movers alone, where they are at time t (for the regions they have swept)."""
        return World([m.at(t) for m in self.movers], self.static.half_size, f"{self.name} movers@{t:g}s", self.seed)

    def flow_of(self, which, t0: float, t1: float, points=None) -> np.ndarray:
        """(N, 3) displacement from t0 to t1 of the surface points on primitives `which` (indices
        into at(t0).primitives, as the ray caster returns them): a mover's displacement, 0 for static
        primitives and for −1 (no surface). A mover that turns needs the points (N, 3) at t0: each
        point's own rigid motion."""
        which = np.asarray(which, np.int64)
        statics = len(self.static.primitives)
        moves = np.zeros((statics + len(self.movers) + 1, 3))  # last row: no surface (index −1)
        for i, mover in enumerate(self.movers):
            moves[statics + i] = mover.displacement(t0, t1)
        flow = moves[which]
        for i, mover in enumerate(self.movers):
            if mover.turns:
                if points is None:
                    raise TibkiError(f"mover {i} of world '{self.name}' turns: its flow needs the points")
                on = which == statics + i
                flow[on] = mover.displacement(t0, t1, np.asarray(points)[on])
        return flow

    def sensor_poses(self, scans: int, height: float = 1.7) -> list:
        """4×4 sensor-to-world poses at the first `scans` scan times along sensor_path, level,
        heading along the path, `height` metres above the path's z."""
        if self.sensor_path is None:
            raise TibkiError(f"world '{self.name}' has no sensor path")
        poses = []
        for i in range(scans):
            t = self.scan_time(i)
            x, y, z = self.sensor_path.at(t)
            poses.append(pose_matrix(x, y, z + height, self.sensor_path.heading(t)))
        return poses

    def to_json(self) -> str:
        """The world as JSON text: the static world, the movers and their paths, the scan period."""
        return json.dumps({"name": self.name, "seed": self.seed, "scan_period": self.scan_period,
                           "static": json.loads(self.static.to_json()),
                           "movers": [{"primitive": asdict(m.primitive), "path": asdict(m.path), "turns": m.turns}
                                      for m in self.movers],
                           "sensor_path": asdict(self.sensor_path) if self.sensor_path else None}, indent=1)

    def save(self, path) -> None:
        """Write the world as JSON, atomically."""
        from ..io.fileio import atomic_write

        text = self.to_json().encode()
        atomic_write(path, lambda handle: handle.write(text))
