"""The PCD file format (PCL's, v0.5–0.7): header, and ascii, binary or binary_compressed data.

Read here rather than through pypcd4 so that every fault names the file and what is wrong
with it, and so that ASCII data lines are read as PCL reads them: a line with more tokens
than the header declares is read by its declared fields (with one InputWarning for the file;
the semantic BKI authors' published PCDs carry such an undeclared token on every line), a
line with fewer is an error naming the line.
"""
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputWarning, ScanError

TYPES = {("F", 4): np.float32, ("F", 8): np.float64, ("U", 1): np.uint8, ("U", 2): np.uint16,
         ("U", 4): np.uint32, ("U", 8): np.uint64, ("I", 1): np.int8, ("I", 2): np.int16,
         ("I", 4): np.int32, ("I", 8): np.int64}
ENCODINGS = ("ascii", "binary", "binary_compressed")
IDENTITY_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@dataclass
class PcdHeader:
    """The header of a PCD file, checked for consistency."""

    fields: list
    sizes: list
    types: list
    counts: list
    points: int
    viewpoint: tuple  # tx ty tz qw qx qy qz
    encoding: str
    data_start: int  # byte offset of the data
    data_line: int  # line number of the first data line (ascii)
    has_viewpoint: bool = True  # False: the file has no VIEWPOINT line (the identity is assumed)
    trailing_bytes: int = 0  # zero bytes or line breaks after a binary file's points (PCL's padding), left out

    def dtype(self) -> np.dtype:
        """Structured dtype of one point; repeated field names (PCL's `_` padding) get a suffix."""
        names, seen = [], set()
        for name in self.fields:
            unique, k = name, 1
            while unique in seen:
                unique, k = f"{name}#{k}", k + 1
            seen.add(unique)
            names.append(unique)
        return np.dtype([(n, TYPES[(t, s)], (c,)) if c > 1 else (n, TYPES[(t, s)])
                         for n, t, s, c in zip(names, self.types, self.sizes, self.counts)])


def _numbers(path, key: str, values: list, kind):
    try:
        return [kind(v) for v in values]
    except ValueError:
        raise ScanError(f"PCD file '{path}': header line {key} has a value that is not a number: "
                        f"{' '.join(values)!r}") from None


def parse_header(raw: bytes, path) -> PcdHeader:
    """The header at the start of a PCD file's bytes; raises ScanError naming the file and fault."""
    if not raw:
        raise ScanError(f"PCD file '{path}' is empty")
    entries, offset, line_number = {}, 0, 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise ScanError(f"PCD file '{path}' has no DATA line: its header is cut or it is not a PCD file")
        line_number += 1
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            break
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise ScanError(f"PCD file '{path}' has no {key} header line")
    fields = entries["FIELDS"]
    sizes = _numbers(path, "SIZE", entries["SIZE"], int)
    types = [t.upper() for t in entries["TYPE"]]
    counts = _numbers(path, "COUNT", entries.get("COUNT", ["1"] * len(fields)), int)
    for key, values in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(values) != len(fields):
            raise ScanError(f"PCD file '{path}': {key} has {len(values)} entries for the {len(fields)} FIELDS "
                            f"{' '.join(fields)}")
    for name, kind, size, count in zip(fields, types, sizes, counts):
        if (kind, size) not in TYPES:
            raise ScanError(f"PCD file '{path}': field {name!r} has TYPE {kind} with SIZE {size}, which PCD "
                            f"does not define")
        if count < 1:
            raise ScanError(f"PCD file '{path}': field {name!r} has COUNT {count}; it must be ≥ 1")
    width = _numbers(path, "WIDTH", entries.get("WIDTH", ["-1"])[:1], int)[0]
    height = _numbers(path, "HEIGHT", entries.get("HEIGHT", ["1"])[:1], int)[0]
    if "POINTS" in entries:
        points = _numbers(path, "POINTS", entries["POINTS"][:1], int)[0]
    elif width >= 0:
        points = width * height
    else:
        raise ScanError(f"PCD file '{path}' has neither POINTS nor WIDTH in its header")
    if points < 0 or (width >= 0 and width * height != points):
        raise ScanError(f"PCD file '{path}': POINTS {points} does not equal WIDTH × HEIGHT = {width} × {height}")
    viewpoint = tuple(_numbers(path, "VIEWPOINT", entries.get("VIEWPOINT", []), float)) or IDENTITY_VIEWPOINT
    if len(viewpoint) != 7:
        raise ScanError(f"PCD file '{path}': VIEWPOINT needs 7 numbers (tx ty tz qw qx qy qz), got {len(viewpoint)}")
    if not np.all(np.isfinite(viewpoint)):
        raise ScanError(f"PCD file '{path}': VIEWPOINT must be finite, got {' '.join(entries['VIEWPOINT'])}")
    encoding = (entries["DATA"] or [""])[0].lower()
    if encoding not in ENCODINGS:
        raise ScanError(f"PCD file '{path}': DATA {encoding!r} is none of {', '.join(ENCODINGS)}")
    return PcdHeader(fields, sizes, types, counts, points, viewpoint, encoding, offset, line_number + 1,
                     has_viewpoint="VIEWPOINT" in entries)


