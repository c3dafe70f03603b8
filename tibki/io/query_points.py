"""Points files for `tibki query`: .npy arrays, or text with x y [z] per row, split by whitespace or
commas, with an optional header row that names the columns (the CSV `tibki export --to csv` and
`tibki query -o` write: x,y,z,prob,var,state,class…; only x, y and z are read)."""
from pathlib import Path

import numpy as np

AXES = "xyz"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _first_row(path: Path):
    """(line number, text) of the first line that is neither blank nor a # comment, or (0, "")."""
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            if line.strip() and not line.lstrip().startswith("#"):
                return number, line
    return 0, ""


def _cells(line: str, delimiter) -> list:
    return [c.strip() for c in (line.split(delimiter) if delimiter else line.split())]


def read_query_points(path) -> np.ndarray:
    """(N, 2 or 3) float64 coordinates of a points file; ValueError with a one-line reason (naming the
    row and what it holds) for a file that is not one."""
    path = Path(path)
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    number, first = _first_row(path)
    if not first:
        raise ValueError("it holds no row of coordinates")
    delimiter = "," if "," in first else None
    cells = _cells(first, delimiter)
    header = not _is_number(cells[0])
    if header:
        names = [c.lower() for c in cells]
        missing = [a for a in AXES[:2] if a not in names]
        if missing:
            raise ValueError(f"its header row {first.strip()[:60]!r} names no column {missing[0]!r} "
                             f"(name the columns x, y and z, or give numbers only)")
        columns = [names.index(a) for a in AXES if a in names]
    else:
        columns = list(range(min(len(AXES), len(cells))))
    try:
        return np.loadtxt(path, ndmin=2, delimiter=delimiter, usecols=columns, comments="#",
                          skiprows=number if header else 0)
    except ValueError:
        raise ValueError(_bad_row(path, delimiter, columns, number if header else 0)) from None


def _bad_row(path: Path, delimiter, columns: list, skip: int) -> str:
    """Where a text points file stops being coordinates."""
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            if number <= skip or not line.strip() or line.lstrip().startswith("#"):
                continue
            cells = _cells(line.split("#")[0], delimiter)
            if len(cells) <= max(columns) or not all(_is_number(cells[c]) for c in columns):
                return f"row {number}, {line.strip()[:60]!r}, is not {len(columns)} numbers in the columns read"
    return "its rows are not numbers"
