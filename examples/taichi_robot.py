"""A small Taichi simulation with a tibki map inside it.

A robot drives round a procedural yard, fusing a simulated LiDAR scan into the map at every
step. The host program's own Taichi kernels read the map through a MapView each step:
- dust particles drift with the wind and stop where the map says occupied;
- a virtual 2-D LiDAR ray-casts the map at the robot's pose, and its ranges are compared with
  the true ranges of the world, so one can watch the map converge.

    python examples/taichi_robot.py [--steps 12] [--particles 20000]
"""
import argparse

import numpy as np
import taichi as ti

import tibki
from tibki import sim


@ti.data_oriented
class Simulation:
    """The host's state: particles and the virtual LiDAR, as Taichi fields it owns."""

    def __init__(self, particles: int, beams: int, half: float, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.position = ti.Vector.field(3, ti.f32, particles)
        self.velocity = ti.Vector.field(3, ti.f32, particles)
        self.stopped = ti.field(ti.i32, particles)
        self.ranges = ti.field(ti.f32, beams)
        self.directions = ti.Vector.field(3, ti.f32, beams)
        self.position.from_numpy(np.column_stack([rng.uniform(-half, half, (particles, 2)),
                                                  rng.uniform(0.2, 2.0, particles)]).astype(np.float32))
        wind = np.column_stack([rng.normal(0.6, 0.3, (particles, 2)), np.zeros(particles)])
        self.velocity.from_numpy(wind.astype(np.float32))
        angle = np.linspace(0, 2 * np.pi, beams, endpoint=False)
        self.directions.from_numpy(np.column_stack([np.cos(angle), np.sin(angle), np.zeros(beams)]).astype(np.float32))

    @ti.kernel
    def drift(self, view: ti.template(), dt: ti.f32) -> ti.i32:
        """Move every particle unless its next position is occupied; returns how many moved."""
        moved = 0
        for i in self.position:
            nxt = self.position[i] + self.velocity[i] * dt
            if view.state(nxt) == tibki.OCCUPIED:
                self.stopped[i] = 1
            else:
                self.position[i] = nxt
                moved += 1
        return moved

    @ti.kernel
    def virtual_lidar(self, view: ti.template(), origin: ti.types.vector(3, ti.f32), max_range: ti.f32):
        """Range to the first occupied voxel of the map along each beam (max_range when none)."""
        for b in self.directions:
            self.ranges[b] = view.raycast(origin, self.directions[b], max_range)[1]


def main(args=None) -> dict:
    """Run the simulation; returns the last step's numbers."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--particles", type=int, default=20000)
    parser.add_argument("--beams", type=int, default=16)
    parser.add_argument("--azimuths", type=int, default=512)
    parser.add_argument("--threads", type=int, default=0)
    opts = parser.parse_args(args)
    if not tibki.taichi_initialized():
        tibki.init("cpu", threads=opts.threads)   # the host program's ti.init
    world = sim.make_world("yard", seed=0)
    lidar = sim.Lidar(beams=opts.beams, azimuths=opts.azimuths, fov_up=10.0, fov_down=-15.0)
    simulation = Simulation(opts.particles, 180, world.half_size - 1.0)
    # pool_blocks: where the backend has no pointer SNodes (Vulkan, Metal, OpenGL) the map is a pool of
    # blocks that cannot grow while this view's kernels hold it; the yard needs ~9,000 (36 MB).
    bki_map = tibki.BKIMap(tibki.MapConfig(max_range=lidar.max_range, pool_blocks=16384))
    view = bki_map.view()
    rng = np.random.default_rng(1)
    poses = sim.loop_trajectory(world, opts.steps, fraction=0.5)
    row = {}
    print(f"{'step':>4} {'moved':>7} {'stopped':>8} {'lidar |error| median':>21} {'beams hit':>10}")
    for step, pose in enumerate(poses):
        sim.simulate_scan(world, lidar, pose, rng, step).insert_into(bki_map, out_of_extent="drop")
        moved = simulation.drift(view, 0.5)
        origin = pose[:3, 3].astype(np.float32)
        simulation.virtual_lidar(view, ti.Vector(origin.tolist()), 20.0)
        virtual = simulation.ranges.to_numpy()
        truth, _ = world.raycast(origin, simulation.directions.to_numpy())
        seen = (virtual < 20.0) & (truth < 20.0)
        error = float(np.median(np.abs(virtual[seen] - truth[seen]))) if seen.any() else float("nan")
        row = {"step": step, "moved": int(moved), "stopped": int(simulation.stopped.to_numpy().sum()),
               "median_error_m": error, "beams_hit": int(seen.sum())}
        print(f"{step:>4} {row['moved']:>7} {row['stopped']:>8} {error:>21.3f} {row['beams_hit']:>10}")
    positions = simulation.position.to_numpy()
    row["particles_in_occupied"] = int(np.sum(bki_map.query(positions).state == tibki.OCCUPIED))
    bki_map.destroy()
    return row


if __name__ == "__main__":
    main()
