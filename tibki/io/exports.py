"""Exports of a map's observed voxels: CSV, PLY (numpy, tibki.io.ply), OctoMap .bt (pyoctomap), PNG (matplotlib)."""
import importlib.util
from pathlib import Path

import numpy as np

from ..core.errors import ExportError
from .fileio import atomic_write, temp_path
from ..kernels.states import OCCUPIED, STATE_NAMES, UNKNOWN
from .ply import write_ply_points

FORMATS = ("csv", "ply", "bt", "ot", "png")
THREE_D_ONLY = ("bt", "ot")  # OctoMap trees are 3-D
# PNG and PLY height colours span these percentiles of the occupied heights, so that a few
# outliers (a bird, a crane, a pit) do not squeeze the scale of everything else.
HEIGHT_PERCENTILES = (2.0, 98.0)
SLICE_PERCENTILES = (25.0, 50.0, 75.0)  # PNG height slices: quartiles of the occupied voxels' heights
COLOR_BY = ("height", "class", "probability", "variance")


def check_export(fmt: str, dim: int = None) -> None:
    """Raise ExportError naming the format, the library it needs that is not installed, or (given the
    map's dim) why the map cannot be written in it. The CLI calls it before fusing."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if dim is not None and dim != 3 and fmt in THREE_D_ONLY:
        raise ExportError(f"{fmt} export (an OctoMap tree) needs a 3-D map; this map is {dim}-D "
                          f"(use csv, ply or png)")
    needs = {"ply": ("matplotlib",), "bt": ("pyoctomap",), "ot": ("pyoctomap",), "png": ("matplotlib",)}
    for module in needs.get(fmt, ()):
        try:
            __import__(module)
        except ImportError as exc:
            if importlib.util.find_spec(module) is None:
                raise ExportError(f"{fmt} export needs {module}: pip install 'tibki[io]'") from None
            # installed but broken, e.g. open3d's wheel without the system's libusb-1.0
            raise ExportError(f"{fmt} export needs {module}, which is installed but does not import: {exc}") from None


def export_map(bki_map, fmt: str, path, color_by: str = "height") -> Path:
    """Write the map as `fmt` (csv, ply, bt, ot, png) to path; returns the path."""
    path = Path(path)
    check_export(fmt, bki_map.dim)
    if color_by not in COLOR_BY:
        raise ExportError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
    writer = {"csv": to_csv, "ply": to_ply, "bt": to_bt, "ot": to_ot, "png": to_png}[fmt]
    if fmt == "ply":
        writer(bki_map, path, color_by=color_by)
    else:
        writer(bki_map, path)
    return path


def to_csv(bki_map, path) -> None:
    """CSV of observed voxel centres: x,y,z,prob,var,state,class (z = 0 for 2-D maps)."""
    table = bki_map.extract().sorted()
    text = _csv_text(table.centers, table.posterior, observed=False).encode()
    atomic_write(path, lambda handle: handle.write(text))


def query_csv(points, posterior) -> str:
    """CSV text of query answers: x,y,z,prob,var,state,class,observed (z = 0 for 2-D points)."""
    return _csv_text(points, posterior, observed=True)


def _csv_text(points, post, observed: bool) -> str:
    xyz = _xyz(np.asarray(points, np.float64))
    states = np.array(STATE_NAMES)[post.state]
    lines = ["x,y,z,prob,var,state,class" + (",observed" if observed else "")]
    extra = post.observed.astype(int) if observed else [None] * len(xyz)
    lines += [f"{x:.4f},{y:.4f},{z:.4f},{p:.6g},{v:.6g},{s},{c}" + ("" if o is None else f",{o}")
              for (x, y, z), p, v, s, c, o in zip(xyz, post.prob, post.var, states, post.label, extra)]
    return "\n".join(lines) + "\n"


def _xyz(centers: np.ndarray) -> np.ndarray:
    """(M, 3) centres; 2-D maps get z = 0."""
    return np.column_stack([centers, np.zeros(len(centers))]) if centers.shape[1] == 2 else centers


def write_by_name(path, write, library: str) -> None:
    """Atomic write for libraries that take a file name: write(tmp_name) → bool, then rename."""
    path = Path(path)
    tmp = temp_path(path, path.suffix)  # the library picks the format by the suffix
    try:
        if not write(str(tmp)):
            raise ExportError(f"{library} could not write '{path}'")
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def voxel_colors(table, color_by: str) -> np.ndarray:
    """(M, 3) RGB in [0, 1] of a VoxelTable's voxels: height (viridis over the HEIGHT_PERCENTILES), class
    (tab20), probability (of occupancy, viridis over 0 … 1) or variance (magma up to the largest)."""
    import matplotlib

    if color_by == "height":
        z = table.centers[:, -1]
        low, high = height_limits(z)
        value = np.clip((z - low) / max(high - low, 1e-9), 0, 1)
        return matplotlib.colormaps["viridis"](value)[:, :3]
    if color_by == "probability":
        return matplotlib.colormaps["viridis"](np.clip(table.prob, 0, 1))[:, :3]
    if color_by == "variance":
        return matplotlib.colormaps["magma"](table.var / max(float(table.var.max()), 1e-12))[:, :3]
    if color_by == "class":
        return matplotlib.colormaps["tab20"](table.label % 20)[:, :3]
    raise ExportError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")


def height_limits(z) -> tuple:
    """(low, high) of a colour scale for heights z: the HEIGHT_PERCENTILES of z, so outliers saturate."""
    z = np.asarray(z, np.float64)
    if not len(z):
        return 0.0, 1.0
    low, high = np.percentile(z, HEIGHT_PERCENTILES)
    return float(low), float(max(high, low + 1e-9))


def slice_levels(z_keys, occupied) -> np.ndarray:
    """The z keys of a 3-D map's PNG height slices: the SLICE_PERCENTILES of the occupied voxels' z keys
    (of every observed voxel when none is occupied). Outdoors the occupied voxels lie in a band near
    the ground, so fixed fractions of the z-range would cut empty air or below the ground."""
    z_keys = np.asarray(z_keys)
    source = z_keys[occupied] if np.any(occupied) else z_keys
    if not len(source):
        return np.zeros(len(SLICE_PERCENTILES), np.int64)
    return np.percentile(source, SLICE_PERCENTILES, method="nearest").astype(np.int64)


def to_ply(bki_map, path, color_by: str = "height") -> None:
    """Binary PLY point cloud of the occupied voxel centres (float64), coloured by height, class or variance."""
    table = bki_map.extract()
    occupied = table.select(table.state == OCCUPIED)
    colors = np.round(255 * voxel_colors(occupied, color_by)) if len(occupied) else np.zeros((0, 3))
    write_ply_points(path, _xyz(occupied.centers), colors.astype(np.uint8))


def octree_of(bki_map, states: bool = False):
    """A pyoctomap OcTree of the map: the log-odds of every observed voxel's occupancy probability, or
    with states=True its state by the map's state rule (free and occupied voxels as certain leaves,
    unknown ones left out, as OctoMap leaves out what it does not know)."""
    import pyoctomap

    if bki_map.dim != 3:
        raise ExportError(f"OctoMap export needs a 3-D map; this map is {bki_map.dim}-D")
    table = bki_map.extract()
    tree = pyoctomap.OcTree(bki_map.resolution)
    tree.setClampingThresMin(1e-6)
    tree.setClampingThresMax(1 - 1e-6)
    if states:
        known = table.state != UNKNOWN
        centers = table.centers[known]
        prob = np.where(table.state[known] == OCCUPIED, 1 - 1e-6, 1e-6)
    else:
        centers, prob = table.centers, np.clip(table.prob.astype(np.float64), 1e-6, 1 - 1e-6)
    log_odds = np.log(prob / (1 - prob))
    for center, value in zip(centers, log_odds):
        tree.updateNode(center, float(value), True)
    tree.updateInnerOccupancy()
    return tree


def _write_octree(tree, path, binary: bool) -> None:
    write_by_name(path, tree.writeBinary if binary else tree.write, "pyoctomap")


def to_bt(bki_map, path) -> None:
    """OctoMap binary tree (.bt) of the map's free and occupied voxels, pruned, at the map's resolution.

    The .bt format stores one state per leaf (occupied or free), which octovis and ROS OctoMap tools
    read: it holds each voxel's state by the map's state rule (unknown voxels are not in the tree);
    use .ot (to_ot) to keep the probabilities themselves.
    """
    _write_octree(octree_of(bki_map, states=True), path, binary=True)


def to_ot(bki_map, path) -> None:
    """OctoMap full tree (.ot): the occupancy probability (log-odds) of every observed voxel."""
    _write_octree(octree_of(bki_map), path, binary=False)


def to_png(bki_map, path) -> None:
    """2-D maps: occupancy and variance side by side; 3-D maps: top-down view and height slices."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = bki_map.extract()
    keys, res = table.keys, bki_map.resolution
    lo = keys.min(axis=0) if len(keys) else np.zeros(bki_map.dim, int)
    hi = keys.max(axis=0) + 1 if len(keys) else np.ones(bki_map.dim, int)
    extent = [lo[0] * res, hi[0] * res, lo[1] * res, hi[1] * res]

    def raster(values, mask=None, fill=np.nan):
        image = np.full((hi[1] - lo[1], hi[0] - lo[0]), fill)
        sel = slice(None) if mask is None else mask
        image[keys[sel, 1] - lo[1], keys[sel, 0] - lo[0]] = values[sel]
        return image

    if bki_map.dim == 2:
        fig, axes = plt.subplots(1, 2, figsize=(12, 6))
        panels = [(raster(table.prob, fill=0.5), "occupancy probability", "gray_r", (0, 1)),
                  (raster(table.var, fill=np.nan), "variance", "viridis", None)]
    else:
        from .height_map import height_map

        heights = height_map(keys, table.state, res)  # cropped to the occupied voxels: the panels share it
        lo = np.r_[heights.lo, lo[2]]
        hi = lo + np.r_[heights.heights.shape[::-1], 1]
        extent = heights.extent
        inside = np.all((keys[:, :2] >= lo[:2]) & (keys[:, :2] < hi[:2]), axis=1)
        keys, table = keys[inside], table.select(inside)
        fig, axes = plt.subplots(1, 4, figsize=(20, 5))
        shown = heights.heights[np.isfinite(heights.heights)]
        # observed columns without an occupied voxel: light grey under the heights (NaN there)
        axes[0].imshow(np.where(heights.observed, 1.0, np.nan), origin="lower", extent=extent, cmap="Greys",
                       vmin=0, vmax=8)
        panels = [(heights.heights, "height above ground (m)", "viridis",
                   (0.0, max(float(np.percentile(shown, HEIGHT_PERCENTILES[1])), res) if len(shown) else 1.0))]
        for level in slice_levels(keys[:, 2], table.state == OCCUPIED):
            at = keys[:, 2] == level
            panels.append((raster(table.prob, at, fill=np.nan), f"p(occupied) at z = {(level + 0.5) * res:.2f} m",
                           "gray_r", (0, 1)))
    for number, (ax, (image, title, cmap, limits)) in enumerate(zip(np.atleast_1d(axes), panels)):
        # unobserved in blue-grey; the 3-D height panel's gaps show the observed layer beneath
        bad = (0, 0, 0, 0) if bki_map.dim == 3 and number == 0 else "#d8e2ec"
        colormap = matplotlib.colormaps[cmap].with_extremes(bad=bad)
        if bad != "#d8e2ec":
            ax.set_facecolor("#d8e2ec")
        shown = ax.imshow(image, origin="lower", extent=extent, cmap=colormap,
                          vmin=None if limits is None else limits[0], vmax=None if limits is None else limits[1])
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(shown, ax=ax, shrink=0.8)
    fig.tight_layout()

    def write(handle):
        fig.savefig(handle, format="png", dpi=150)

    try:
        atomic_write(path, write)
    finally:
        plt.close(fig)
