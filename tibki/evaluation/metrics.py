"""Map-quality metrics on voxel (or point) sets, as plain numpy.

ROC and AUC of the occupancy probability against binary truth (ties handled exactly: AUC is
the Mann–Whitney probability that an occupied voxel scores above a free one, ties counting
one half); precision and recall of the free and occupied states; per-class IoU from a
confusion matrix as semantic-kitti-api computes it; coverage.
"""
import numpy as np

from ..kernels.states import FREE, OCCUPIED, UNKNOWN  # noqa: F401 (used here and by the evaluation modules)


def roc_curve(scores, positive):
    """(false positive rate, true positive rate, thresholds), one point per distinct score,
    from the strictest threshold to the loosest; starts at (0, 0) and ends at (1, 1)."""
    scores, positive = np.asarray(scores, np.float64), np.asarray(positive, bool)
    _check_two_classes(positive)
    order = np.argsort(-scores, kind="stable")
    scores, positive = scores[order], positive[order]
    last_of_value = np.r_[np.flatnonzero(np.diff(scores) != 0), len(scores) - 1]
    tp = np.cumsum(positive)[last_of_value]
    fp = (last_of_value + 1) - tp
    tpr = np.r_[0.0, tp / positive.sum()]
    fpr = np.r_[0.0, fp / (~positive).sum()]
    return fpr, tpr, np.r_[np.inf, scores[last_of_value]]


def roc_auc(scores, positive) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties ½."""
    scores, positive = np.asarray(scores, np.float64), np.asarray(positive, bool)
    _check_two_classes(positive)
    ranks = _average_ranks(scores)
    n_pos, n_neg = positive.sum(), (~positive).sum()
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def _average_ranks(values) -> np.ndarray:
    """Ranks 1 … n, tied values sharing their mean rank."""
    order = np.argsort(values, kind="stable")
    sorted_values = values[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_values) != 0) + 1]
    ends = np.r_[starts[1:], len(values)]
    mean_rank = (starts + ends + 1) / 2.0  # ranks start+1 … end
    ranks = np.empty(len(values))
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def _check_two_classes(positive) -> None:
    if positive.all() or not positive.any():
        raise ValueError(f"ROC needs both occupied and free truth; got {int(positive.sum())} of {len(positive)} "
                         f"positive")


def state_precision_recall(predicted, truth) -> dict:
    """Precision and recall of the FREE and OCCUPIED states (UNKNOWN predictions count as neither).

    precision_s = |pred s ∧ truth s| / |pred s|, recall_s = |pred s ∧ truth s| / |truth s|
    (NaN where the denominator is 0).
    """
    predicted, truth = np.asarray(predicted), np.asarray(truth)
    out = {}
    for name, state in (("free", FREE), ("occupied", OCCUPIED)):
        hit = np.sum((predicted == state) & (truth == state))
        out[f"{name}_precision"] = _ratio(hit, np.sum(predicted == state))
        out[f"{name}_recall"] = _ratio(hit, np.sum(truth == state))
    return out


def coverage(predicted) -> float:
    """Fraction of the scored voxels the map classifies (free or occupied rather than unknown)."""
    predicted = np.asarray(predicted)
    return _ratio(np.sum(predicted != UNKNOWN), len(predicted))


def confusion(predicted, truth, num_class: int) -> np.ndarray:
    """(num_class, num_class) int64 counts, [predicted class, truth class]; classes lie in 0 … num_class − 1."""
    predicted, truth = np.asarray(predicted, np.int64), np.asarray(truth, np.int64)
    for name, values in (("predicted", predicted), ("truth", truth)):
        if len(values) and (values.min() < 0 or values.max() >= num_class):
            raise ValueError(f"{name} classes must lie in 0 … {num_class - 1}; got {values.min()} … {values.max()}")
    return np.bincount(predicted * num_class + truth, minlength=num_class * num_class).reshape(num_class, num_class)


def class_iou(predicted, truth, num_class: int, ignore=(0,), mean_classes=None) -> dict:
    """Per-class IoU, mIoU and accuracy of predicted against truth classes (see iou_of_confusion)."""
    return iou_of_confusion(confusion(predicted, truth, num_class), ignore, mean_classes)


def iou_of_confusion(conf, ignore=(0,), mean_classes=None) -> dict:
    """Per-class IoU, mIoU and accuracy from a [predicted, truth] confusion matrix, as
    semantic-kitti-api's iouEval does.

    Points or voxels whose truth is in `ignore` are left out entirely; a prediction of an
    ignored class on another class's truth is a false negative of that class. IoU_c =
    TP / (TP + FP + FN); mIoU is the mean over `mean_classes` (default: the classes not
    ignored); accuracy is the share of the counted points whose class is right. One difference
    from the api: a class absent from both truth and prediction has no IoU (NaN) and is left out
    of the mean, where the api would count it as 0 (the same whenever every class occurs, as in
    the benchmark). This is how the semantic BKI authors average (sklearn's jaccard_score over
    the classes in truth or prediction; their README's "n/a").
    """
    conf = np.array(conf, np.int64)
    num_class = len(conf)
    conf[:, list(ignore)] = 0
    tp = np.diag(conf).astype(np.float64)
    fp = conf.sum(axis=1) - tp
    fn = conf.sum(axis=0) - tp
    union = tp + fp + fn
    iou = np.where(union > 0, tp / np.maximum(union, 1), np.nan)
    iou[list(ignore)] = np.nan
    values = iou[list(mean_classes if mean_classes is not None else
                      [c for c in range(num_class) if c not in ignore])]
    return {"iou": iou.tolist(), "miou": float(np.nanmean(values)) if np.any(np.isfinite(values)) else float("nan"),
            "accuracy": _ratio(tp.sum(), conf.sum())}


def _ratio(numerator, denominator) -> float:
    return float(numerator / denominator) if denominator else float("nan")