def _point_count_error(path, found: int, declared: int) -> ScanError:
    """Too few points is a cut file; too many is not (the header or the writer is wrong)."""
    if found < declared:
        return ScanError(f"PCD file '{path}' holds {found} points where its header says {declared}: "
                         f"the file is truncated")
    return ScanError(f"PCD file '{path}' holds more data than its header declares: {found} data lines "
                     f"where POINTS says {declared}")


def _ascii_data(raw: bytes, header: PcdHeader, path) -> np.ndarray:
    dtype = header.dtype()
    width = sum(header.counts)
    rows, numbers, extra = [], [], 0
    text = raw[header.data_start:].decode("ascii", errors="replace")
    for number, line in enumerate(text.splitlines(), header.data_line):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) < width:
            raise ScanError(f"PCD file '{path}' line {number}: {len(tokens)} values where the header declares "
                            f"{width} ({' '.join(header.fields)})")
        if len(tokens) > width:
            extra += 1
        rows.append(tokens[:width])
        numbers.append(number)
    if len(rows) != header.points:
        raise _point_count_error(path, len(rows), header.points)
    if extra:
        warnings.warn(f"PCD file '{path}': {extra} of {len(rows)} data lines have more values than the "
                      f"{width} its header declares; read by the declared fields "
                      f"({' '.join(header.fields)})", InputWarning, stacklevel=5)  # PcdFolder.read / [] caller
    try:
        values = np.array(rows, dtype=np.float64).reshape(len(rows), width)
    except ValueError:
        columns = [name for name, count in zip(header.fields, header.counts) for _ in range(count)]
        for number, tokens in zip(numbers, rows):
            for name, token in zip(columns, tokens):
                try:
                    float(token)
                except ValueError:
                    raise ScanError(f"PCD file '{path}' line {number}: a value is not a number: field {name!r} "
                                    f"holds {token!r} in {' '.join(tokens)!r}") from None
        raise
    _check_integer_fields(values, header, rows, numbers, path)
    data = np.empty(len(rows), dtype)
    column = 0
    for name, count in zip(dtype.names, header.counts):
        block = values[:, column:column + count]
        data[name] = block[:, 0] if count == 1 else block
        column += count
    return data


def _check_integer_fields(values: np.ndarray, header: PcdHeader, rows: list, numbers: list, path) -> None:
    """ScanError naming the line, field and token where an ASCII value of a TYPE I or U field is not an
    integer that the type holds (numpy would cast 1.5 to 1 and −2 to 4294967294 without a word)."""
    column = 0
    for name, kind, size, count in zip(header.fields, header.types, header.sizes, header.counts):
        block = values[:, column:column + count]
        if kind in ("I", "U"):
            limits = np.iinfo(TYPES[(kind, size)])
            with np.errstate(invalid="ignore"):
                bad = (block != np.floor(block)) | (block < limits.min) | (block > limits.max)
            if np.any(bad):
                row, offset = np.argwhere(bad)[0]
                what = "unsigned integers" if kind == "U" else "integers"
                raise ScanError(f"PCD file '{path}' line {numbers[row]}: field {name!r} holds "
                                f"{rows[row][column + offset]}, but its TYPE {kind} SIZE {size} holds {what} "
                                f"{limits.min} … {limits.max} ({int(bad.any(axis=1).sum())} such lines)")
        column += count


