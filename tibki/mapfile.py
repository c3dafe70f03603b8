"""Map files: a versioned .npz of sparse pseudocounts (keys + counts), no pickle, atomic writes."""
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .config import MapConfig
from .errors import ConfigError, MapFileError
from .kernels.keys import fits, pack_keys

FORMAT_NAME = "tibki-map"
FORMAT_VERSION = 1
_REQUIRED = ("format", "version", "config", "keys", "counts")
TEMP_MARK = ".tibki-tmp"  # in the name of every temporary file tibki writes beside its target


def temp_path(path, suffix: str = "") -> Path:
    """The fixed temporary name beside `path` for writers that take a file name: .NAME.tibki-tmpSUFFIX."""
    path = Path(path)
    return path.with_name(f".{path.name}{TEMP_MARK}{suffix}")


def atomic_write(path, write) -> None:
    """Call write(file_object) on a temporary file beside `path`, then rename it over `path`.

    If writing fails (an exception, Ctrl-C or SIGTERM through the CLI), the temporary file
    (.NAME.XXXXXXXX.tibki-tmp) is removed and an existing `path` is untouched. An OSError names
    `path`, not the temporary file. A kill -9 can leave the temporary behind: remove_stale_temps.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_MARK, dir=path.parent or ".")
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a saved file gets the usual permissions
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_stale_temps(folder) -> list:
    """Remove the temporary files (…tibki-tmp…) that a killed run left in folder and its direct
    subfolders (a tiled map's tiles/); returns their paths. Call it only where no other run is writing."""
    folder = Path(folder)
    pattern = f".*{TEMP_MARK}*"
    stale = [p for p in [*folder.glob(pattern), *folder.glob(f"*/{pattern}")] if p.is_file()]
    for path in stale:
        path.unlink()
    return stale


def save_map(bki_map, path) -> None:
    """Write keys, raw counts, config and kept training points of a map to `path` (.npz)."""
    table = bki_map.extract().sorted()
    save_counts(path, bki_map.config, table.keys, table.counts, bki_map.scans_inserted, *bki_map.training_points())


def save_counts(path, config, keys, counts, scans_inserted: int = 0, training_points=None, training_labels=None) -> None:
    """Write a map file from its parts: config, voxel keys (M, dim), raw counts (M, K), atomically."""
    dim = config.dim
    arrays = dict(format=np.array(FORMAT_NAME), version=np.array(FORMAT_VERSION),
                  config=np.array(config.to_yaml()), keys=np.asarray(keys, np.int32),
                  counts=np.asarray(counts, np.float32), scans_inserted=np.array(scans_inserted),
                  training_points=np.zeros((0, dim), np.float32) if training_points is None else training_points,
                  training_labels=np.zeros(0, np.int32) if training_labels is None else training_labels)
    atomic_write(path, lambda handle: np.savez_compressed(handle, **arrays))


def read_map_file(path) -> dict:
    """The arrays of a map file, checked for format, version and shapes."""
    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"map file '{path}' does not exist")
    with open(path, "rb") as handle:
        if handle.read(2) != b"PK":  # numpy would call anything else a pickle and suggest allow_pickle
            raise MapFileError(f"'{path}' is not a tibki map file: it is not an .npz archive")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise MapFileError(f"'{path}' is not a readable tibki map file (truncated?): {exc}") from None
    missing = [name for name in _REQUIRED if name not in arrays]
    if missing:
        raise MapFileError(f"'{path}' is not a tibki map file: it lacks {missing}")
    if str(arrays["format"]) != FORMAT_NAME:
        raise MapFileError(f"'{path}' is not a tibki map file (format {str(arrays['format'])!r})")
    version = int(arrays["version"])
    if version != FORMAT_VERSION:
        raise MapFileError(f"'{path}' is map format version {version}; this tibki reads version {FORMAT_VERSION}")
    try:
        arrays["config"] = MapConfig.from_yaml_text(str(arrays["config"]), source=f"map file '{path}'")
    except (ConfigError, TypeError) as exc:
        raise MapFileError(f"'{path}' holds an invalid config: {exc}") from None
    cfg, keys, counts = arrays["config"], arrays["keys"], arrays["counts"]
    if keys.ndim != 2 or keys.shape[1] != cfg.dim or counts.shape != (len(keys), cfg.num_class):
        raise MapFileError(f"'{path}': keys {keys.shape} and counts {counts.shape} do not fit a "
                           f"{cfg.dim}-D map of {cfg.num_class} classes")
    _refuse_duplicate_keys(path, keys)
    return arrays


def _refuse_duplicate_keys(path, keys) -> None:
    """A voxel stored twice would have its counts summed on load: refuse the file instead."""
    if len(keys) < 2 or _strictly_increasing_rows(keys):  # saved maps are sorted: one pass, no sort
        return
    if fits(keys):
        packed = pack_keys(keys)
        order = np.argsort(packed, kind="stable")
        same = packed[order[1:]] == packed[order[:-1]]
    else:
        order = np.lexsort(keys.T[::-1])
        same = np.all(keys[order[1:]] == keys[order[:-1]], axis=1)
    if same.any():
        first = keys[order[1:][same][0]].tolist()
        raise MapFileError(f"'{path}' stores {int(same.sum())} voxel key(s) more than once, e.g. {first}; "
                           f"a map file holds each voxel once")


def _strictly_increasing_rows(keys) -> bool:
    """Whether each row of keys (M, d) is lexicographically greater than the one before."""
    later, earlier = keys[1:], keys[:-1]
    greater = later[:, -1] > earlier[:, -1]
    for axis in range(keys.shape[1] - 2, -1, -1):  # decided by the first axis that differs
        greater = (later[:, axis] > earlier[:, axis]) | ((later[:, axis] == earlier[:, axis]) & greater)
    return bool(greater.all())


def load_map(path):
    """A new BKIMap with the contents of a map file (Taichi must be initialised)."""
    from .map import BKIMap

    arrays = read_map_file(path)
    bki_map = BKIMap(arrays["config"])
    bki_map.add_counts(arrays["keys"], arrays["counts"])
    bki_map.scans_inserted = int(arrays.get("scans_inserted", 0))
    points, labels = arrays.get("training_points"), arrays.get("training_labels")
    if bki_map.config.keep_training and points is not None and len(points):
        bki_map._training = [(points.astype(np.float32), labels.astype(np.int32))]
    return bki_map
