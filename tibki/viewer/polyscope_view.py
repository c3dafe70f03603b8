"""Draw a scene (tibki/viewer/scene.py) with Polyscope, the viewer kiss-icp uses: interactively, or
headless into a PNG through EGL (Mesa's llvmpipe where there is no GPU).

Voxels are drawn as flat-shaded screen-facing squares ("quad" points, one draw call per layer): 2·10⁶
voxels stay interactive on llvmpipe and far more on a GPU; larger maps are merged into coarser voxels
first (scene.level_of_detail).
"""
import atexit
import os
import sys
from pathlib import Path

import numpy as np

from ..core.errors import TibkiError

VIEWS = ("top", "perspective")
SHADINGS = {"lit": "clay", "flat": "flat"}  # --shading → Polyscope material
AIM_PERCENTILES = (1.0, 99.0)
ORTHO_HEIGHT_PER_LENGTH_SCALE = 1.63  # metres shown top to bottom per unit of length scale at fov 45° (measured, polyscope 2.6)
EXTRA = "pip install 'tibki[view]'"
TRAJECTORY_COLOR = (0.9, 0.1, 0.1)


def _polyscope():
    try:
        import polyscope
    except ImportError:
        raise TibkiError(f"tibki view needs the polyscope package: {EXTRA}") from None
    return polyscope


def require_display() -> None:
    """Refuse, before any work, to open a window where there is no display."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise TibkiError("a 3-D window needs a display (DISPLAY is not set); `tibki view MAP --screenshot PNG` renders "
                         "a map into a file without one")


def start(headless: bool):
    """Polyscope, initialised once per process: on EGL without a window when headless (the environment's
    EGL_PLATFORM left as it is; surfaceless where it is unset), else on the display."""
    ps = _polyscope()
    if not headless:
        require_display()
    if getattr(start, "started", None) is not None:
        return ps
    ps.set_use_prefs_file(False)  # no .polyscope.ini in the user's folder
    try:
        if headless:
            os.environ.setdefault("EGL_PLATFORM", "surfaceless")
            ps.set_allow_headless_backends(True)
            ps.init("openGL3_egl")
        else:
            ps.init()
    except Exception as exc:  # polyscope raises RuntimeError (no display, no EGL device) and others
        atexit.register(_quiet_failed_shutdown)
        where = "through EGL (Mesa's libegl1 and libgl1-mesa-dri)" if headless else "on a display"
        hint = "" if headless else "; `tibki view MAP --screenshot PNG` renders a map into a file without one"
        raise TibkiError(f"polyscope cannot start {where}: {' '.join(str(exc).split())}{hint}") from None
    start.started = headless
    try:  # nor Dear ImGui's imgui.ini: an empty name is a file it cannot open, so it writes none
        import polyscope.imgui

        polyscope.imgui.GetIO().IniFilename = ""
    except Exception:  # (a polyscope without these bindings writes its imgui.ini as it always has)
        pass
    ps.set_program_name("tibki")
    ps.set_up_dir("z_up")
    ps.set_ground_plane_mode("none")
    return ps


def _quiet_failed_shutdown() -> None:
    """At exit, after an init that failed: Polyscope's own exit handler (registered by that init, run after
    this one) raises 'Polyscope has not been initialized'; that is no news to the user, so it is not shown."""
    default = sys.unraisablehook

    def hook(unraisable):
        if "has not been initialized" not in str(unraisable.exc_value):
            default(unraisable)

    sys.unraisablehook = hook


def draw(ps, layers, trajectory=None, shading: str = "lit") -> None:
    """Register the layers and the trajectory (replacing what an earlier draw registered); shading "lit"
    (Polyscope's clay material: depth to the eye) or "flat" (each voxel its colour exactly)."""
    if shading not in SHADINGS:
        raise TibkiError(f"--shading must be one of {', '.join(SHADINGS)}, got {shading!r}")
    ps.remove_all_structures()
    for layer in layers:
        register_layer(ps, layer, shading)
    if trajectory is not None and len(trajectory) > 1:
        register_trajectory(ps, trajectory)


def register_layer(ps, layer, shading: str = "lit", name: str = None) -> None:
    """One layer as a Polyscope point cloud (under `name`, default the layer's): a square or, lit, a sphere per
    voxel, of the layer's voxel size, in its colours."""
    cloud = ps.register_point_cloud(name or layer.name, layer.centers, enabled=layer.enabled,
                                    point_render_mode="quad" if shading == "flat" else "sphere",
                                    material=SHADINGS[shading])
    cloud.set_radius(layer.size / 2, relative=False)
    cloud.add_color_quantity("colour", layer.colors, enabled=True)


def register_trajectory(ps, positions) -> None:
    """The sensor positions (N, 3) as a red line."""
    ps.register_curve_network("trajectory", np.asarray(positions, np.float32), "line", color=TRAJECTORY_COLOR,
                              material="flat")


def write_screenshot(ps, path) -> Path:
    """The current frame as a PNG at path, written whole (exports.write_by_name: a temporary name renamed)."""
    from ..io.exports import write_by_name

    write_by_name(path, lambda name: ps.screenshot(name, transparent_bg=False) or os.path.isfile(name), "polyscope")
    return Path(path)


def aim(ps, layers, view: str = "top") -> None:
    """The camera on the enabled voxels' bounding box: straight down, orthographic ("top"), or from the
    south-west above, in perspective."""
    if view not in VIEWS:
        raise TibkiError(f"--camera must be one of {', '.join(VIEWS)}, got {view!r}")
    shown = [layer.centers for layer in layers if layer.enabled and len(layer.centers)]
    points = np.concatenate(shown) if shown else np.zeros((1, 3), np.float32)
    # the box of the middle 98 % on each axis: a few stray voxels far out do not shrink the scene
    low, high = (np.percentile(points, AIM_PERCENTILES, axis=0)).astype(np.float64)
    centre, span = (low + high) / 2, float(max(np.max(high - low), 1.0))
    if view == "top":
        ps.set_view_projection_mode("orthographic")
        # Polyscope's orthographic view is as tall as its length scale allows (not the camera's distance):
        # the scale that fits the box, with 10 % to spare, in a 4 : 3 picture
        width, height = float(max(high[0] - low[0], 0.5)), float(max(high[1] - low[1], 0.5))
        ps.set_vertical_fov_degrees(45.0)
        ps.set_length_scale(1.1 * max(height, width * 3 / 4) / ORTHO_HEIGHT_PER_LENGTH_SCALE)
        ps.look_at_dir(centre + np.array([0.0, 0.0, 2.0 * span]), centre, (0.0, 1.0, 0.0))
    else:
        ps.set_view_projection_mode("perspective")
        ps.look_at(centre + np.array([-0.62 * span, -0.62 * span, 0.5 * span]), centre)


def screenshot(layers, path, trajectory=None, view: str = "top", size=(1280, 960), shading: str = "lit") -> Path:
    """Render the scene headless into a PNG at path (written whole: a temporary file renamed)."""
    ps = start(headless=True)
    ps.set_window_size(*size)
    draw(ps, layers, trajectory, shading)
    aim(ps, layers, view)
    return write_screenshot(ps, path)


def show(layers, trajectory=None, view: str = "perspective", shading: str = "lit") -> None:
    """Open the interactive viewer (the structures panel switches layers on and off)."""
    ps = start(headless=False)
    draw(ps, layers, trajectory, shading)
    aim(ps, layers, view)
    ps.show()
