"""Scene flow from the scans themselves: each moving-class object's rigid motion to the next scan.

For D-BKI's model only the flow of points of moving classes counts (tibki/models/flow.py), so that is
what is estimated; every other point gets flow 0. For scan t, in the world frame:
1. its points of each moving class are clustered (DBSCAN, Open3D: points within `cluster_gap` of each
   other; with `min_points` 1 every point is in one); a cluster of fewer than `small_cluster` points that
   lies on surfaces both neighbouring scans see keeps flow 0 (`on_surfaces`);
2. each cluster is registered (ICP, Open3D) against the next scan and against the previous one, in two
   ways each: where it is, against all that scan's points (point to plane: a parked car, or a cluster of
   mislabelled points on a wall, fits what is there), and against that scan's points of its class, from
   no motion and from the shift that brings its centroid onto each of the `guesses` nearest clusters of
   its class within `max_step` (a first pass with COARSE_ICP times the distance pulls a guess in, the
   second fits); the previous scan's motions are inverted (constant velocity);
3. every candidate is scored on both neighbours: the share of the cluster's points it brings within
   `icp_distance` of the next scan's points (and its inverse, of the previous scan's), and their inlier
   RMSE, the previous scan weighted by BACKWARD_WEIGHT (the first and last scans have one neighbour; one
   without points of the class near the cluster is left out). A candidate that moves
   the cluster's centre farther than `max_step`, or up or down by more than `max_climb`, does not compete.
   `best_fit` picks: the still fit where it matches STILL_FITNESS of the points about as closely as the
   closest fit; else the most points matched, then the closest, then the smallest motion (a wall's stray
   labels fit the wall shifted along it as well as where they are); none when fewer than `min_fitness`
   of the points match;
4. a point's flow is its rigid motion: T·p − p (metres per scan interval, as D-BKI's flow files), unless
   the motion moves no point of the cluster by `min_step`.
A cluster without a winner keeps flow 0.
"""
from dataclasses import dataclass, field

import numpy as np

from ..io.open3d_support import import_open3d

COARSE_ICP = 3.0  # the first ICP pass matches points this many icp_distances apart: a starting shift off by a
# partial view's centroid bias is pulled in before the fine pass
STILL_FITNESS, STILL_STEP = 0.8, 1.0  # the fit where it is wins at this share matched, this step (m) at most
BACKWARD_WEIGHT = 0.33  # the previous scan's score counts this much beside the next scan's: a tie-breaker that
# sinks chance fits (which fit one neighbour only), without losing objects that start or stop
FITNESS_TIE = 0.05  # fits whose matched shares differ by less match as many points …
RMSE_TIE = 0.02  # m: … and those whose inlier RMSE differs by less match them as closely: the smaller motion wins


def open3d():
    """The open3d module (its clustering and ICP), or TibkiError saying why it cannot be imported."""
    return import_open3d("--flow estimate's clustering and registration")


