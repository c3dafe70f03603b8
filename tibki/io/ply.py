"""Binary PLY point clouds written with numpy: float64 x y z and uchar red green blue per vertex.

The layout open3d's writer produced, without open3d (its wheel fails to import on machines without
libusb-1.0). Not trimesh's exporter, which stores vertices as float32: a map in a georeferenced
frame (UTM northings of ~5·10^6 m) would lose half a metre. Not plyfile: it is GPL-3, tibki MIT.
"""
import numpy as np

from .fileio import atomic_write

_VERTEX = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply_points(path, xyz, rgb) -> None:
    """Write (N, 3) points and their (N, 3) uint8 colours as a binary little-endian PLY, atomically."""
    xyz, rgb = np.asarray(xyz, np.float64).reshape(-1, 3), np.asarray(rgb, np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise ValueError(f"PLY '{path}': {len(xyz)} points but {len(rgb)} colours")
    vertices = np.empty(len(xyz), _VERTEX)
    for axis, name in enumerate("xyz"):
        vertices[name] = xyz[:, axis]
    for channel, name in enumerate(("red", "green", "blue")):
        vertices[name] = rgb[:, channel]
    header = ("ply\nformat binary_little_endian 1.0\ncomment written by tibki\n"
              f"element vertex {len(vertices)}\n"
              + "".join(f"property {'double' if name in ('x', 'y', 'z') else 'uchar'} {name}\n" for name in _VERTEX.names)
              + "end_header\n")

    def write(handle):
        handle.write(header.encode("ascii"))
        handle.write(vertices.tobytes())

    atomic_write(path, write)
