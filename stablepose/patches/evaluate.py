"""Segmentation accuracy of extracted patches against ground-truth surface labels.

Both segmentations are label images (or label vectors for unorganized clouds): an integer
per pixel, ``-1`` for none. Patches are matched one to one by the Hungarian algorithm on
their intersection over union (IoU); a match counts when its IoU is at least the threshold.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from stablepose.patches.types import Patch

__all__ = ["PatchEvaluation", "evaluate", "labels_from_patches"]


@dataclass(frozen=True)
class PatchEvaluation:
    """What :func:`evaluate` measures.

    Attributes:
        gt_ids: (G,) ground-truth labels that were evaluated.
        pred_ids: (P,) predicted labels that were evaluated.
        iou: (G, P) IoU of every ground-truth/predicted pair.
        matched_iou: (G,) IoU of each ground-truth patch with its Hungarian partner, 0 if none.
        matches: (gt_id, pred_id, iou) for the pairs with IoU >= the threshold.
        mean_iou: mean IoU of those matched pairs (nan if there are none).
        mean_iou_all: mean of ``matched_iou`` over all ground-truth patches (misses count 0).
        precision: fraction of predicted patches matched (nan if none predicted).
        recall: fraction of ground-truth patches matched (nan if none to find).
        kind_accuracy: fraction of matches whose kinds agree; None when kinds were not given.
        iou_threshold: the threshold used.
    """

    gt_ids: np.ndarray
    pred_ids: np.ndarray
    iou: np.ndarray
    matched_iou: np.ndarray
    matches: list[tuple[int, int, float]]
    mean_iou: float
    mean_iou_all: float
    precision: float
    recall: float
    kind_accuracy: float | None
    iou_threshold: float


def _kind_of(kinds, label: int, what: str) -> str:
    try:
        return kinds[label]
    except (KeyError, IndexError):
        raise ValueError(f"{what}: no kind for label {label}") from None


def _labels(x, name: str) -> np.ndarray:
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name}: expected integer labels (-1 = none), found dtype {a.dtype}")
    return a.ravel().astype(np.int64)


def evaluate(pred_labels, gt_labels, pred_kinds: Sequence[str] | Mapping[int, str] | None = None,
             gt_kinds: Sequence[str] | Mapping[int, str] | None = None, valid=None,
             iou_threshold: float = 0.5, min_gt_pixels: int = 0,
             ignore_kinds: tuple[str, ...] = ("other",)) -> PatchEvaluation:
    """Match predicted patches to ground-truth surfaces and score the segmentation.

    Args:
        pred_labels: (H, W) or (N,) int, predicted patch id per pixel, -1 for none (e.g. from
            :func:`labels_from_patches`).
        gt_labels: same shape, ground-truth surface id per pixel, -1 for none.
        pred_kinds: kind ("plane", "cylinder") of each predicted id, indexable by the id
            (a list for ids ``0..P-1`` or a dict); optional.
        gt_kinds: kind of each ground-truth id ("plane", "cylinder", "other"); optional. With
            both kinds given, ``kind_accuracy`` is reported.
        valid: optional bool mask of the same shape; pixels outside it are ignored.
        iou_threshold: a matched pair counts when its IoU is at least this.
        min_gt_pixels: ground-truth surfaces with fewer (valid) pixels are not evaluated.
        ignore_kinds: ground-truth kinds that are not evaluated (needs ``gt_kinds``); "other"
            surfaces are neither planes nor cylinders, so nothing should find them.

    Ground-truth surfaces that are not evaluated (too small, ignored kind) are left out of the
    recall, and predicted patches lying mostly (> 50 %) on them are left out of the
    precision: finding a real but tiny surface is not a false positive.

    Returns:
        A :class:`PatchEvaluation`.
    """
    pred = _labels(pred_labels, "pred_labels")
    gt = _labels(gt_labels, "gt_labels")
    if pred.shape != gt.shape:
        raise ValueError(f"pred_labels/gt_labels: shapes differ, {np.shape(pred_labels)} vs "
                         f"{np.shape(gt_labels)}")
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.size != gt.size:
            raise ValueError(f"valid: expected shape {np.shape(gt_labels)}, found {v.shape}")
        keep = v.ravel()
        pred, gt = pred[keep], gt[keep]
    gt_all, gt_size = np.unique(gt[gt >= 0], return_counts=True)
    pred_all, pred_size = np.unique(pred[pred >= 0], return_counts=True)
    use_gt = gt_size >= min_gt_pixels
    if gt_kinds is not None:
        use_gt &= np.array([_kind_of(gt_kinds, int(g), "gt_kinds") not in ignore_kinds
                            for g in gt_all], dtype=bool)
    # Joint histogram: intersections of every (gt, pred) pair, in one bincount.
    gi = np.searchsorted(gt_all, gt)
    pi = np.searchsorted(pred_all, pred)
    both = (gt >= 0) & (pred >= 0)
    inter = np.bincount(gi[both] * len(pred_all) + pi[both],
                        minlength=len(gt_all) * len(pred_all)).reshape(len(gt_all), len(pred_all))
    union = gt_size[:, None] + pred_size[None, :] - inter
    iou_all = inter / np.maximum(union, 1)
    # A prediction is evaluated unless most of its pixels lie on non-evaluated surfaces.
    on_skipped = inter[~use_gt].sum(axis=0)
    use_pred = on_skipped <= 0.5 * pred_size
    iou = iou_all[np.ix_(use_gt, use_pred)]
    gt_ids, pred_ids = gt_all[use_gt], pred_all[use_pred]

    matched_iou = np.zeros(len(gt_ids))
    matches = []
    if iou.size:
        rows, cols = linear_sum_assignment(-iou)
        matched_iou[rows] = iou[rows, cols]
        matches = [(int(gt_ids[r]), int(pred_ids[c]), float(iou[r, c]))
                   for r, c in zip(rows, cols, strict=True) if iou[r, c] >= iou_threshold]
    good = np.array([m[2] for m in matches])
    kind_acc = None
    if pred_kinds is not None and gt_kinds is not None and matches:
        kind_acc = float(np.mean([_kind_of(pred_kinds, p, "pred_kinds")
                                  == _kind_of(gt_kinds, g, "gt_kinds") for g, p, _ in matches]))
    nan = float("nan")
    return PatchEvaluation(
        gt_ids=gt_ids, pred_ids=pred_ids, iou=iou, matched_iou=matched_iou, matches=matches,
        mean_iou=float(good.mean()) if len(good) else nan,
        mean_iou_all=float(matched_iou.mean()) if len(gt_ids) else nan,
        precision=len(matches) / len(pred_ids) if len(pred_ids) else nan,
        recall=len(matches) / len(gt_ids) if len(gt_ids) else nan,
        kind_accuracy=kind_acc, iou_threshold=iou_threshold)


def labels_from_patches(patches: Sequence[Patch], shape) -> np.ndarray:
    """Label image of patches: ``labels.flat[patch.pixels] = index`` in the list, -1 elsewhere.

    Args:
        patches: patches whose ``pixels`` index an array of ``shape`` (flat indices).
        shape: (H, W) of the image, or (N,) for an unorganized cloud.

    Returns:
        int32 array of ``shape``. Where patches overlap, the later one wins.
    """
    labels = np.full(tuple(shape), -1, dtype=np.int32)
    size = labels.size
    for i, patch in enumerate(patches):
        pix = np.asarray(patch.pixels)
        if pix.size and (pix.min() < 0 or pix.max() >= size):
            raise ValueError(f"patches[{i}].pixels: indices must lie in [0, {size}) for shape "
                             f"{tuple(shape)}, found [{pix.min()}, {pix.max()}]")
        labels.reshape(-1)[pix] = i
    return labels
