"""Dataset readers: each yields Scan records (points, sensor pose, optional labels, timestamp).

Every reader has len(), indexing, iteration and source_of(i) (the file behind scan i, for
error messages). open_dataset() picks one from the path, or from `fmt`.
"""
from pathlib import Path

from ..core.errors import ScanError
from .bag import RosBag
from .carmen import DEFAULT_NO_RETURN, CarmenLog
from .kitti import KittiSequence, default_label_folder
from .pcd import PcdFolder
from .point_folder import PointFolder
from .scan import Scan

FORMATS = ("pcd", "kitti", "semantickitti", "carmen", "bag", "points")

__all__ = ["Scan", "PcdFolder", "KittiSequence", "CarmenLog", "RosBag", "PointFolder", "FORMATS",
           "detect_format", "open_dataset"]


def detect_format(path) -> str:
    """The reader format a path looks like (see FORMATS); raises ScanError when none fits."""
    path = Path(path)
    if not path.exists():
        raise ScanError(f"dataset '{path}' does not exist")
    if path.is_file():
        if path.suffix in (".bag", ".db3", ".mcap"):
            return "bag"
        if path.suffix in (".log", ".gz", ".clf", ".txt"):
            return "carmen"
        raise ScanError(f"cannot tell the format of '{path}'; pass --format ({', '.join(FORMATS)})")
    if (path / "velodyne").is_dir():
        return "semantickitti" if (path / "labels").is_dir() or (path / "predictions").is_dir() else "kitti"
    if (path / "metadata.yaml").is_file():
        return "bag"
    suffixes = {p.suffix for p in path.iterdir()}
    if ".pcd" in suffixes:
        return "pcd"
    if suffixes & {".ply", ".npy"}:
        return "points"
    raise ScanError(f"cannot tell the format of folder '{path}'; pass --format ({', '.join(FORMATS)})")


def open_dataset(path, fmt: str = None, **options):
    """A reader for the dataset at path. Options: label_map, labels ("labels"/"predictions"; default
    labels/, else predictions/ where only that exists, as in D-BKI's layout), flow
    (SemanticKITTI flow files: None when present, True, False),
    poses (PLY/NPY folders), cloud_topic / pose_topic (bags), no_return ("skip", "free",
    "free:R") and on_bad_record ("raise", "skip") (CARMEN logs)."""
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise ScanError(f"unknown dataset format {fmt!r}; choose one of {FORMATS}")
    if fmt == "pcd":
        return PcdFolder(path)
    if fmt == "kitti":
        return KittiSequence(path)
    if fmt == "semantickitti":
        return KittiSequence(path, labels=options.get("labels") or default_label_folder(path),
                             label_map=options.get("label_map"), flow=options.get("flow"))
    if fmt == "carmen":
        return CarmenLog(path, no_return=options.get("no_return") or DEFAULT_NO_RETURN,
                         on_bad_record=options.get("on_bad_record") or "raise")
    if fmt == "bag":
        return RosBag(path, cloud_topic=options.get("cloud_topic"), pose_topic=options.get("pose_topic"))
    return PointFolder(path, poses=options.get("poses"))
