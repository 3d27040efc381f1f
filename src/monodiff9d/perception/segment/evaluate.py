"""Instance-mask quality of a segmenter: class-aware mask AP and recall at one IoU threshold (numpy).

The matching is COCO's: per class, the detections of every image are taken in decreasing score
order, and each one matches the not-yet-matched ground-truth instance of its class in its image
with the highest mask IoU, if that IoU is at least the threshold (0.5: "AP50"); otherwise it is a
false positive. AP is the area under the precision envelope sampled at COCO's 101 recall points
(``np.linspace(0, 1, 101)``); the reported AP is the mean over the classes that have ground truth
(classes without ground truth are left out, as COCO does). Recall is the fraction of all
ground-truth instances matched by a detection with score at least ``recall_score_threshold``
(because matching runs in score order, those are the matches the detections above the threshold
make on their own). pycocotools is not a dependency; this is the same computation for one IoU.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from monodiff9d.data.categories import category
from monodiff9d.data.frames import FrameRef
from monodiff9d.perception.base import Instance

__all__ = ["MaskEvaluation", "evaluate_masks", "evaluate_segmenter", "ground_truth_instances", "mask_iou"]

COCO_RECALL_POINTS = np.linspace(0.0, 1.0, 101)


class _Masked(Protocol):
    category: int
    mask: np.ndarray


@dataclass(frozen=True)
class MaskEvaluation:
    """The result of :func:`evaluate_masks`.

    Attributes:
        ap50: mean over the classes with ground truth of the per-class mask AP (nan if none has any).
        recall50: matched / all ground-truth instances, over every class (nan without ground truth).
        per_class: category name -> ``{'ap50', 'recall50', 'gt', 'predictions'}`` for every class
            with ground truth or predictions (``ap50`` / ``recall50`` nan without ground truth).
        images, gt, predictions: counts (predictions: all given, whatever their score).
        iou_threshold, recall_score_threshold: the settings.
    """

    ap50: float
    recall50: float
    per_class: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    images: int = 0
    gt: int = 0
    predictions: int = 0
    iou_threshold: float = 0.5
    recall_score_threshold: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "ap50": self.ap50,
            "recall50": self.recall50,
            "per_class": {k: dict(v) for k, v in self.per_class.items()},
            "images": self.images,
            "gt": self.gt,
            "predictions": self.predictions,
            "iou_threshold": self.iou_threshold,
            "recall_score_threshold": self.recall_score_threshold,
        }


def mask_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every mask of ``a`` ``(N, H, W)`` with every mask of ``b`` ``(M, H, W)`` -> ``(N, M)``."""
    a = np.asarray(a, bool).reshape(len(a), -1)
    b = np.asarray(b, bool).reshape(len(b), -1)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"mask_iou: masks of different sizes ({a.shape[1]} and {b.shape[1]} pixels)")
    inter = a.astype(np.float32) @ b.astype(np.float32).T
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def _average_precision(tp: np.ndarray, n_gt: int) -> float:
    """COCO's 101-point interpolated AP of detections sorted by score (``tp``: 1 = matched)."""
    if n_gt == 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, tp.size + 1)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, COCO_RECALL_POINTS, side="left")
    sampled = np.where(idx < tp.size, envelope[np.minimum(idx, tp.size - 1)], 0.0)
    return float(sampled.mean())


