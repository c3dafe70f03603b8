"""Checkpoints of a fusion run, consistent at every instant, and what a run reads as they record it
(RunSource: dataset, format, scan selection, run options, a fingerprint of the files behind the scans
held), so that a resumed run or a finished map made otherwise is refused instead of silently mixed.
Looks only at the names and sizes of the files behind the scans, never at the scans."""
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ..core.config import MapConfig
from ..core.errors import MapFileError, TibkiError
from ..core.map import BKIMap
from ..io.fileio import write_json
from .loop import FuseReport
from .outputs import SUMMARY

CHECKPOINT_STATE = "checkpoint.json"


def describe_selection(indices) -> str:
    """A scan selection as START:STOP:STRIDE (every selection the CLI makes is a range), else a hash."""
    indices = [int(i) for i in indices]
    if not indices:
        return "none"
    step = indices[1] - indices[0] if len(indices) > 1 else 1
    if step > 0 and indices == list(range(indices[0], indices[-1] + 1, step)):
        return f"{indices[0]}:{indices[-1] + 1}:{step}"
    return "list " + hashlib.sha256(json.dumps(indices).encode()).hexdigest()[:16]


def scan_fingerprint(dataset: Path, reader, indices) -> str:
    """A hash of what the selected scans are read from: each scan's source (relative to the dataset)
    and the name and size of every file behind them — the scans' own files, and the dataset itself
    when it is one file, else its top-level files that are no scan's (poses, calibration, a bag)."""
    root = str(dataset)
    digest = hashlib.sha256()
    if Path(dataset).is_file():
        files = {root}
    else:
        scan_files = {reader.source_of(i) for i in range(len(reader))}
        files = {str(p) for p in Path(dataset).iterdir() if p.is_file() and str(p) not in scan_files}
    for index in indices:
        source = reader.source_of(index)
        digest.update((source[len(root):] if source.startswith(root) else source).encode() + b"\0")
        if os.path.isfile(source):
            files.add(source)
    for name in sorted(files):
        relative = os.path.relpath(name, root) if name != root else Path(name).name
        digest.update(f"{relative}={os.path.getsize(name)}\0".encode())
    return digest.hexdigest()


@dataclass
class RunSource:
    """What a fusion run reads, as its checkpoints record it: the dataset (path and format), the
    selected scan indices, and a fingerprint of the scans a checkpoint already holds."""

    dataset: Path
    fmt: str
    reader: object
    indices: list
    options: dict = field(default_factory=dict)  # run options outside MapConfig that change the map

    def record(self, done: int, files: bool = True) -> dict:
        """The checkpoint's record after the first `done` selected scans: resolved dataset path, format,
        selection, the map-changing run options (fusion.map_options: --no-return, …) and (unless not
        `files`) scan_fingerprint of those scans (the scans still to come may be fixed meanwhile)."""
        record = {"dataset": str(Path(self.dataset).resolve()), "format": self.fmt,
                  "scans": describe_selection(self.indices), "options": dict(self.options)}
        if files:
            record["fingerprint"] = scan_fingerprint(Path(self.dataset), self.reader, self.indices[:done])
        return record

    def mismatch(self, recorded: Optional[dict], done: int, files: bool = True,
                 what: str = "checkpoint") -> Optional[str]:
        """How a checkpoint's record (`what`: or a finished run's) differs from this run (a phrase), or None
        when it fits; files False leaves the fingerprint of the scans' files out of the comparison."""
        if recorded is None:
            return f"an unrecorded dataset (an older tibki's {what})"
        current = self.record(done, files)
        labels = {"dataset": "another dataset", "format": "another format", "scans": "another scan selection"}
        for name, label in labels.items():
            if recorded.get(name) != current[name]:
                return f"{label}: {recorded.get(name)} ({what}) vs {current[name]} (this run)"
        options = recorded.get("options")
        if options is None and current["options"]:  # an older tibki recorded no options
            given = ", ".join(f"{option_flag(k)} {v}" for k, v in current["options"].items())
            return f"run options it does not record (an older tibki's {what}), where this run has {given}"
        for name in sorted(set(options or {}) | set(current["options"])):
            before, now = (options or {}).get(name), current["options"].get(name)
            if before != now:
                return f"another {option_flag(name)}: {before} ({what}) vs {now} (this run)"
        if files and recorded.get("fingerprint") != current["fingerprint"]:
            return f"other files: the names or sizes of the {done} scans it holds changed since"
        return None


