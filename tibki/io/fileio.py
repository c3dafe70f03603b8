"""Writing files safely: atomic replacement, fixed temporary names, clean-up after a killed run, JSON;
and a progress line on stderr for long saves and loads."""
import json
import os
import sys
import tempfile
import time
from pathlib import Path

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


def write_json(path, values: dict) -> None:
    """JSON file, written atomically."""
    text = json.dumps(values, indent=2).encode()
    atomic_write(path, lambda handle: handle.write(text))


class ProgressLine:
    """A progress(done, total, stage) callback for saves and loads that prints one line on stderr
    (rewritten in place on a terminal) once the operation has taken longer than after_s seconds.

    Call close() when the operation ends: it finishes the line if one was printed."""

    def __init__(self, label: str, stream=None, after_s: float = 1.0, every_s: float = 0.5):
        self.label, self.stream = label, stream if stream is not None else sys.stderr
        self.start, self.after_s, self.every_s = time.perf_counter(), after_s, every_s
        self.last, self.printed = None, False

    def __call__(self, done: int, total: int, stage: str = "") -> None:
        now = time.perf_counter()
        if now - self.start < self.after_s or (self.last is not None and now - self.last < self.every_s
                                                and done < total):
            return
        self.last = now
        share = done / total if total else 1.0
        text = f"{self.label}: {stage} {share:.0%} ({now - self.start:.1f} s)"
        terminal = getattr(self.stream, "isatty", lambda: False)()
        self.stream.write(("\r" + text + "\033[K") if terminal else text + "\n")
        self.stream.flush()
        self.printed = True

    def close(self) -> None:
        """End the line (on a terminal) if anything was printed."""
        if self.printed and getattr(self.stream, "isatty", lambda: False)():
            self.stream.write("\n")
            self.stream.flush()


def with_progress_line(label: str, operation):
    """operation(progress) with a ProgressLine(label) as its progress callback (the CLI's saves and loads)."""
    line = ProgressLine(label)
    try:
        return operation(line)
    finally:
        line.close()
