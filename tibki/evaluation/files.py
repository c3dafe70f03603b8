"""`tibki eval`: score saved maps against a world, an OctoMap file or labelled points."""
from pathlib import Path

import numpy as np

from ..errors import TibkiError
from .compare import compare_maps, scored_bki
from .metrics import class_iou
from .truth import octomap_truth, point_truth, world_truth


def load_truth_world(spec: str):
    """A World from world.json or `sim:NAME[:SEED]`."""
    from ..sim import World, make_world

    if spec.startswith("sim:"):
        name, _, seed = spec[4:].partition(":")
        if seed and not seed.lstrip("-").isdigit():
            raise TibkiError(f"truth {spec!r}: the seed must be an integer, got {seed!r}")
        return make_world(name or "default", int(seed) if seed else 0)
    return World.load(spec)


def evaluate_files(map_paths, truth: str) -> dict:
    """Metrics of the maps at map_paths against `truth` (see load_truth_world; .bt; labelled points)."""
    from ..map import BKIMap

    names = [Path(p).stem for p in map_paths]
    if len(set(names)) < len(names):
        names = [str(p) for p in map_paths]
    maps = []
    try:
        for path in map_paths:
            maps.append(BKIMap.load(path))
        suffix = Path(truth).suffix
        if truth.startswith("sim:") or suffix == ".json":
            return _voxel_results(names, maps, lambda keys, res: world_truth(load_truth_world(truth), keys, res))
        if suffix in (".bt", ".ot"):
            return _voxel_results(names, maps, lambda keys, res: octomap_truth(truth, keys, res))
        points, labels = point_truth(truth)
        return point_protocol(dict(zip(names, maps)), points, labels, truth)
    finally:
        for bki_map in maps:
            bki_map.destroy()


def _voxel_results(names, maps, truth_at) -> dict:
    resolutions = {m.resolution for m in maps}
    if len(resolutions) != 1 or any(m.dim != 3 for m in maps):
        raise TibkiError(f"voxel evaluation needs 3-D maps of one resolution; got "
                         f"{[(m.dim, m.resolution) for m in maps]}")
    resolution = resolutions.pop()
    return compare_maps({name: scored_bki(m) for name, m in zip(names, maps)},
                        lambda keys: truth_at(keys, resolution))


def point_protocol(maps: dict, points, labels, source: str = "labelled points") -> dict:
    """The SemanticKITTI protocol: query each map at the labelled points, per-class IoU over classes ≥ 1.

    The predicted class is the map's class of largest α at the point's voxel (0, free, where it
    has seen nothing), as semantic-kitti-api's iouEval scores it; truth class 0 is ignored.
    """
    out = {"protocol": "semantickitti", "points": int(len(points))}
    for name, bki_map in maps.items():
        if labels.max(initial=0) >= bki_map.num_class:
            raise TibkiError(f"{source}: class {int(labels.max())} does not exist in map '{name}' "
                             f"(num_class {bki_map.num_class})")
        post = bki_map.query(np.asarray(points, np.float32)[:, :bki_map.dim])
        predicted = np.where(post.observed, post.label, 0)
        out[name] = class_iou(predicted, labels, bki_map.num_class, ignore=(0,))
    return out