@dataclass(frozen=True)
class FlowEstimation:
    """How scene flow is estimated (see the module's docstring).

    moving_classes: the classes ≥ 1 whose points may move (the map's moving classes);
    cluster_gap (m): DBSCAN's radius; min_points: DBSCAN's core size;
    max_step (m): the farthest an object moves in one scan interval (4 m: 40 m/s at 10 Hz, 20 m/s at 5 Hz);
    icp_distance (m): how far a point's match may lie; min_fitness: the share of a cluster's points that
    must match; guesses: how many of the next scan's clusters give a starting shift;
    small_cluster: smaller clusters (a far car's few returns, or stray labels) are registered only where they
    do not lie on surfaces both neighbouring scans see (`on_surfaces`: a point fits anywhere, so stray labels
    on a wall would move with any shift); max_climb (m): fits that move a cluster's centre up or down by more
    in one scan interval are no match (street objects move on the ground); min_step (m): a motion that moves
    no point of the cluster this far is none (ICP slides static surfaces by centimetres to decimetres; on
    KITTI 10–20 % of the objects' points got 0.05–0.3 m; the prediction exp(−f²) of a flow below 0.2 m is
    within 4 % of none).
    """

    moving_classes: tuple
    cluster_gap: float = 0.5
    min_points: int = 1
    max_step: float = 4.0
    icp_distance: float = 0.3
    min_fitness: float = 0.3
    guesses: int = 3
    small_cluster: int = 8
    max_climb: float = 0.5
    min_step: float = 0.2

    def __post_init__(self):
        from ..core.errors import ConfigError

        classes = tuple(int(c) for c in self.moving_classes if int(c) >= 1)
        if not classes:
            raise ConfigError("scene-flow estimation needs moving classes ≥ 1 (e.g. --moving-classes 0,4,5): "
                              "it registers the objects of those classes")
        object.__setattr__(self, "moving_classes", classes)
        for name in ("cluster_gap", "max_step", "icp_distance", "max_climb", "min_step"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"scene-flow estimation's {name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.min_fitness <= 1.0 or self.min_points < 1 or self.guesses < 0:
            raise ConfigError(f"scene-flow estimation needs min_fitness in [0, 1], min_points ≥ 1, guesses ≥ 0, got "
                              f"{self.min_fitness}, {self.min_points}, {self.guesses}")


@dataclass
class ObjectPoints:
    """One scan's points of the moving classes, world frame, clustered: per class, its points and the
    cluster of each (−1: none); and all the scan's points (what another scan's objects register against)."""

    scene: np.ndarray  # (N, 3) float64: every point of the scan
    points: dict  # class → (n, 3) float64
    members: dict  # class → (n,) int cluster ids
    where: dict  # class → (n,) indices into the scan's points
    _centres: dict = field(default_factory=dict, repr=False)  # class → (centroids, sizes), made when first asked
    _tree: object = field(default=None, repr=False)  # a KD-tree of `scene`, made when first asked

    def clusters(self, label: int):
        """(cluster id, its points) of one class."""
        members = self.members.get(label)
        if members is None:
            return []
        return [(c, self.points[label][members == c]) for c in range(int(members.max()) + 1)]

    def share_on_surfaces(self, points: np.ndarray, distance: float) -> float:
        """The share of `points` that have one of this scan's points within `distance`."""
        o3d = open3d()

        if self._tree is None:
            self._tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.scene)))
        near = [self._tree.search_radius_vector_3d(p, distance)[0] > 0 for p in np.asarray(points, np.float64)]
        return float(np.mean(near)) if near else 0.0

    def centres(self, label: int, smallest: int = 1) -> np.ndarray:
        """(clusters, 3) centroids of one class's clusters of at least `smallest` points."""
        if label not in self._centres:
            clusters = self.clusters(label)
            self._centres[label] = (np.array([p.mean(axis=0) for _, p in clusters]).reshape(-1, 3),
                                    np.array([len(p) for _, p in clusters], np.int64))
        centres, sizes = self._centres[label]
        return centres[sizes >= smallest]


def object_points(points: np.ndarray, labels: np.ndarray, settings: FlowEstimation) -> ObjectPoints:
    """The scan's points (world frame) of each moving class, clustered by DBSCAN."""
    o3d = open3d()

    by_class, members, where = {}, {}, {}
    for label in settings.moving_classes:
        index = np.flatnonzero(labels == label)
        if len(index) == 0:
            continue
        chosen = np.asarray(points[index], np.float64)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(chosen))
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            ids = np.asarray(cloud.cluster_dbscan(settings.cluster_gap, settings.min_points, print_progress=False))
        by_class[label], members[label], where[label] = chosen, ids, index
    return ObjectPoints(np.asarray(points, np.float64), by_class, members, where)


