"""CARMEN 2-D laser logs (FLASER / RLASER lines with the laser pose), plain or gzip.

FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta timestamp host logger_timestamp.
Bearings span −90° … +90° over the n readings.

No-return readings. Many lasers (SICK LMS in CARMEN logs) report a beam without an echo
as one fixed value, e.g. 81.83 m in the Intel log. tibki takes the log's largest reading as
such a no-return code only where it recurs as a point mass, as measured ranges do not: it
must occur at least NO_RETURN_MIN_READINGS times, at NO_RETURN_MIN_BEARINGS different beam
indices (a robot standing still reads the same far wall at one bearing again and again, a
no-return code appears at many). Intel: 81.83 in 4,172 readings at all 180 bearings; its
longest genuine reading (25.38) occurs once. A log where the largest value is rarer has no
no-return code, and every reading is a hit. `no_return_value` overrides the detection.

What a no-return beam does is the `no_return` policy (NoReturn): "skip" drops it, "free"
makes it free space up to the no-return range (cut at max_range when the map sets one),
"free:R" free space up to R metres.

Bad records (a malformed line, a non-finite pose, a negative range, a gzip cut short):
with on_bad_record="raise" the first is an error naming the file and line; with "skip"
they are left out, and one InputWarning names the file, how many and the first bad line;
a gzip cut short keeps the records before the cut. No usable record at all is an error.
"""
import gzip
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import InputWarning, ScanError
from .scan import Scan, ScanReader

LASER_TAGS = ("FLASER", "RLASER")
LASER_PREFIXES = tuple(tag.encode() for tag in LASER_TAGS)
NO_RETURN_MIN_READINGS = 20
NO_RETURN_MIN_BEARINGS = 10
BAD_RECORD_POLICIES = ("raise", "skip")


@dataclass(frozen=True)
class NoReturn:
    """What a beam without a return becomes: nothing ("skip") or free space, up to `length`
    metres when given, else up to the no-return range ("free")."""

    free: bool
    length: Optional[float] = None

    @classmethod
    def parse(cls, text: str) -> "NoReturn":
        """"skip", "free" or "free:R" (R metres > 0); raises ScanError otherwise."""
        name, _, length = str(text).strip().partition(":")
        if name == "skip" and not length:
            return cls(free=False)
        if name == "free":
            if not length:
                return cls(free=True)
            try:
                metres = float(length)
            except ValueError:
                metres = float("nan")
            if np.isfinite(metres) and metres > 0:
                return cls(free=True, length=metres)
        raise ScanError(f"no-return policy must be skip, free or free:<metres> (e.g. free:5), got {text!r}")

    def __str__(self) -> str:
        if not self.free:
            return "skip"
        return "free" if self.length is None else f"free:{self.length:g}"


DEFAULT_NO_RETURN = "skip"  # chosen on the Intel log: benchmarks/results/no_return_intel-corrected.md


def detect_no_return(ranges: np.ndarray) -> Optional[float]:
    """The no-return code of a log's (scans × beams) readings, or None when the log has none
    (the rule is in the module docstring)."""
    if ranges.size == 0:
        return None
    largest = ranges.max()
    at_largest = ranges == largest
    bearings = np.unique(np.nonzero(at_largest)[1])
    if at_largest.sum() >= NO_RETURN_MIN_READINGS and len(bearings) >= NO_RETURN_MIN_BEARINGS:
        return float(largest)
    return None


class BadRecord(ValueError):
    """One laser line that cannot be used (the reader adds the file and line)."""


def parse_laser_line(line: str):
    """(ranges, (x, y, theta), timestamp or None) of one FLASER/RLASER line; raises BadRecord.

    After the n readings come the laser pose and the odometry pose (6 numbers), then the
    timestamp, host and logger timestamp (older logs: the timestamp only, or nothing)."""
    parts = line.split()
    tag = parts[0]
    try:
        n = int(parts[1])
    except (ValueError, IndexError):
        raise BadRecord(f"{tag} record has no reading count") from None
    trailing = parts[2 + n:] if n >= 1 else []
    if n < 1 or len(parts) < 2 + n or len(trailing) not in (6, 7, 9):
        raise BadRecord(f"{tag} record announces {parts[1]} readings, but the values after them are not the "
                        f"two poses, timestamp, host and logger timestamp")
    try:
        ranges = np.array(parts[2:2 + n], dtype=np.float64)
        numbers = np.array(trailing[:7] + trailing[8:], dtype=np.float64)  # trailing[7] is the host name
    except ValueError:
        raise BadRecord(f"malformed {tag} record: a value is not a number (or {n} is not its reading count)") from None
    pose, timestamp = numbers[:3], (float(numbers[6]) if len(numbers) > 6 else None)
    if not np.all(np.isfinite(numbers[:6])):
        raise BadRecord(f"laser pose {pose.tolist()} is not finite")
    if np.any(~np.isfinite(ranges) | (ranges < 0)):
        raise BadRecord("a range is negative or not finite")
    return ranges, pose, timestamp