def option_flag(name: str) -> str:
    """--no-return of no_return: how the command line names a run option."""
    return "--" + name.replace("_", "-")


def finished_map_mismatch(outdir: Path, config: MapConfig, source: RunSource) -> Optional[str]:
    """How the finished map in outdir (summary.json present) was made otherwise than this run would make
    it: from another dataset, format, scan selection or run options (the summary's `source`), or with
    another configuration (its config.yaml); None when there is no finished map or it is this run's (or
    its summary records neither, as a run of an older tibki)."""
    outdir = Path(outdir)
    if not (outdir / SUMMARY).is_file():
        return None
    try:
        summary = json.loads((outdir / SUMMARY).read_text())
    except (OSError, ValueError):
        summary = None
    recorded = summary.get("source") if isinstance(summary, dict) else None
    if isinstance(recorded, dict):
        differs = source.mismatch(recorded, len(source.indices), files=False, what="finished map")
        if differs is not None:
            return f"made from {differs}"
    if not (outdir / "config.yaml").is_file():
        return None
    try:
        finished = MapConfig.from_yaml(outdir / "config.yaml")
    except (OSError, TibkiError) as exc:
        return f"whose config.yaml cannot be read ({exc})"
    differs = config_mismatch(finished, config)
    return None if differs is None else f"made with {differs}"


def config_mismatch(recorded: MapConfig, current: MapConfig) -> Optional[str]:
    """The config fields that differ (checkpoint vs this run), or None when the configs are equal."""
    if recorded == current:
        return None
    a, b = recorded.to_dict(), current.to_dict()
    fields = [f"{name} {a.get(name)} vs {b.get(name)}" for name in sorted(set(a) | set(b)) if a.get(name) != b.get(name)]
    return "another configuration: " + ", ".join(fields)


def save_checkpoint(outdir: Path, bki_map: BKIMap, done: int, report: FuseReport,
                    source: Optional[RunSource] = None) -> None:
    """Map and progress so far, consistent at every instant, with what the run reads (RunSource).

    The map goes to a new file first; only then does the state file (written atomically)
    point at it; older map files are removed last. A crash at any point leaves a state that
    names a complete map holding exactly its `done` scans.
    """
    name = f"checkpoint-{done:07d}.npz"
    bki_map.save(outdir / name)
    write_json(outdir / CHECKPOINT_STATE, {"done": done, "map": name, "report": report.to_dict(),
                                           "source": None if source is None else source.record(done)})
    for old in outdir.glob("checkpoint-*.npz"):
        if old.name != name:
            old.unlink()


def read_checkpoint_state(outdir: Path) -> Optional[dict]:
    """The state file of the checkpoint in outdir (done, map, report, source), or None when there is none."""
    state_path = Path(outdir) / CHECKPOINT_STATE
    if not state_path.is_file():
        return None
    try:
        state = json.loads(state_path.read_text())
        int(state["done"]), str(state["map"]), dict(state["report"])
    except (ValueError, KeyError, TypeError) as exc:
        raise MapFileError(f"checkpoint state '{state_path}' is not a tibki checkpoint: {exc}") from None
    return state


def resume_checkpoint(outdir: Path, config: MapConfig, source: RunSource):
    """(map, done, report) from the checkpoint in outdir, or None when there is none.

    Refuses (TibkiError naming what differs) a checkpoint built from another source (dataset,
    format, scan selection, the files of the scans it holds) or with another configuration, since
    its scans would be silently combined with this run's."""
    outdir = Path(outdir)
    state = read_checkpoint_state(outdir)
    if state is None:
        return None
    restart = f"; remove {outdir / CHECKPOINT_STATE} to start afresh"
    differs = source.mismatch(state.get("source"), int(state["done"]))
    if differs is not None:
        raise TibkiError(f"the checkpoint in {outdir} was made from {differs}{restart}")
    bki_map = BKIMap.load(outdir / state["map"])
    differs = config_mismatch(bki_map.config, config)
    if differs is not None:
        bki_map.destroy()
        raise TibkiError(f"the checkpoint in {outdir} was made with {differs}{restart}")
    return bki_map, int(state["done"]), FuseReport.from_dict(state["report"])


def clear_checkpoint(outdir: Path) -> None:
    """Remove the checkpoint files of a finished run."""
    for path in [outdir / CHECKPOINT_STATE, *outdir.glob("checkpoint-*.npz")]:
        if path.exists():
            path.unlink()
