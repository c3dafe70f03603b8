"""Map quality against exact ground truth: voxel truth, metrics (ROC/AUC, precision/recall,
IoU, coverage), the OctoMap and counting baselines, and the comparison that runs them side by side."""
from .baselines import octomap_from_scans, scored_octomap
from .compare import Scored, compare_maps, scored_bki
from .metrics import class_iou, coverage, roc_auc, roc_curve, state_precision_recall
from .truth import NO_TRUTH, VoxelTruth, octomap_truth, point_truth, world_truth

__all__ = ["octomap_from_scans", "Scored", "compare_maps", "scored_bki", "scored_octomap", "class_iou", "coverage", "roc_auc",
           "roc_curve", "state_precision_recall", "NO_TRUTH", "VoxelTruth", "octomap_truth", "point_truth",
           "world_truth"]