class CarmenLog(ScanReader):
    """The laser scans of a CARMEN log as 2-D world-frame Scans (hits and no-return beams).

    no_return: policy "skip", "free" or "free:R" (see NoReturn); no_return_value: the no-return
    code, detected when None; on_bad_record: "raise" or "skip" (see the module docstring).
    """

    has_timestamps = True

    dim = 2

    def __init__(self, path, no_return: str = DEFAULT_NO_RETURN, no_return_value: float = None,
                 fov_deg: float = 180.0, on_bad_record: str = "raise"):
        self.path = Path(path)
        if not self.path.is_file():
            raise ScanError(f"CARMEN log '{self.path}' does not exist")
        if on_bad_record not in BAD_RECORD_POLICIES:
            raise ScanError(f"on_bad_record must be one of {BAD_RECORD_POLICIES}, got {on_bad_record!r}")
        self.policy = no_return if isinstance(no_return, NoReturn) else NoReturn.parse(no_return)
        self.on_bad_record = on_bad_record
        self.bad_lines, self._warnings = [], []  # line numbers of the records left out; what to tell
        self.records = self._read()
        if not self.records:
            reason = f"; {len(self.bad_lines)} bad (first: line {self.bad_lines[0]})" if self.bad_lines else ""
            raise ScanError(f"CARMEN log '{self.path}' has no usable FLASER/RLASER record{reason}")
        for message in self._warnings:
            warnings.warn(message, InputWarning, stacklevel=2)
        self.no_return = no_return_value if no_return_value is not None else detect_no_return(self._all_ranges())
        self.fov = np.radians(fov_deg)

    def _bad(self, number: int, reason: str) -> None:
        if self.on_bad_record == "raise":
            raise ScanError(f"CARMEN log '{self.path}' line {number}: {reason} (--on-error skip, or "
                            f"on_bad_record='skip', leaves bad records out)")
        self.bad_lines.append(number)

    def _read(self):
        opener = gzip.open if self.path.suffix == ".gz" else open
        records, number, cut = [], 0, None
        try:
            with opener(self.path, "rb") as handle:
                for number, raw in enumerate(handle, 1):
                    if not raw.startswith(LASER_PREFIXES):
                        continue
                    try:
                        ranges, pose, stamp = parse_laser_line(raw.decode("ascii"))
                    except (BadRecord, UnicodeDecodeError) as exc:
                        self._bad(number, str(exc) if isinstance(exc, BadRecord) else "not ASCII text")
                        continue
                    records.append((ranges, pose, float(number) if stamp is None else stamp))
        except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
            cut = exc  # a gzip cut short or damaged: the lines before it were read whole
        except OSError as exc:
            raise ScanError(f"cannot read CARMEN log '{self.path}': {exc.strerror or exc}") from None
        if cut is not None:
            where = f"after line {number}" if number else "at its start"
            message = f"CARMEN log '{self.path}' is cut short or damaged {where} ({cut})"
            if self.on_bad_record == "raise":
                raise ScanError(f"{message}; --on-error skip (on_bad_record='skip') uses the {len(records)} "
                                f"records before it")
            self._warnings.append(f"{message}; using the {len(records)} records before it")
        if self.bad_lines:
            self._warnings.append(f"CARMEN log '{self.path}': left out {len(self.bad_lines)} bad laser record(s), "
                                  f"the first at line {self.bad_lines[0]}")
        return records

    def _all_ranges(self) -> np.ndarray:
        widths = {len(r[0]) for r in self.records}
        if len(widths) == 1:
            return np.stack([r[0] for r in self.records])
        width = max(widths)  # logs with scans of several widths: pad with a value below every reading
        return np.stack([np.pad(r[0], (0, width - len(r[0])), constant_values=-1.0) for r in self.records])

    def __len__(self) -> int:
        return len(self.records)

    def summary(self) -> dict:
        """The no-return value (detected or given, None when the log has none), how many readings
        have it, the policy, and the bad records left out."""
        readings = int((self._all_ranges() >= self.no_return).sum()) if self.no_return is not None else 0
        first_bad = self.bad_lines[0] if self.bad_lines else None
        return {"no_return": {"value": self.no_return, "readings": readings, "policy": str(self.policy)},
                "bad_records": {"count": len(self.bad_lines), "first_line": first_bad}}

    def origins(self, indices):
        """The laser positions (x, y) of those records."""
        return np.array([self.records[i][1][:2] for i in indices], dtype=np.float64)

    def source_of(self, index: int) -> str:
        """The log and record of scan `index`."""
        return f"{self.path} record {index}"

    def __getitem__(self, index: int) -> Scan:
        ranges, (x, y, theta), timestamp = self.records[index]
        bearings = theta + np.linspace(-self.fov / 2, self.fov / 2, len(ranges))
        no_return = ranges >= self.no_return if self.no_return is not None else np.zeros(len(ranges), bool)
        beam_lengths = ranges.copy()
        if self.policy.length is not None:
            beam_lengths[no_return] = np.minimum(ranges[no_return], self.policy.length)
        ends = np.column_stack([x + beam_lengths * np.cos(bearings), y + beam_lengths * np.sin(bearings)])
        pose = np.array([[np.cos(theta), -np.sin(theta), x], [np.sin(theta), np.cos(theta), y], [0, 0, 1.0]])
        free_beams = ends[no_return] if self.policy.free else None  # float64: world coordinates
        return Scan(points=ends[~no_return], pose=pose, timestamp=timestamp,
                    world_frame=True, source=self.source_of(index), free_beams=free_beams)
