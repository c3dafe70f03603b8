"""Simulated worlds with exact geometry, a LiDAR cast exactly against them in Taichi, and scan writers.

    world = tibki.sim.make_world("default", seed=0)
    lidar = tibki.sim.Lidar(beams=32, azimuths=1024)
    scans = tibki.sim.simulate(world, lidar, tibki.sim.loop_trajectory(world, 10))   # Scan records

A world that moves: `tibki.sim.street()` is a DynamicWorld (movers on known paths); its scans
carry the exact scene flow of every point (Scan.flow) and `world.at(t)` is the World at time t.
`tibki.sim.town()` with `town_drive(world)` is a drive at a car's speed and a LiDAR's frame rate, for odometry.
`tibki.sim.moving_scene(layout, seed, sensor)` is one of a family of moving worlds (a street, a crossing, a
parking lot; cars that turn, stop and start, leave their places; a moving or a standing sensor), on which
benchmarks/study_dynamic.py chooses and reports the scene-flow model's defaults.

    world = tibki.sim.street(scan_period=0.2)
    scans = tibki.sim.simulate(world, lidar, world.sensor_poses(20))

Casting rays needs Taichi initialised by the host (tibki.init() or ti.init); nothing here needs open3d.
"""
from .lidar import Lidar, simulate, simulate_scan
from .moving import (CAR, DYNAMIC_CLASS_NAMES, DYNAMIC_NUM_CLASSES, MOVING_CLASSES, PEDESTRIAN, DynamicWorld, Mover,
                     Waypoints, straight)
from .traffic import DYNAMIC_WORLDS, street
from .scenes import moving_scene, scene_family
from .town import town, town_drive
from .trajectory import loop_trajectory, station_poses
from .world import CLASS_NAMES, NUM_CLASSES, Primitive, World, make_world, WORLDS
from .writers import write_kitti, write_pcd_folder

__all__ = ["Lidar", "simulate", "simulate_scan", "loop_trajectory", "station_poses", "CLASS_NAMES",
           "NUM_CLASSES", "Primitive", "World", "make_world", "WORLDS", "write_kitti", "write_pcd_folder", "CAR",
           "PEDESTRIAN", "DYNAMIC_CLASS_NAMES", "DYNAMIC_NUM_CLASSES", "MOVING_CLASSES", "DynamicWorld", "Mover",
           "Waypoints", "straight", "DYNAMIC_WORLDS", "street", "town", "town_drive", "moving_scene", "scene_family"]