def estimate_flow(current: ObjectPoints, count: int, following: ObjectPoints = None, previous: ObjectPoints = None,
                  settings: FlowEstimation = None) -> np.ndarray:
    """(count, 3) float64 world-frame flow of a scan of `count` points whose moving-class objects are
    `current`, from the next scan's objects (`following`) and the previous scan's (module docstring).
    Either may be None (the first or last scan)."""
    flow = np.zeros((count, 3), np.float64)
    for label in current.points:
        for cluster, points in current.clusters(label):
            if len(points) < settings.small_cluster and on_surfaces(points, following, previous, settings):
                continue  # a few stray labels on a wall, or a standing object's few returns
            motion = object_motion(points, following, previous, label, settings)
            if motion is None:
                continue
            moved = points @ motion[:3, :3].T + motion[:3, 3] - points
            if np.max(np.linalg.norm(moved, axis=1)) >= settings.min_step:
                flow[current.where[label][current.members[label] == cluster]] = moved
    return flow


def on_surfaces(points: np.ndarray, following: ObjectPoints, previous: ObjectPoints, settings: FlowEstimation) -> bool:
    """Whether STILL_FITNESS of the points have points of each neighbouring scan within icp_distance (of any
    class): what lies on a surface that stays."""
    near = [other.share_on_surfaces(points, settings.icp_distance) for other in (following, previous) if other]
    return bool(near) and min(near) >= STILL_FITNESS


def object_motion(points: np.ndarray, following: ObjectPoints, previous: ObjectPoints, label: int,
                  settings: FlowEstimation):
    """The 4×4 rigid motion of a cluster's points over the next scan interval, or None.

    Each neighbouring scan gives candidate motions (`trial_motions`: the cluster where it is, and moved onto
    that scan's objects of its class); the previous scan's are inverted (constant velocity). Every candidate
    is scored on both neighbours at once, the next scan's points against the motion, the previous scan's
    against its inverse: the share of points matched and their RMSE, the previous scan's weighted by
    BACKWARD_WEIGHT; a neighbour with no points of the class near the cluster (it is hidden there, or
    gone) is left out of the score. A motion that fits one neighbour by chance (the cluster shifted onto
    another car, a tree's sparse points onto other sparse points) fits the other badly. `best_fit` picks."""
    source = _cloud(points)
    centre = points.mean(axis=0)
    sides, candidates = [], []
    for other, forward in ((following, True), (previous, False)):
        near = None if other is None else _near(points, centre, other, label, settings)
        if near is None:
            continue
        if near[1] is not None:  # a neighbour without objects of the class near says nothing of where it went
            sides.append((near[0], forward))
        for motion, still in trial_motions(source, centre, near, other, label, settings):
            candidates.append((motion if forward else np.linalg.inv(motion), still))
    if not sides:
        return None
    fits = []
    for motion, still in candidates:
        shift = centre @ motion[:3, :3].T + motion[:3, 3] - centre
        step = float(np.linalg.norm(shift))
        if step > settings.max_step or abs(shift[2]) > settings.max_climb:
            continue
        scores = [_scored(source, scene, motion if forward else np.linalg.inv(motion), settings.icp_distance)
                  for scene, forward in sides]
        weights = [1.0 if forward else BACKWARD_WEIGHT for _, forward in sides]
        fitness, rmse = (float(np.average(column, weights=weights)) for column in zip(*scores))
        fits.append((fitness, rmse, step, motion, still))
    return best_fit(fits, settings.min_fitness)


def _near(points: np.ndarray, centre: np.ndarray, other: ObjectPoints, label: int, settings: FlowEstimation):
    """(the other scan's points near the cluster, with normals; its points of the class there, or None), or
    None when it has none near."""
    radius = float(np.max(np.linalg.norm(points - centre, axis=1)))
    reach = radius + settings.max_step + COARSE_ICP * settings.icp_distance
    scene = other.scene[np.linalg.norm(other.scene - centre, axis=1) <= reach]
    if len(scene) == 0:
        return None
    scene = _cloud(scene)
    scene.estimate_normals(_normal_search(settings))  # the still trial fits point to plane
    objects = other.points.get(label)
    if objects is not None:
        objects = objects[np.linalg.norm(objects - centre, axis=1) <= reach]
    return scene, (_cloud(objects) if objects is not None and len(objects) else None)


