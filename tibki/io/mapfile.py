"""Map files: a versioned .npz of sparse pseudocounts (keys + counts), no pickle, atomic writes.

File I/O only: this module writes and reads arrays; building a map from them is BKIMap.from_counts.
Maps are written as stored (uncompressed) zip members, streamed in row chunks: no copy of the table
beyond its sort order, at the speed of the sort and the disk (np.savez_compressed's deflate, used
before, ran at ~15 MB/s of map; benchmarks/bench_mapfile.py compares the codecs). The file is still
format version 1: files written compressed by earlier versions read the same way (np.load), and
earlier versions read these.
"""
import zipfile
from pathlib import Path

import numpy as np

from ..core.config import MapConfig
from ..core.errors import ConfigError, MapFileError
from .fileio import atomic_write
from ..kernels.keys import fits, pack_keys

FORMAT_NAME = "tibki-map"
FORMAT_VERSION = 1
_REQUIRED = ("format", "version", "config", "keys", "counts")
CHUNK_BYTES = 4 << 20  # rows are gathered and written this many bytes at a time


def save_counts(path, config, keys, counts, scans_inserted: int = 0, training_points=None, training_labels=None,
                progress=None, extra: dict = None, row_blocks=None, compacted: bool = False) -> None:
    """Write a map file from its parts: config, voxel keys (M, dim), raw counts (M, K), atomically;
    extra: further named arrays, stored as they are (a temporal map's state: BKIMap.temporal_state).

    row_blocks (leaf, offset (dim,)): the rows come in block-major order, as a map's compaction gives
    them (blocks of leaf voxels aligned at offset, sorted, each row-major): checked in one pass and
    kept as they are, with the order recorded so that loading checks for duplicates in one pass too.
    Otherwise, or when the check fails, rows are written in lexicographic key order. compacted: the
    rows are a map's own compaction, block-major by construction, so save skips the check (load
    still makes it, and sorts to look for duplicates if it fails).

    Rows are written in lexicographic key order (what read_map_file's duplicate check expects),
    streamed: memory beyond keys and counts is their sort order and one chunk. progress, when
    given, is called as progress(bytes_written, bytes_total, "writing") after each chunk."""
    dim = config.dim
    keys, counts = np.asarray(keys, np.int32), np.asarray(counts, np.float32)
    points = np.zeros((0, dim), np.float32) if training_points is None else np.asarray(training_points)
    labels = np.zeros(0, np.int32) if training_labels is None else np.asarray(training_labels)
    small = dict(format=np.array(FORMAT_NAME), version=np.array(FORMAT_VERSION),
                 config=np.array(config.to_yaml()), scans_inserted=np.array(scans_inserted))
    if row_blocks is not None and (compacted or _block_major(keys, *row_blocks)):
        order = None
        small["row_blocks"] = np.array([row_blocks[0], *row_blocks[1]], np.int64)
    else:
        order = _key_order(keys)
    extra = {name: np.asarray(array) for name, array in (extra or {}).items()}
    total = keys.nbytes + counts.nbytes + points.nbytes + labels.nbytes + sum(a.nbytes for a in extra.values())
    written = [0]

    def advance(nbytes):
        written[0] += nbytes
        if progress is not None:
            progress(written[0], total, "writing")

    def write(handle):
        with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
            for name, array in small.items():
                _write_member(archive, name, array, None, lambda n: None)
            _write_member(archive, "keys", keys, order, advance)
            _write_member(archive, "counts", counts, order, advance)
            _write_member(archive, "training_points", points, None, advance)
            _write_member(archive, "training_labels", labels, None, advance)
            for name, array in extra.items():
                _write_member(archive, name, array, None, advance)

    atomic_write(path, write)


def _key_order(keys):
    """The row order that sorts keys lexicographically, or None when they already are."""
    if len(keys) < 2 or (_strictly_increasing_rows(keys[:4096]) and _strictly_increasing_rows(keys)):
        return None  # (a map's extraction order is seldom sorted: its first rows tell, without a full pass)
    if not fits(keys):
        return np.lexsort(keys.T[::-1])
    packed = np.empty(len(keys), np.int64)  # packing keeps the lexicographic order
    step = 1 << 20  # packed a chunk at a time: pack_keys's int64 temporaries stay small
    for start in range(0, len(keys), step):
        packed[start:start + step] = pack_keys(keys[start:start + step])
    # the stable sort is the faster one on extraction order, which runs sorted within each block
    return np.argsort(packed, kind="stable")


