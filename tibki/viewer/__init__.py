"""A 3-D viewer of maps (`tibki view MAP.npz`): occupied voxels coloured by class, height, probability or
variance, free and unknown voxels on demand, the sensor trajectory; interactive, or headless into a PNG
(--screenshot). scene.py decides what is drawn (numpy only); polyscope_view.py draws it (the extra
tibki[view])."""
from .scene import DEFAULT_MAX_VOXELS, VoxelLayer, level_of_detail, map_layers, trajectory_near

__all__ = ["DEFAULT_MAX_VOXELS", "VoxelLayer", "level_of_detail", "map_layers", "trajectory_near"]
