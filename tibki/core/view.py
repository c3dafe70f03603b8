"""MapView: a map read from the host's own Taichi kernels.

    view = bki_map.view()                 # after inserting scans; a data-oriented object

    @ti.kernel
    def move(x: ti.template(), v: ti.template(), dt: ti.f32):
        for i in x:
            nxt = x[i] + v[i] * dt
            if view.state(nxt) != tibki.OCCUPIED:     # stop at occupied voxels
                x[i] = nxt

    @ti.kernel
    def lidar(origin: ti.types.vector(3, ti.f32), dirs: ti.template(), ranges: ti.template()):
        for i in dirs:
            hit = view.raycast(origin, dirs[i], 30.0)  # (hit?, distance, free length)
            ranges[i] = hit[1]

Every method is a @ti.func of a point (a ti.Vector of the map's dimension, in metres). The
view reads the map's live field: what the map holds when a kernel runs is what it sees. The
map's geometry (offsets, resolution, priors, thresholds) is compiled into the host kernels
that use a view, so one view per map and kernel. A view must not outlive its map.
"""
import taichi as ti

from ..kernels.lookup import index_posterior, voxel_index
from ..kernels.states import FREE, OCCUPIED


@ti.data_oriented
class MapView:
    """Read-only @ti.func access to one BKIMap: posterior, state and class at a point, ray casts."""

    def __init__(self, bki_map):
        grid = bki_map.storage
        cfg = bki_map.config
        self.counts = grid.field
        self.address = grid.address
        self.dim = bki_map.dim
        self.resolution = float(bki_map.resolution)
        self.inv_resolution = 1.0 / self.resolution
        self.field_key_lo = tuple(int(v) for v in bki_map.field_key_lo)
        lo, hi = grid.index_bounds
        self.bounds_lo, self.bounds_hi = tuple(int(v) for v in lo), tuple(int(v) for v in hi)
        self.priors = tuple(float(p) for p in cfg.class_priors)
        self.state_rule = cfg.state_rule_vector()  # compiled in, as the priors
        self._map = bki_map

    @property
    def alive(self) -> bool:
        """Whether the map behind the view still exists (a view of a destroyed map reads garbage)."""
        return self._map.alive and self._map.storage.field is self.counts

    @ti.func
    def posterior(self, p):
        """(occupancy probability, its variance, state, class, observed) of the voxel holding p."""
        I, inside = voxel_index(p, self.inv_resolution, self.field_key_lo, self.bounds_lo, self.bounds_hi)
        return index_posterior(self.counts, self.address, I, inside, self.bounds_lo, self.priors, self.state_rule)

    @ti.func
    def probability(self, p) -> ti.f32:
        """Occupancy probability 1 − α₀/Σα at p (the prior where nothing was observed)."""
        prob, _, _, _, _ = self.posterior(p)
        return prob

    @ti.func
    def variance(self, p) -> ti.f32:
        """Variance of the occupancy probability at p."""
        _, var, _, _, _ = self.posterior(p)
        return var

    @ti.func
    def state(self, p) -> ti.i32:
        """FREE (0), OCCUPIED (1) or UNKNOWN (2) at p."""
        _, _, state, _, _ = self.posterior(p)
        return state

    @ti.func
    def label(self, p) -> ti.i32:
        """Class of largest α at p (0: free)."""
        _, _, _, label, _ = self.posterior(p)
        return label

    @ti.func
    def raycast(self, origin, direction, max_distance):
        """March from origin along the unit direction, voxel by voxel (Amanatides–Woo).

        Returns ti.Vector([hit, distance, free_length]): hit 1.0 when an OCCUPIED voxel starts
        within max_distance, distance to where the ray enters it (max_distance when none), and
        free_length, how far the ray runs through FREE voxels before the first voxel that is not
        free (occupied, unknown or unobserved), capped at max_distance.
        """
        dim = ti.static(self.dim)
        res = ti.static(self.resolution)
        key = ti.Vector([0] * dim)
        step = ti.Vector([0] * dim)
        t_max = ti.Vector([0.0] * dim)
        t_delta = ti.Vector([0.0] * dim)
        for a in ti.static(range(dim)):
            scaled = origin[a] * self.inv_resolution
            key[a] = ti.cast(ti.floor(scaled), ti.i32)
            t_max[a] = 3.0e38
            t_delta[a] = 3.0e38
            if direction[a] > 0:
                step[a] = 1
                t_max[a] = (key[a] + 1 - scaled) * res / direction[a]
                t_delta[a] = res / direction[a]
            elif direction[a] < 0:
                step[a] = -1
                t_max[a] = (key[a] - scaled) * res / direction[a]
                t_delta[a] = -res / direction[a]
        t = 0.0
        hit = 0.0
        distance = max_distance
        free_length = -1.0
        while t <= max_distance:
            centre = (key.cast(ti.f32) + 0.5) * res
            state = self.state(centre)
            if state == OCCUPIED:
                hit = 1.0
                distance = t
                break
            if state != FREE and free_length < 0.0:
                free_length = t
            axis = 0
            for a in ti.static(range(1, dim)):
                if t_max[a] < t_max[axis]:
                    axis = a
            t = t_max[axis]
            key[axis] += step[axis]
            t_max[axis] += t_delta[axis]
        if free_length < 0.0:  # every voxel before the hit (or max_distance) was free
            free_length = distance
        return ti.Vector([hit, distance, free_length])
