"""Folders of PCD files as the original BGKOctoMap data uses them.

Points are in the world frame; the sensor pose is the VIEWPOINT header (tx ty tz qw qx qy qz). A file
without one is read as seen from the origin, and a binary file's zero bytes after its points are left out,
each with one InputWarning per folder (not per file).
An optional per-point field `label` (integers ≥ 0) becomes the scan's labels. Fields `vx vy vz`
(D-BKI's Gazebo data: `x y z vx vy vz label`, its XYZFlowL point type) become the scan's flow, as the
file holds it: metres per scan interval, in the frame of the points (the world); NaN flow is kept
(the map leaves such points out and counts them). A file with only some of vx vy vz is an error.
The file format itself (ascii, binary and binary_compressed) is read by pcd_file.
"""
import re
import warnings
from functools import cached_property
from pathlib import Path

import numpy as np

from ..core.errors import InputWarning, ScanError
from ..core.scan_input import file_coordinates
from .pcd_file import read_pcd, read_pcd_header, trailing_bytes_message
from .poses import quaternion_matrix
from .scan import Scan, ScanReader

FLOW_FIELDS = ("vx", "vy", "vz")


def natural_key(path: Path):
    """Sort key that puts scan_2 before scan_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def quaternion_pose(viewpoint) -> np.ndarray:
    """4×4 pose from a PCD VIEWPOINT (tx ty tz qw qx qy qz)."""
    tx, ty, tz, qw, qx, qy, qz = (float(v) for v in viewpoint)
    pose = np.eye(4)
    pose[:3, :3] = quaternion_matrix(qw, qx, qy, qz)
    pose[:3, 3] = [tx, ty, tz]
    return pose


class PcdFolder(ScanReader):
    """The *.pcd files of a folder in natural order (scan_2 before scan_10), as Scans."""

    def __init__(self, folder):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ScanError(f"PCD folder '{self.folder}' does not exist")
        self.files = sorted(self.folder.glob("*.pcd"), key=natural_key)
        if not self.files:
            raise ScanError(f"PCD folder '{self.folder}' holds no .pcd files")
        self.warned = set()  # what was said already: each warning is given once per folder

    def __getitem__(self, index: int) -> Scan:
        path = self.files[index]
        header, scan = self._read(path)
        once = f"(said once for the folder '{self.folder}', whatever its other files hold)"
        if not header.has_viewpoint and "viewpoint" not in self.warned:
            self.warned.add("viewpoint")
            warnings.warn(f"PCD file '{path}' has no VIEWPOINT line: its points are taken as seen from the origin "
                          f"(0, 0, 0), and all its free space is drawn from there; add a line VIEWPOINT tx ty tz "
                          f"qw qx qy qz (the sensor pose in the world) to each file {once}", InputWarning,
                          stacklevel=2)
        if header.trailing_bytes and "trailing" not in self.warned:
            self.warned.add("trailing")
            warnings.warn(f"{trailing_bytes_message(path, header)} {once}", InputWarning, stacklevel=2)
        return scan

    @cached_property
    def has_flow(self) -> bool:
        """Whether the scans carry scene flow: the first file's header has fields vx vy vz."""
        return any(f in read_pcd_header(self.files[0]).fields for f in FLOW_FIELDS)

    @staticmethod
    def read(path) -> Scan:
        """One PCD file as a world-frame Scan; a bad file raises ScanError naming it. Zero bytes after a
        binary file's points are left out with an InputWarning (a folder's scans say so once)."""
        header, scan = PcdFolder._read(path)
        if header.trailing_bytes:
            warnings.warn(trailing_bytes_message(path, header), InputWarning, stacklevel=2)
        return scan

    @staticmethod
    def _read(path):
        """(header, Scan) of one PCD file."""
        path = Path(path)
        header, data = read_pcd(path)
        missing = [f for f in "xyz" if f not in header.fields]
        if missing:
            raise ScanError(f"PCD file '{path}' lacks field(s) {missing}; it has {header.fields}")
        points = file_coordinates(np.column_stack([_scalar_field(path, data, f) for f in "xyz"]))
        labels = _labels(path, _scalar_field(path, data, "label")) if "label" in header.fields else None
        return header, Scan(points=points, pose=quaternion_pose(header.viewpoint), labels=labels,
                            world_frame=True, source=str(path), flow=_flow(path, header.fields, data))


def _scalar_field(path, data: np.ndarray, name: str) -> np.ndarray:
    values = data[name]
    if values.ndim != 1:
        raise ScanError(f"PCD file '{path}': field {name!r} must have COUNT 1, it has {values.shape[1]}")
    return values


def _labels(path, values: np.ndarray) -> np.ndarray:
    """The label field as int64, refused unless every value is a finite integer ≥ 0. (An ASCII file's
    TYPE I / U field holding 1.5 or −2 is refused as it is read, by pcd_file.) A TYPE U label of SIZE ≥ 4
    with its top bit set is a negative label written unsigned (−2 as 4294967294): refused with its value
    read as signed."""
    kind = values.dtype.kind
    if kind == "f":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(values) | (values < 0) | (values != np.floor(values))
        shown = values
    elif kind == "u" and values.dtype.itemsize >= 4:
        shown = values.view(np.dtype(f"i{values.dtype.itemsize}"))
        bad = shown < 0
    else:
        bad, shown = values < 0, values
    if np.any(bad):
        index = int(np.argmax(bad))
        stored = f" (stored as TYPE U SIZE {values.dtype.itemsize}: {values[index]})" if kind == "u" else ""
        raise ScanError(f"PCD file '{path}': field 'label' must hold integers ≥ 0, point {index} has "
                        f"{shown[index]}{stored} ({int(bad.sum())} such points)")
    return values.astype(np.int64)


def _flow(path, fields: list, data: np.ndarray):
    """(N, 3) float32 flow from fields vx vy vz, None when the file has none of them; some but not
    all of them is an error naming the file and the missing fields."""
    present = [f for f in FLOW_FIELDS if f in fields]
    if not present:
        return None
    if len(present) < len(FLOW_FIELDS):
        missing = [f for f in FLOW_FIELDS if f not in present]
        raise ScanError(f"PCD file '{path}' has flow field(s) {present} but lacks {missing}: scene flow needs "
                        f"all of vx vy vz")
    return np.column_stack([_scalar_field(path, data, f) for f in FLOW_FIELDS]).astype(np.float32)