def _write_member(archive, name: str, array, order, advance) -> None:
    """One .npy member, rows array[order] (or array as is) gathered and written a chunk at a time."""
    array = np.asarray(array)
    header = {"descr": np.lib.format.dtype_to_descr(array.dtype), "fortran_order": False, "shape": array.shape}
    row_bytes = max(array.itemsize * int(np.prod(array.shape[1:])), 1)
    step = max(CHUNK_BYTES // row_bytes, 1)
    with archive.open(name + ".npy", "w", force_zip64=True) as member:
        np.lib.format.write_array_header_1_0(member, header)
        if array.ndim == 0:
            member.write(np.ascontiguousarray(array).tobytes())
            return
        for start in range(0, len(array), step):
            rows = array[start:start + step] if order is None else np.take(array, order[start:start + step], axis=0)
            rows = np.ascontiguousarray(rows)
            member.write(memoryview(rows).cast("B"))
            advance(rows.nbytes)


def read_map_file(path, progress=None, check_duplicates: bool = True) -> dict:
    """The arrays of a map file, checked for format, version, shapes and (unless the caller checks
    them itself, as BKIMap.load does) keys stored twice.

    progress, when given, is called as progress(bytes_read, file_bytes, "reading") after each array."""
    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"map file '{path}' does not exist")
    size = path.stat().st_size
    with open(path, "rb") as handle:
        if handle.read(2) != b"PK":  # numpy would call anything else a pickle and suggest allow_pickle
            raise MapFileError(f"'{path}' is not a tibki map file: it is not an .npz archive")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {}
            for name in data.files:
                arrays[name] = data[name]
                if progress is not None:
                    progress(min(sum(a.nbytes for a in arrays.values()), size), size, "reading")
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
    if check_duplicates:
        refuse_duplicate_keys(path, keys, arrays.get("row_blocks"))
    return arrays


def refuse_bad_counts(path, counts) -> None:
    """MapFileError naming the file and its field `counts` unless every count is finite and non-negative:
    the check BKIMap.add_counts and loading (hence export and query) make, for readers of the arrays alone
    (tibki info)."""
    counts = np.asarray(counts)
    if counts.size == 0:
        return
    # as add_counts: a NaN makes the minimum NaN, and an inf the float64 sum
    if counts.min() >= 0 and np.isfinite(counts.sum(dtype=np.float64)):
        return
    bad = int(np.count_nonzero(~(np.isfinite(counts) & (counts >= 0))))
    raise MapFileError(f"map file '{path}': field 'counts' holds {bad} value(s) that are negative or not finite; "
                       f"counts must be finite and non-negative")


def _block_major(keys, leaf: int, offset) -> bool:
    """Whether rows are strictly increasing in block-major order: blocks (keys − offset) // leaf
    lexicographically, then the voxel within its block row-major (no key twice).

    Each row becomes one int64, (block index per axis, then the voxel within the block) packed in
    that order, and the check is that these increase; a chunk of rows at a time, so that the int64
    temporaries stay small."""
    keys = np.asarray(keys)
    leaf, dim = int(leaf), keys.shape[1]
    if leaf < 1 or leaf & (leaf - 1):
        return False
    shift = leaf.bit_length() - 1  # leaf blocks are powers of two: shifts and masks, no division
    block_bits = (63 - dim * shift) // dim
    offset = np.asarray(offset, np.int64)
    step = 1 << 18
    for start in range(0, max(len(keys) - 1, 0), step):
        local = keys[start:start + step + 1].astype(np.int64)  # one row of overlap with the next chunk
        local -= offset
        if local.min() < 0 or int(local.max()) >> shift >= 1 << block_bits:
            return False
        code = local[:, 0] >> shift
        for a in range(1, dim):
            code <<= block_bits
            code |= local[:, a] >> shift
        for a in range(dim):
            code <<= shift
            code |= local[:, a] & (leaf - 1)
        if not (code[1:] > code[:-1]).all():
            return False
    return True


def refuse_duplicate_keys(path, keys, row_blocks=None) -> None:
    """A voxel stored twice would have its counts summed on load: refuse the file instead."""
    if len(keys) < 2:
        return
    if row_blocks is not None and len(row_blocks) == keys.shape[1] + 1 and row_blocks[0] > 0 \
            and _block_major(keys, int(row_blocks[0]), row_blocks[1:]):
        return  # written in block-major order: one pass, no sort
    if _strictly_increasing_rows(keys):  # older files are sorted lexicographically: one pass too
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
