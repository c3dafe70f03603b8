"""`tibki eval`: score saved maps against a world, an OctoMap file, labelled points (one file, or a folder
of labelled PCD files) or a SemanticKITTI sequence."""
import math
from pathlib import Path

import numpy as np

from ..core.errors import TibkiError
from .compare import compare_maps, scored_bki
from .metrics import OCCUPIED, confusion, iou_of_confusion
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


def evaluate_files(map_paths, truth: str, label_map=None) -> dict:
    """Metrics of the maps at map_paths against `truth` (see load_truth_world; .bt; labelled points;
    a folder of labelled PCD files, world frame; a SemanticKITTI sequence folder). label_map: the
    SemanticKITTI label-map YAML, which a sequence needs and which names the classes of the point
    protocol. Undefined values (an IoU of a class in neither truth nor prediction, …) are None, not
    NaN, so that the results are valid JSON."""
    return json_ready(_evaluate_files(map_paths, truth, label_map))


def json_ready(values):
    """values with every NaN float (numpy's too) as None, so that json.dumps(..., allow_nan=False) takes it."""
    if isinstance(values, dict):
        return {key: json_ready(value) for key, value in values.items()}
    if isinstance(values, (list, tuple)):
        return [json_ready(value) for value in values]
    if isinstance(values, float) and math.isnan(values):  # np.float64 is a float
        return None
    if isinstance(values, np.floating):
        return None if np.isnan(values) else float(values)
    return values


def _evaluate_files(map_paths, truth: str, label_map=None) -> dict:
    from ..core.map import BKIMap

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
        if Path(truth).is_dir():
            pcd_files = pcd_truth_files(truth)
            if pcd_files:
                return point_protocol(dict(zip(names, maps)), (point_truth(p) + (str(p),) for p in pcd_files),
                                      label_map)
            from .semantickitti import SequenceTruth

            sequence = SequenceTruth(truth, label_map)
            return point_protocol(dict(zip(names, maps)), sequence, label_map)
        points, labels = point_truth(truth)
        return point_protocol(dict(zip(names, maps)), [(points, labels, truth)], label_map)
    finally:
        for bki_map in maps:
            bki_map.destroy()


def pcd_truth_files(folder) -> list:
    """The *.pcd files of a truth folder in natural order, [] for a SemanticKITTI sequence (velodyne/);
    a folder that is neither raises TibkiError saying what each needs."""
    from ..readers.pcd import natural_key

    folder = Path(folder)
    if (folder / "velodyne").is_dir():
        return []
    files = sorted(folder.glob("*.pcd"), key=natural_key)
    if not files:
        raise TibkiError(f"truth folder '{folder}' is neither a SemanticKITTI sequence (velodyne/*.bin, labels/, "
                         f"poses.txt, calib.txt) nor a folder of labelled PCD files (*.pcd with a 'label' field)")
    return files


def _voxel_results(names, maps, truth_at) -> dict:
    resolutions = {m.resolution for m in maps}
    if len(resolutions) != 1 or any(m.dim != 3 for m in maps):
        raise TibkiError(f"voxel evaluation needs 3-D maps of one resolution; got "
                         f"{[(m.dim, m.resolution) for m in maps]}")
    resolution = resolutions.pop()
    return compare_maps({name: scored_bki(m) for name, m in zip(names, maps)},
                        lambda keys: truth_at(keys, resolution))


def point_protocol(maps: dict, scans, label_map=None) -> dict:
    """The semantic BKI authors' SemanticKITTI protocol: query each map at every labelled point.

    scans: (world points (N, 3), truth classes (N,), source) per scan. The predicted class of a
    point is its voxel's class where the map's query says OCCUPIED, else 0 (their
    semantickitti_util.h: a voxel not occupied predicts 0), whatever state rule the map uses.
    Truth class 0 (unlabelled) is ignored; IoU per class over all points of all scans; mIoU the
    mean over the classes in truth or prediction (their notebook's jaccard_score); accuracy the
    share of counted points whose class is right. label_map names the classes.
    """
    from .semantickitti import class_names

    num_classes = {bki_map.num_class for bki_map in maps.values()}
    if len(num_classes) != 1:
        raise TibkiError(f"the point protocol compares maps of one class count, got {sorted(num_classes)}")
    num_class = num_classes.pop()
    names = class_names(label_map, num_class) if label_map is not None else [f"class {c}" for c in range(num_class)]
    counts = {name: np.zeros((num_class, num_class), np.int64) for name in maps}
    points_total = scans_total = 0
    for points, labels, source in scans:
        labels = np.asarray(labels, np.int64)
        if labels.max(initial=0) >= num_class:
            maps_word = "maps" if len(maps) > 1 else "map"
            raise TibkiError(f"{source}: class {int(labels.max())} does not exist in the {maps_word} "
                             f"(num_class {num_class})")
        for name, bki_map in maps.items():
            post = bki_map.query(np.asarray(points, np.float32)[:, :bki_map.dim])
            predicted = np.where(post.state == OCCUPIED, post.label, 0)
            counts[name] += confusion(predicted, labels, num_class)
        points_total, scans_total = points_total + len(labels), scans_total + 1
    truth_points = next(iter(counts.values())).sum(axis=0) if counts else np.zeros(num_class, np.int64)
    out = {"protocol": "semantickitti", "points": int(points_total - truth_points[0]), "scans": scans_total,
           "classes": names, "truth_points": truth_points.tolist()}
    for name, conf in counts.items():
        out[name] = iou_of_confusion(conf, ignore=(0,))
    return out
