"""One experiment: the same simulated scans fused by several maps, scored against the world's truth."""
import time
from dataclasses import dataclass
from typing import Optional

from ..core.errors import TibkiError
from .baselines import octomap_from_scans, scored_octomap
from .compare import Scored, compare_maps, scored_bki
from .truth import world_truth

OCTOMAP = "octomap"


@dataclass
class Run:
    """A fused map: its name, scored voxels, seconds of fusion (kernels compiled beforehand) and,
    when kept, the tibki map itself (the caller destroys it)."""

    name: str
    scored: Scored
    seconds: float
    resolution: float
    bki_map: Optional[object] = None


def fuse_bki(scans, config, name: str, keep: bool = False) -> Run:
    """Fuse world-frame Scan records into a new tibki map of `config`."""
    from ..core.map import BKIMap
    from ..run.loop import warm_up

    warm_up(config)
    bki_map = BKIMap(config)
    start = time.perf_counter()
    for scan in scans:
        scan.insert_into(bki_map, out_of_extent="drop")
    seconds = time.perf_counter() - start
    run = Run(name, scored_bki(bki_map), seconds, config.resolution, bki_map if keep else None)
    if not keep:
        bki_map.destroy()
    return run


def fuse_octomap(scans, resolution: float, max_range: float) -> Run:
    """Fuse the scans into a standard OctoMap (pyoctomap) with its default sensor model."""
    tree, seconds = octomap_from_scans(scans, resolution, max_range)
    return Run(OCTOMAP, scored_octomap(tree), seconds, resolution)


def octomap_available() -> bool:
    """Whether pyoctomap (the `io` extra) is installed."""
    try:
        import pyoctomap  # noqa: F401
    except ImportError:
        return False
    return True


def score_runs(runs: list, world) -> dict:
    """compare_maps of the runs against the world's exact truth, with each run's fusion seconds."""
    resolutions = {run.resolution for run in runs}
    if len(resolutions) != 1:
        raise TibkiError(f"maps compared on one voxel set need one resolution, got {sorted(resolutions)}")
    resolution = resolutions.pop()
    results = compare_maps({run.name: run.scored for run in runs}, lambda keys: world_truth(world, keys, resolution))
    for run in runs:
        results[run.name]["seconds_fuse"] = run.seconds
    return results