def _binary_data(raw: bytes, header: PcdHeader, path) -> np.ndarray:
    dtype = header.dtype()
    body = memoryview(raw)[header.data_start:]
    if header.encoding == "binary":
        expected = header.points * dtype.itemsize
        if len(body) < expected:
            raise _point_count_error(path, len(body) // dtype.itemsize, header.points)
        # PCL pads its binary files with zero bytes (to a page); anything else after the points is data
        if len(body) > expected and bytes(body[expected:]).strip(b"\0\n\r"):
            raise ScanError(f"PCD file '{path}' holds more data than its header declares: {len(body)} bytes where "
                            f"POINTS {header.points} × {dtype.itemsize} bytes per point make {expected}")
        header.trailing_bytes = len(body) - expected  # the caller says so (readers.pcd: once per folder)
        return np.frombuffer(body, dtype, count=header.points)
    if header.points == 0:
        return np.empty(0, dtype)
    if len(body) < 8:
        raise ScanError(f"PCD file '{path}' is truncated: its binary_compressed data has no size words")
    compressed, uncompressed = np.frombuffer(body[:8], np.uint32)
    if len(body) - 8 < compressed:
        raise ScanError(f"PCD file '{path}' is truncated: {len(body) - 8} bytes of compressed data where its "
                        f"size word says {compressed}")
    if uncompressed != header.points * dtype.itemsize:
        raise ScanError(f"PCD file '{path}': its compressed data unpacks to {uncompressed} bytes, not the "
                        f"{header.points} points × {dtype.itemsize} bytes its header declares")
    import lzf  # python-lzf, installed with pypcd4

    buffer = lzf.decompress(bytes(body[8:8 + compressed]), int(uncompressed))
    if buffer is None or len(buffer) != uncompressed:
        raise ScanError(f"PCD file '{path}': its compressed data is corrupt (does not unpack to {uncompressed} bytes)")
    data = np.empty(header.points, dtype)
    offset = 0
    for name in dtype.names:  # binary_compressed stores each field for all points, field after field
        field = dtype[name]
        size = field.itemsize * header.points
        data[name] = np.frombuffer(buffer, field.base, count=size // field.base.itemsize,
                                   offset=offset).reshape((header.points, *field.shape))
        offset += size
    return data


def read_pcd_header(path) -> PcdHeader:
    """The header of a PCD file without reading its data (it is read in blocks up to the DATA line);
    raises ScanError naming the file."""
    path = Path(path)
    raw = b""
    try:
        with open(path, "rb") as handle:
            while True:
                block = handle.read(1 << 16)
                raw += block
                if not block or re.search(rb"^\s*DATA[^\n]*\n", raw, re.M | re.I):
                    break
    except OSError as exc:
        raise ScanError(f"cannot read PCD file '{path}': {exc.strerror or exc}") from None
    return parse_header(raw, path)


def trailing_bytes_message(path, header: PcdHeader) -> str:
    """What to say of a binary file with bytes after its points (header.trailing_bytes)."""
    return (f"PCD file '{path}': {header.trailing_bytes} bytes after the {header.points} points its header "
            f"declares, all zeros or line breaks (PCL pads its binary files so); left out")


def read_pcd(path):
    """(header, structured array of the points) of a PCD file; raises ScanError naming the file. Bytes
    after a binary file's points that are all zeros or line breaks are left out and counted in
    header.trailing_bytes (any other is an error)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScanError(f"cannot read PCD file '{path}': {exc.strerror or exc}") from None
    header = parse_header(raw, path)
    if header.encoding == "ascii":
        return header, _ascii_data(raw, header, path)
    return header, _binary_data(raw, header, path)
