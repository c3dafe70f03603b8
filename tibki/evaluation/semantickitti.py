"""SemanticKITTI truth for `tibki eval`: the labelled points of a sequence, scan by scan, and class names.

A sequence folder is what the KITTI reader takes (velodyne/*.bin, calib.txt, poses.txt) plus
labels/NNNNNN.label (uint32, the class in the lower 16 bits), mapped to training ids by the
label-map YAML's `learning_map`. The points go to the world frame with the sequence's poses,
as the KITTI reader gives them to a map. Points whose training id is 0 (unlabelled) are left
out: the semantic BKI authors' evaluation ignores them.

One difference from their run: their node queries each scan again after each of the next ten
insertions, so a scan is scored in the map of up to ten scans later; here every scan is scored
in the map as given (usually the whole sequence fused).
"""
from pathlib import Path

import numpy as np
import yaml

from ..core.errors import TibkiError
from ..readers.kitti import KittiSequence, read_label_map
from ..core.scan_input import apply_pose


def read_label_map_yaml(path) -> dict:
    """The label-map YAML as a dict with integer-keyed `learning_map` and `labels` (names), and
    `learning_map_inv` when present; raises TibkiError naming the file and what is missing."""
    path = Path(path)
    if not path.is_file():
        raise TibkiError(f"label map '{path}' does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise TibkiError(f"cannot read label map '{path}': {str(exc).splitlines()[0]}") from None
    out = {}
    for key in ("labels", "learning_map", "learning_map_inv"):
        value = data.get(key) if isinstance(data, dict) else None
        if value is None and key != "learning_map_inv":
            raise TibkiError(f"label map '{path}' has no '{key}' mapping")
        if value is None:
            continue
        try:
            out[key] = {int(k): (str(v) if key == "labels" else int(v)) for k, v in value.items()}
        except (AttributeError, TypeError, ValueError):
            raise TibkiError(f"label map '{path}': '{key}' must map integers to "
                             f"{'names' if key == 'labels' else 'integers'}") from None
    return out


def class_names(label_map, num_class: int) -> list:
    """Names of the training classes 0 … num_class − 1: `labels` of `learning_map_inv`'s raw class,
    else of the smallest raw class that `learning_map` sends there. Raises TibkiError naming the
    file when the label map lacks one of them."""
    data = read_label_map_yaml(label_map)
    names = []
    for train in range(num_class):
        raw = data.get("learning_map_inv", {}).get(train)
        if raw is None:
            raws = sorted(r for r, t in data["learning_map"].items() if t == train)
            raw = raws[0] if raws else None
        if raw is None:
            raise TibkiError(f"label map '{label_map}' has no class {train} (its learning_map sends no raw class "
                             f"there); the map has {num_class} classes")
        if raw not in data["labels"]:
            raise TibkiError(f"label map '{label_map}' has no name in 'labels' for raw class {raw} (class {train})")
        names.append(data["labels"][raw])
    return names


class SequenceTruth:
    """The labelled points of a SemanticKITTI sequence, one scan at a time, in the world frame."""

    def __init__(self, folder, label_map, labels: str = "labels"):
        if label_map is None:
            raise TibkiError(f"SemanticKITTI sequence '{folder}' as truth needs a label map (--label-map: the "
                             f"YAML with labels and learning_map)")
        self.folder, self.label_map = Path(folder), Path(label_map)
        self.sequence = KittiSequence(self.folder)
        self.label_folder = self.folder / labels
        if not self.label_folder.is_dir():
            raise TibkiError(f"SemanticKITTI sequence '{self.folder}' has no {labels}/ folder of ground-truth labels")
        raw_classes = list(read_label_map_yaml(self.label_map)["learning_map"])  # checks the file first
        self.table = read_label_map(self.label_map)
        self.known = np.zeros(len(self.table), bool)
        self.known[raw_classes] = True

    def __len__(self) -> int:
        return len(self.sequence)

    def scan(self, index: int):
        """(world points (N, 3) float64, training ids (N,), label file) of scan `index`, unlabelled left out."""
        scan = self.sequence[index]
        label_path = self.label_folder / (Path(scan.source).stem + ".label")
        if not label_path.is_file():
            raise TibkiError(f"label file '{label_path}' does not exist (scan '{scan.source}')")
        raw = np.fromfile(label_path, dtype=np.uint32)
        if len(raw) != len(scan.points):
            raise TibkiError(f"label file '{label_path}' has {len(raw)} labels for the {len(scan.points)} points "
                             f"of '{scan.source}'")
        classes = (raw & 0xFFFF).astype(np.int64)
        unknown = classes[(classes >= len(self.known)) | ~self.known[np.minimum(classes, len(self.known) - 1)]]
        if len(unknown):
            raise TibkiError(f"label file '{label_path}' has raw class {int(unknown[0])}, which the label map "
                             f"'{self.label_map}' lacks (no learning_map entry)")
        labels = self.table[classes]
        keep = labels > 0
        points, _ = apply_pose(scan.points[keep], scan.pose, 3)
        return points, labels[keep], label_path

    def __iter__(self):
        return (self.scan(i) for i in range(len(self)))
