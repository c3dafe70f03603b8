"""Simulated worlds with exact geometry, a LiDAR cast exactly against them in Taichi, and scan writers.

    world = tibki.sim.make_world("default", seed=0)
    lidar = tibki.sim.Lidar(beams=32, azimuths=1024)
    scans = tibki.sim.simulate(world, lidar, tibki.sim.loop_trajectory(world, 10))   # Scan records

Casting rays needs Taichi initialised by the host (tibki.init() or ti.init); nothing here needs open3d.
"""
from .lidar import Lidar, simulate, simulate_scan
from .trajectory import loop_trajectory, station_poses
from .world import CLASS_NAMES, NUM_CLASSES, Primitive, World, make_world, WORLDS
from .writers import write_kitti, write_pcd_folder

__all__ = ["Lidar", "simulate", "simulate_scan", "loop_trajectory", "station_poses", "CLASS_NAMES",
           "NUM_CLASSES", "Primitive", "World", "make_world", "WORLDS", "write_kitti", "write_pcd_folder"]
