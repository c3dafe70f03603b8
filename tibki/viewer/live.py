"""`tibki fuse --visualize`: the scans and the map growing in a Polyscope window while a run fuses, as
kiss-icp shows its odometry. Each scan is drawn in the world frame as it is fused, with the trajectory
so far; the map's occupied voxels are redrawn every `map_every` scans (extracting a map costs more
than fusing a scan)."""
import numpy as np

from ..core.scan_input import apply_pose
from .polyscope_view import aim, register_layer, register_trajectory, start, write_screenshot
from .scene import DEFAULT_MAX_VOXELS, map_layers

SCAN_COLOR = (0.95, 0.35, 0.1)


class LiveView:
    """Draw a fusion run as it goes: scan(scan) after each fused scan, with the map it went into."""

    def __init__(self, color_by: str = "height", map_every: int = 10, headless: bool = False,
                 max_voxels: int = DEFAULT_MAX_VOXELS, screenshot=None):
        self.ps = start(headless)
        self.screenshot = screenshot  # a PNG of the last frame, written by finish()
        self.color_by, self.map_every, self.max_voxels = color_by, max(1, map_every), max_voxels
        self.positions, self.scans = [], 0
        self.aimed = False

    def scan(self, scan, bki_map) -> None:
        """Show a scan just fused into bki_map (and the map, every map_every scans), then let the window
        handle its events for a frame."""
        ps = self.ps
        pose = np.asarray(scan.pose, np.float64)
        points = np.asarray(scan.points, np.float64)
        if not scan.world_frame:
            points = apply_pose(points, pose, 3)[0]
        self.positions.append(pose[:3, 3])
        self.scans += 1
        if len(points):
            cloud = ps.register_point_cloud("scan", points.astype(np.float32), color=SCAN_COLOR, material="flat",
                                            point_render_mode="quad")
            cloud.set_radius(0.5 * bki_map.resolution, relative=False)
        if len(self.positions) > 1:
            register_trajectory(ps, self.positions)
        if self.scans % self.map_every == 1 or self.map_every == 1:
            self.draw_map(bki_map)
        ps.frame_tick()

    def draw_map(self, bki_map) -> None:
        """Redraw the map's occupied voxels (aiming the camera at them the first time)."""
        layers = [layer for layer in map_layers(bki_map.extract(), self.color_by, ["occupied"], self.max_voxels)
                  if layer.name == "occupied"]
        for layer in layers:
            register_layer(self.ps, layer, "flat", name="map")
        if layers and not self.aimed:
            aim(self.ps, layers, "perspective")
            self.aimed = True

    def finish(self, bki_map) -> None:
        """The final map drawn; a PNG of the window where the view was given one (screenshot)."""
        self.draw_map(bki_map)
        if self.screenshot is not None:
            write_screenshot(self.ps, self.screenshot)