def trial_motions(source, centre: np.ndarray, near, other: ObjectPoints, label: int, settings: FlowEstimation):
    """[(4×4 motion onto the other scan, whether it is the still trial)]: the cluster fitted where it is, to all
    the other scan's points near it (point to plane, so that a surface does not slide along itself), and
    fitted to that scan's objects of its class from no motion and from each starting shift (a first pass
    with COARSE_ICP times the distance pulls a guess in, the second fits)."""
    scene, objects = near
    trials = [(_icp(source, scene, np.zeros(3), (settings.icp_distance,), to_plane=True), True)]
    if objects is not None:
        distances = (COARSE_ICP * settings.icp_distance, settings.icp_distance)
        trials += [(_icp(source, objects, shift, distances), False)
                   for shift in starting_shifts(centre, len(source.points), other, label, settings)]
    return trials


def best_fit(fits: list, min_fitness: float):
    """The motion of the best of (fitness, inlier RMSE, step, motion, still) fits, or None. The still fit, the
    cluster fitted where it is, wins when it matches STILL_FITNESS of the points within RMSE_TIE of the
    closest fit (a car that stands fits itself; one that moves does not, and one that creeps is fitted to
    its motion by that ICP; one that moved half its ICP distance is matched, but not closely). Else the most
    points matched; of fits within FITNESS_TIE of that, the closest matches; of fits within RMSE_TIE of
    those, the smallest step (a surface fits itself shifted along it as well as where it is)."""
    if not fits or max(f[0] for f in fits) < min_fitness:
        return None
    closest = min(f[1] for f in fits if f[0] >= min_fitness)
    for fitness, rmse, step, motion, still in fits:
        if still and fitness >= STILL_FITNESS and step <= STILL_STEP and rmse <= closest + RMSE_TIE:
            return motion
    best = max(f[0] for f in fits)
    matched = [f for f in fits if f[0] >= best - FITNESS_TIE]
    closest = min(f[1] for f in matched)
    return min((f for f in matched if f[1] <= closest + RMSE_TIE), key=lambda f: f[2])[3]


def _cloud(points: np.ndarray):
    o3d = open3d()

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _normal_search(settings: FlowEstimation):
    o3d = open3d()

    return o3d.geometry.KDTreeSearchParamHybrid(radius=COARSE_ICP * settings.icp_distance, max_nn=20)


def _icp(source, target, shift: np.ndarray, distances: tuple, to_plane: bool = False) -> np.ndarray:
    """The 4×4 motion ICP finds from a translation, one pass per distance: point to point, or point to plane
    (the target has normals), which leaves a surface where it is rather than sliding it along itself."""
    o3d = open3d()

    motion = np.eye(4)
    motion[:3, 3] = shift
    registration = o3d.pipelines.registration
    method = (registration.TransformationEstimationPointToPlane() if to_plane
              else registration.TransformationEstimationPointToPoint())
    criteria = registration.ICPConvergenceCriteria(max_iteration=30)
    for distance in distances:
        motion = np.asarray(registration.registration_icp(source, target, distance, motion, method,
                                                          criteria).transformation)
    return motion


def _scored(source, scene, motion: np.ndarray, distance: float):
    """(fitness, inlier RMSE) of a motion against the other scan's points near the cluster: every trial is
    scored on the same target."""
    o3d = open3d()

    result = o3d.pipelines.registration.evaluate_registration(source, scene, distance, motion)
    return float(result.fitness), float(result.inlier_rmse)


def starting_shifts(centre: np.ndarray, size: int, other: ObjectPoints, label: int, settings: FlowEstimation) -> list:
    """No motion, and the shift of `centre` (of a cluster of `size` points) onto each of the `guesses` nearest
    centroids of the other scan's clusters of the class with at least half as many points, within max_step."""
    shifts = [np.zeros(3)]
    offsets = other.centres(label, max(1, size // 2)) - centre
    distance = np.linalg.norm(offsets, axis=1)
    for i in np.argsort(distance)[:settings.guesses]:
        if distance[i] <= settings.max_step:
            shifts.append(offsets[i])
    return shifts
