"""Exports of a map's observed voxels: CSV, PLY (numpy, tibki.ply), OctoMap .bt (pyoctomap), PNG (matplotlib)."""
from pathlib import Path

import numpy as np

from .kernels.posterior import OCCUPIED, STATE_NAMES
from .mapfile import atomic_write
from .ply import write_ply_points

FORMATS = ("csv", "ply", "bt", "ot", "png")


def check_export(fmt: str) -> None:
    """Raise ValueError naming the format, or the library it needs that is not installed."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {FORMATS}")
    needs = {"ply": ("matplotlib",), "bt": ("pyoctomap",), "ot": ("pyoctomap",), "png": ("matplotlib",)}
    for module in needs.get(fmt, ()):
        try:
            __import__(module)
        except ImportError:
            raise ValueError(f"{fmt} export needs {module}: pip install 'tibki[io]'") from None


def export_map(bki_map, fmt: str, path, color_by: str = "height") -> Path:
    """Write the map as `fmt` (csv, ply, bt, ot, png) to path; returns the path."""
    path = Path(path)
    check_export(fmt)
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


def _write_by_name(path, write, library: str) -> None:
    """Atomic write for libraries that take a file name: write(tmp_name) → bool, then rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    try:
        if not write(str(tmp)):
            raise OSError(f"{library} could not write '{path}'")
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _colors(table, color_by: str) -> np.ndarray:
    import matplotlib

    if color_by == "height":
        z = table.centers[:, -1]
        value = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
        return matplotlib.colormaps["viridis"](value)[:, :3]
    if color_by == "variance":
        return matplotlib.colormaps["magma"](table.var / max(float(table.var.max()), 1e-12))[:, :3]
    if color_by == "class":
        return matplotlib.colormaps["tab20"](table.label % 20)[:, :3]
    raise ValueError(f"color_by must be height, class or variance, got {color_by!r}")


def to_ply(bki_map, path, color_by: str = "height") -> None:
    """Binary PLY point cloud of the occupied voxel centres (float64), coloured by height, class or variance."""
    table = bki_map.extract()
    occupied = table.select(table.state == OCCUPIED)
    colors = np.round(255 * _colors(occupied, color_by)) if len(occupied) else np.zeros((0, 3))
    write_ply_points(path, _xyz(occupied.centers), colors.astype(np.uint8))


def octree_of(bki_map):
    """A pyoctomap OcTree holding the log-odds of every observed voxel's occupancy probability."""
    import pyoctomap

    if bki_map.dim != 3:
        raise ValueError("OctoMap export needs a 3-D map")
    table = bki_map.extract()
    tree = pyoctomap.OcTree(bki_map.resolution)
    tree.setClampingThresMin(1e-6)
    tree.setClampingThresMax(1 - 1e-6)
    prob = np.clip(table.prob.astype(np.float64), 1e-6, 1 - 1e-6)
    log_odds = np.log(prob / (1 - prob))
    for center, value in zip(table.centers, log_odds):
        tree.updateNode(center, float(value), True)
    tree.updateInnerOccupancy()
    return tree


def _write_octree(tree, path, binary: bool) -> None:
    _write_by_name(path, tree.writeBinary if binary else tree.write, "pyoctomap")


def to_bt(bki_map, path) -> None:
    """OctoMap binary tree (.bt) of every observed voxel, pruned, at the map's resolution.

    The .bt format stores the maximum-likelihood state of each leaf (occupied or free), which
    octovis and ROS OctoMap tools read; use .ot (to_ot) to keep the probabilities themselves.
    """
    _write_octree(octree_of(bki_map), path, binary=True)  # writeBinary thresholds and prunes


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
        occupied = table.state == OCCUPIED
        top = np.full((hi[1] - lo[1], hi[0] - lo[0]), np.nan)
        if occupied.any():
            order = np.argsort(keys[occupied, 2])  # highest occupied voxel of each column wins
            k = keys[occupied][order]
            top[k[:, 1] - lo[1], k[:, 0] - lo[0]] = (k[:, 2] + 0.5) * res
        levels = np.linspace(lo[2], hi[2] - 1, 5)[1:4].astype(int)
        fig, axes = plt.subplots(1, 4, figsize=(20, 5))
        panels = [(top, "top-down: height of highest occupied voxel (m)", "viridis", None)]
        for level in levels:
            at = keys[:, 2] == level
            panels.append((raster(table.prob, at, fill=np.nan), f"p(occupied) at z = {(level + 0.5) * res:.2f} m",
                           "gray_r", (0, 1)))
    for ax, (image, title, cmap, limits) in zip(np.atleast_1d(axes), panels):
        colormap = matplotlib.colormaps[cmap].with_extremes(bad="#d8e2ec")  # unobserved
        shown = ax.imshow(image, origin="lower", extent=extent, cmap=colormap,
                          vmin=None if limits is None else limits[0], vmax=None if limits is None else limits[1])
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(shown, ax=ax, shrink=0.8)
    fig.tight_layout()

    def write(handle):
        fig.savefig(handle, format="png", dpi=150)

    atomic_write(path, write)
    plt.close(fig)