def evaluate_masks(
    predictions: Sequence[Sequence[Instance]],
    ground_truths: Sequence[Sequence[_Masked]],
    iou_threshold: float = 0.5,
    recall_score_threshold: float = 0.0,
) -> MaskEvaluation:
    """Class-aware mask AP and recall at ``iou_threshold`` (see the module docstring).

    Args:
        predictions: per image, the detected :class:`Instance` list (category, score, mask).
        ground_truths: per image, the true instances (anything with ``category`` and ``mask``,
            e.g. :class:`Instance` from :func:`ground_truth_instances`).
        iou_threshold: the mask IoU a match needs (0.5).
        recall_score_threshold: the score a detection needs to count for the recall.
    """
    if len(predictions) != len(ground_truths):
        raise ValueError(f"evaluate_masks: {len(predictions)} prediction lists for {len(ground_truths)} images")
    # per class: (score, matched) of every detection; ground-truth count
    dets: dict[int, list[tuple[float, int, bool]]] = {}
    n_gt: dict[int, int] = {}
    order = 0
    for preds, gts in zip(predictions, ground_truths, strict=True):
        for c in {int(g.category) for g in gts} | {int(p.category) for p in preds}:
            g_masks = [np.asarray(g.mask, bool) for g in gts if int(g.category) == c]
            ps = sorted((p for p in preds if int(p.category) == c), key=lambda p: -float(p.score))
            n_gt[c] = n_gt.get(c, 0) + len(g_masks)
            iou = (
                mask_iou(np.stack([np.asarray(p.mask, bool) for p in ps]), np.stack(g_masks))
                if ps and g_masks
                else None
            )
            taken = np.zeros(len(g_masks), bool)
            for i, p in enumerate(ps):
                hit = False
                if iou is not None:
                    cand = np.where(taken, -1.0, iou[i])
                    j = int(np.argmax(cand))
                    if cand[j] >= iou_threshold:
                        taken[j] = hit = True
                # ``order`` breaks score ties in image order, so the result is deterministic
                dets.setdefault(c, []).append((float(p.score), order, hit))
                order += 1
    per_class: dict[str, dict[str, float]] = {}
    aps, matched_total, gt_total = [], 0, 0
    for c in sorted(set(n_gt) | set(dets)):
        d = sorted(dets.get(c, []), key=lambda x: (-x[0], x[1]))
        tp = np.array([h for _, _, h in d], dtype=np.float64)
        ap = _average_precision(tp, n_gt.get(c, 0))
        matched = sum(1 for s, _, h in d if h and s >= recall_score_threshold)
        g = n_gt.get(c, 0)
        per_class[category(c).name] = {
            "ap50": ap,
            "recall50": matched / g if g else float("nan"),
            "gt": g,
            "predictions": len(d),
        }
        if g:
            aps.append(ap)
            matched_total += matched
            gt_total += g
    return MaskEvaluation(
        ap50=float(np.mean(aps)) if aps else float("nan"),
        recall50=matched_total / gt_total if gt_total else float("nan"),
        per_class=per_class,
        images=len(predictions),
        gt=gt_total,
        predictions=sum(len(p) for p in predictions),
        iou_threshold=float(iou_threshold),
        recall_score_threshold=float(recall_score_threshold),
    )


def ground_truth_instances(ref: FrameRef, model_extents: Mapping[str, np.ndarray] | None = None) -> list[Instance]:
    """The labelled instances of a frame (score 1) with their masks from the instance map; instances
    with no visible pixel are left out (no segmenter can find them)."""
    gt = ref.read_ground_truth(model_extents)
    imap = ref.read_instance_map()
    out = []
    for k in range(len(gt)):
        mask = imap == gt.instance_ids[k]
        if mask.any():
            out.append(Instance(int(gt.class_ids[k]), 1.0, mask))
    return out


def evaluate_segmenter(
    segmenter: Callable[[np.ndarray], list[Instance]],
    frames: Sequence[FrameRef],
    *,
    model_extents: Mapping[str, np.ndarray] | None = None,
    iou_threshold: float = 0.5,
    recall_score_threshold: float = 0.0,
) -> MaskEvaluation:
    """Run ``segmenter`` on every frame's colour image and score it against the ground-truth masks
    (:func:`evaluate_masks`)."""
    preds, gts = [], []
    for ref in frames:
        preds.append(segmenter(ref.read_color()))
        gts.append(ground_truth_instances(ref, model_extents))
    return evaluate_masks(preds, gts, iou_threshold, recall_score_threshold)
