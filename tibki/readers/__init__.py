"""Dataset readers: each yields Scan records (points, sensor pose, optional labels, timestamp).

Every reader has len(), indexing, iteration and source_of(i) (the file behind scan i, for error
messages). READERS is the registry of formats: a name, what it reads, its reader class, how a path is
recognised, and the options it takes; open_dataset() opens a path with the format it names or the
first whose detect() fits, and the command line builds its --format help from the registry. A new
format is a reader module here and a ReaderFormat line in READERS.

The reader modules (and numpy) are imported on first use, so that the command line's help, built
from the registry, starts fast.
"""
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .. import import_lazily
from ..core.errors import ScanError

# name → the module of this package that defines it (imported on first use, see __getattr__)
_LAZY = {"Scan": "scan", "ScanReader": "scan", "ScanList": "scan", "PcdFolder": "pcd", "KittiSequence": "kitti",
         "default_label_folder": "kitti", "CarmenLog": "carmen", "DEFAULT_NO_RETURN": "carmen", "RosBag": "bag",
         "PointFolder": "point_folder"}


def _named(name: str):
    """A name of this package: defined here, set on it, or imported from its module on first use."""
    return getattr(importlib.import_module(__name__), name)


def __getattr__(name):
    return import_lazily(__name__, _LAZY, name, globals())

__all__ = ["Scan", "ScanList", "PcdFolder", "KittiSequence", "CarmenLog", "RosBag", "PointFolder", "FORMATS", "READERS",
           "ReaderFormat", "detect_format", "open_dataset", "formats_help", "formats_taking"]


@dataclass(frozen=True)
class ReaderFormat:
    """One dataset format of the registry."""

    name: str  # what --format and open_dataset(fmt=) call it
    reads: str  # what it reads, in a few words (the command line's help)
    reader_name: str  # its reader class, a name of this package (imported when opened)
    detect: Callable  # detect(path: Path) → whether an existing path looks like this format
    options: tuple = ()  # the open_dataset options it takes: keyword arguments of its reader
    defaults: tuple = ()  # (option, default(path)) pairs for options the caller leaves None

    @property
    def reader(self) -> type:
        """The reader class."""
        return _named(self.reader_name)

    def open(self, path, options: dict):
        """A reader of this format for path, with the options it takes that are given (not None)."""
        chosen = {k: v for k, v in options.items() if k in self.options and v is not None}
        for option, default in self.defaults:
            if option not in chosen:
                chosen[option] = default(path)
        return self.reader(path, **chosen)


def _suffixes(path: Path) -> set:
    return {p.suffix for p in path.iterdir()} if path.is_dir() else set()


def _is_kitti(path: Path) -> bool:
    return path.is_dir() and (path / "velodyne").is_dir()


def _is_semantickitti(path: Path) -> bool:
    return _is_kitti(path) and ((path / "labels").is_dir() or (path / "predictions").is_dir())


# In the order detect_format tries them (the labelled KITTI layout before the bare one).
READERS = {f.name: f for f in (
    ReaderFormat("semantickitti", "a SemanticKITTI sequence: velodyne/, labels/ or predictions/, poses.txt, "
                 "calib.txt", "KittiSequence",
                 _is_semantickitti, ("labels", "label_map", "flow", "unposed"),
                 (("labels", lambda p: _named("default_label_folder")(p)),)),
    ReaderFormat("kitti", "a KITTI odometry sequence: velodyne/, poses.txt, calib.txt", "KittiSequence", _is_kitti,
                 ("unposed",)),
    ReaderFormat("bag", "a ROS 1 or ROS 2 bag of PointCloud2 scans with poses (.bag, .db3, .mcap, or its folder)",
                 "RosBag", lambda p: (p.is_file() and p.suffix in (".bag", ".db3", ".mcap"))
                 or (p.is_dir() and (p / "metadata.yaml").is_file()), ("cloud_topic", "pose_topic", "unposed")),
    ReaderFormat("carmen", "a CARMEN log of 2-D laser scans (.log, .clf, .txt, .gz)", "CarmenLog",
                 lambda p: p.is_file() and p.suffix in (".log", ".gz", ".clf", ".txt"),
                 ("no_return", "on_bad_record"), (("no_return", lambda p: _named("DEFAULT_NO_RETURN")),)),
    ReaderFormat("pcd", "a folder of PCD scans, each with its VIEWPOINT (BGKOctoMap's layout)", "PcdFolder",
                 lambda p: ".pcd" in _suffixes(p)),
    ReaderFormat("points", "a folder of PLY, NPY or KITTI .bin scans in the sensor frame with a poses file "
                 "(KITTI or TUM)", "PointFolder", lambda p: bool(_suffixes(p) & {".ply", ".npy", ".bin"}),
                 ("poses", "unposed")),
)}
FORMATS = tuple(READERS)


def formats_help() -> str:
    """One line per format, for the command line's help."""
    return "; ".join(f"{f.name}: {f.reads}" for f in READERS.values())


def formats_taking(option: str) -> str:
    """The formats that take an open_dataset option, as the command line's help names them."""
    return ", ".join(f.name for f in READERS.values() if option in f.options)


def detect_format(path) -> str:
    """The reader format a path looks like (see READERS); raises ScanError when none fits."""
    path = Path(path)
    if not path.exists():
        raise ScanError(f"dataset '{path}' does not exist")
    for name, reader_format in READERS.items():
        if reader_format.detect(path):
            return name
    what = "" if path.is_file() else "folder "
    raise ScanError(f"cannot tell the format of {what}'{path}'; pass --format ({', '.join(FORMATS)})")


def open_dataset(path, fmt: str = None, **options):
    """A reader for the dataset at path. Options (each taken by the formats that know it, see
    READERS; None is the reader's default): label_map, labels ("labels"/"predictions"; default
    labels/, else predictions/ where only that exists, as in D-BKI's layout), flow (SemanticKITTI
    flow files: None when present, True, False), poses (PLY/NPY folders), cloud_topic / pose_topic
    (bags), no_return ("skip", "free", "free:R") and on_bad_record ("raise", "skip") (CARMEN logs), unposed
    (True: no poses are read, every scan in its sensor frame at the identity, for odometry to place;
    KITTI, point folders, bags)."""
    fmt = fmt or detect_format(path)
    if fmt not in READERS:
        raise ScanError(f"unknown dataset format {fmt!r}; choose one of {FORMATS}")
    return READERS[fmt].open(path, options)
