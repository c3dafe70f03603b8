"""What a fusion run writes besides its map: config.yaml, the exports, summary.json (last: its
presence marks a complete run), and the output folder itself, checked, cleared of what a killed run
left, and locked for the run."""
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.config import MapConfig
from ..core.errors import TibkiError
from ..core.map import BKIMap
from ..io.fileio import remove_stale_temps, write_json
from ..kernels.states import STATE_NAMES
from .loop import FuseReport

SUMMARY = "summary.json"  # written last: its presence marks a complete run


def voxel_summary(bki_map: BKIMap) -> dict:
    """Observed voxels by state (and by class for semantic maps)."""
    table = bki_map.extract()
    states = np.bincount(table.state, minlength=3)
    summary = {"voxels": len(table), "voxels_by_state": {name: int(states[i]) for i, name in enumerate(STATE_NAMES)}}
    if bki_map.num_class > 2:
        occupied = table.state == 1
        summary["occupied_voxels_by_class"] = np.bincount(table.label[occupied],
                                                          minlength=bki_map.num_class).tolist()
    return summary


def write_run_outputs(outdir: Path, bki_map, config: MapConfig, report: FuseReport, exports, map_path,
                      started: float, **summary_fields) -> dict:
    """config.yaml, the exports and summary.json of a finished fusion run in outdir; returns the summary.

    summary_fields (dataset, format, scans, …) lead the summary; the report's counts, the map's
    voxel counts and seconds_total (since `started`, a perf_counter reading, exports included) follow."""
    from ..io.exports import export_map

    config.save_yaml(outdir / "config.yaml")
    written = [str(export_map(bki_map, e, outdir / f"map.{e}")) for e in exports]
    summary = {**summary_fields, **report.to_dict(), **voxel_summary(bki_map),
               "seconds_total": time.perf_counter() - started, "map": str(map_path), "exports": written}
    summary["points_dropped"]["skipped_scans"] = len(report.skipped)
    write_json(outdir / SUMMARY, summary)  # last, so a run killed before it leaves no summary
    return summary


def prepare_outdir(outdir: Path) -> list:
    """Before any fusion: make sure outdir is a folder this process can write (creating it), and
    clear what a killed earlier run left there — temporary files (returned) and its summary.json,
    which would otherwise describe a map that the new run replaces."""
    make_outdir(outdir)
    stale = remove_stale_temps(outdir)
    (Path(outdir) / SUMMARY).unlink(missing_ok=True)
    return stale


def make_outdir(outdir: Path) -> None:
    """outdir as a folder this process can write (created where missing); TibkiError naming it otherwise."""
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise TibkiError(f"output folder '{outdir}' is a file, not a folder")
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TibkiError(f"cannot create output folder '{outdir}': {exc.strerror}") from None
    try:
        with tempfile.TemporaryFile(dir=outdir):
            pass
    except OSError as exc:
        raise TibkiError(f"output folder '{outdir}' is not writable: {exc.strerror}") from None


LOCK_FILE = ".tibki.lock"


class OutdirLock:
    """An exclusive lock on an output folder for one run: flock on OUTDIR/.tibki.lock, which holds the
    pid of the run that has it; a second run is refused at once (TibkiError naming that pid). The
    kernel releases the lock of a killed run; release() removes the file (under the lock, so that a run
    waiting on the old file notices it was removed and takes a new one)."""

    def __init__(self, outdir: Path):
        import fcntl

        self.path = Path(outdir) / LOCK_FILE
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise TibkiError(f"{outdir} is in use by another tibki run (pid {holder})") from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:  # the run before removed it between our open and flock
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
