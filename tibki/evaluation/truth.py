"""Ground truth for map evaluation: per voxel from exact geometry or an OctoMap file, per point from labels.

Voxel truth from a World: a voxel is OCCUPIED when a surface passes within half a voxel
diagonal of its centre (|sdf| ≤ √dim/2 · resolution), FREE when its centre lies outside
every solid and farther than one voxel from any surface (sdf > resolution), and unscored
(NO_TRUTH) otherwise; the class of an occupied voxel is that of the nearest surface.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import TibkiError
from .metrics import FREE, OCCUPIED

NO_TRUTH = -1


@dataclass
class VoxelTruth:
    """Truth at given voxel keys: state FREE / OCCUPIED / NO_TRUTH, and class (0 for free and unscored)."""

    state: np.ndarray
    label: np.ndarray

    @property
    def scored(self) -> np.ndarray:
        """Mask of voxels that have a truth."""
        return self.state != NO_TRUTH


def world_truth(world, keys, resolution: float) -> VoxelTruth:
    """Truth of the voxels with integer keys (M, 3) at `resolution`, from the world's exact geometry."""
    keys = np.asarray(keys)
    if keys.ndim != 2 or keys.shape[1] != 3:
        raise TibkiError(f"world truth needs 3-D voxel keys (M, 3), got shape {keys.shape}")
    sdf, nearest = world.sdf((keys + 0.5) * resolution)
    return truth_of_distances(sdf, world.labels[nearest], resolution)


def truth_of_distances(sdf, nearest_label, resolution: float) -> VoxelTruth:
    """The voxel rule of world_truth on the signed distances of voxel centres to the surfaces and the
    class of each centre's nearest surface."""
    sdf = np.asarray(sdf)
    occupied = np.abs(sdf) <= np.sqrt(3) / 2 * resolution
    free = sdf > resolution
    state = np.full(len(sdf), NO_TRUTH, np.int8)
    state[free], state[occupied] = FREE, OCCUPIED
    label = np.where(occupied, nearest_label, 0).astype(np.int32)
    return VoxelTruth(state, label)


def octomap_truth(path, keys, resolution: float) -> VoxelTruth:
    """Truth from an OctoMap .bt/.ot file: its occupied leaves are OCCUPIED, its free leaves
    FREE, voxels it does not know unscored. Its resolution must equal `resolution`."""
    import pyoctomap

    path = Path(path)
    if not path.is_file():
        raise TibkiError(f"OctoMap truth file '{path}' does not exist")
    tree = pyoctomap.OcTree(0.1)
    if not tree.readBinary(str(path)):
        raise TibkiError(f"cannot read OctoMap file '{path}' (needs a binary .bt)")
    if not np.isclose(tree.getResolution(), resolution):
        raise TibkiError(f"OctoMap truth '{path}' has resolution {tree.getResolution()} m, the map {resolution} m")
    state = np.full(len(keys), NO_TRUTH, np.int8)
    threshold = tree.getOccupancyThres()
    for i, center in enumerate((np.asarray(keys) + 0.5) * resolution):
        node = tree.search(center)
        if node is not None:
            state[i] = OCCUPIED if node.getOccupancy() > threshold else FREE
    return VoxelTruth(state, np.where(state == OCCUPIED, 1, 0).astype(np.int32))


def point_truth(path):
    """Labelled points (xyz, class) for the SemanticKITTI protocol, from .npy / .txt (N × 4) or a PCD
    with a `label` field; raises TibkiError naming the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise TibkiError(f"labelled points file '{path}' does not exist")
    if path.suffix == ".pcd":
        from ..readers.pcd import PcdFolder

        scan = PcdFolder.read(path)
        if scan.labels is None:
            raise TibkiError(f"labelled points file '{path}' has no 'label' field")
        return scan.points.astype(np.float64), scan.labels.astype(np.int64)
    try:
        data = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, ndmin=2, delimiter=None)
    except (OSError, ValueError) as exc:
        raise TibkiError(f"cannot read labelled points file '{path}': {exc}") from None
    if data.ndim != 2 or data.shape[1] < 4:
        raise TibkiError(f"labelled points file '{path}' needs rows x y z class, got shape {data.shape}")
    if not np.all(np.isfinite(data[:, :4])) or np.any(data[:, 3] < 0) or np.any(data[:, 3] != np.round(data[:, 3])):
        raise TibkiError(f"labelled points file '{path}' has non-finite coordinates or classes that are not "
                         f"integers ≥ 0")
    return data[:, :3].astype(np.float64), data[:, 3].astype(np.int64)
