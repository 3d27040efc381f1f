"""Pairwise errors and greedy matching of the NOCS protocol, vectorised over thresholds.

The published evaluator (NOCS, CVPR 2019; copied by SPD, DPDN, IST-Net and MonoDiff9D) loops in
Python over thresholds, predictions and ground truths. Here the pairwise errors of a whole dataset
are computed in one numpy pass, and the greedy assignment, which must stay sequential over the
predictions of one image and class, runs once for *all* thresholds at the same time. The results
are identical: the same comparisons in the same order, with the same float32 IoU storage and the
same ``argsort`` tie-breaking as the published code.
"""

from __future__ import annotations

import numpy as np

from monodiff9d.geometry.rotations import DEG, geodesic_angle, y_axis_angle


def pose_errors(RT_pred: np.ndarray, RT_gt: np.ndarray, symmetric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (degrees) and translation error (cm) of prediction/GT pairs.

    Rotations are recovered as ``M / cbrt(det M)``. For y-symmetric pairs the error is the angle
    between the rotated y axes, otherwise the geodesic angle: :func:`~monodiff9d.geometry.rotations.y_axis_angle`
    and :func:`~monodiff9d.geometry.rotations.geodesic_angle` with ``formula='acos'``, the published formulas.
    Both cosines are clamped before ``arccos`` (the published code does not clamp the symmetric one,
    so an exact copy of a symmetric object gives NaN there; it then passes every threshold, as 0 does here).

    Args:
        RT_pred, RT_gt: (P, 4, 4) sRT; symmetric: (P,) bool.
    Returns:
        degrees (P,), centimetres (P,) (``100 * ||t_pred - t_gt||``).
    """
    M1, M2 = RT_pred[:, :3, :3], RT_gt[:, :3, :3]
    R1 = M1 / np.cbrt(np.linalg.det(M1))[:, None, None]
    R2 = M2 / np.cbrt(np.linalg.det(M2))[:, None, None]
    with np.errstate(invalid="ignore", divide="ignore"):  # a zero y axis: NaN, as published
        sym = y_axis_angle(R1, R2, formula="acos")
    rad = np.where(symmetric, sym, geodesic_angle(R1, R2, formula="acos"))
    deg = rad * DEG
    cm = np.linalg.norm(RT_pred[:, :3, 3] - RT_gt[:, :3, 3], axis=-1) * 100.0
    return deg, cm


def match_by_iou(overlaps: np.ndarray, thresholds: np.ndarray, score_threshold: float = 0.0):
    """Greedy 3D-IoU matching of score-sorted predictions to GTs of one image and class.

    Mirrors ``compute_3d_matches``: each prediction (highest score first) walks its GTs in
    decreasing IoU, skips GTs already taken at that threshold, stops at the first IoU strictly
    below the threshold, and matches the first IoU strictly above it (equal or NaN IoUs pass on).

    Args:
        overlaps: (P, G) float32 IoUs, rows sorted by decreasing score.
        thresholds: (T,) IoU thresholds.
    Returns:
        pred_matches (T, P) and gt_matches (T, G): the matched index, or -1.
    """
    P, G = overlaps.shape
    T = thresholds.shape[0]
    pred_m = -np.ones((T, P))
    gt_m = -np.ones((T, G))
    for i in range(P):
        row = overlaps[i]
        order = np.argsort(row)[::-1]
        low = np.nonzero(row[order] < score_threshold)[0]
        if low.size:
            order = order[: low[0]]
        active = np.ones(T, dtype=bool)
        for j in order:
            iou = row[j]
            free = active & (gt_m[:, j] == -1)
            stop = free & (iou < thresholds)
            hit = free & (iou > thresholds)
            gt_m[hit, j] = i
            pred_m[hit, i] = j
            active &= ~(stop | hit)
            if not active.any():
                break
    return pred_m, gt_m


def match_by_pose(degrees: np.ndarray, cms: np.ndarray, degree_thresholds: np.ndarray, shift_thresholds: np.ndarray):
    """Greedy pose matching of one image and class, for every (degree, shift) threshold at once.

    Mirrors ``compute_match_from_degree_cm``: each prediction (in the given, score-sorted order)
    walks its GTs by increasing ``degree + cm`` and takes the first free GT whose errors are both
    not greater than the thresholds (inclusive; NaN errors pass, as in the published code).

    Args:
        degrees, cms: (P, G) errors; thresholds: (D,), (S,).
    Returns:
        pred_matches (D, S, P) and gt_matches (D, S, G).
    """
    P, G = degrees.shape
    D, S = degree_thresholds.shape[0], shift_thresholds.shape[0]
    pred_m = -np.ones((D, S, P))
    gt_m = -np.ones((D, S, G))
    if P == 0 or G == 0:
        return pred_m, gt_m
    total = degrees + cms
    for i in range(P):
        active = np.ones((D, S), dtype=bool)
        for j in np.argsort(total[i]):
            ok_d = ~(degrees[i, j] > degree_thresholds)
            ok_s = ~(cms[i, j] > shift_thresholds)
            hit = active & (gt_m[:, :, j] == -1) & ok_d[:, None] & ok_s[None, :]
            gt_m[hit, j] = i
            pred_m[hit, i] = j
            active &= ~hit
            if not active.any():
                break
    return pred_m, gt_m


def voc_ap(pred_matches: np.ndarray, scores: np.ndarray, num_gt: int) -> np.ndarray:
    """VOC all-point interpolated AP for many threshold rows at once.

    Mirrors ``compute_ap_from_matches_scores`` (including its float32 recall and its ordering of
    tied scores by ``np.argsort(scores)[::-1]``), vectorised over the leading axis.

    Args:
        pred_matches: (K, P) matched GT index or -1 for each prediction, per threshold row.
        scores: (P,) the predictions' scores (same for every row).
        num_gt: the number of ground truths the recall is measured against.
    Returns:
        (K,) AP. With no GT: NaN if there are predictions, 0 if there are none (as published).
    """
    K, P = pred_matches.shape
    if P == 0:
        return np.zeros(K)
    if num_gt == 0:
        return np.full(K, np.nan)
    order = np.argsort(scores)[::-1]
    tp = np.cumsum(pred_matches[:, order] > -1, axis=1)
    precision = tp / (np.arange(P) + 1)
    recall = tp.astype(np.float32) / num_gt
    z = np.zeros((K, 1))
    precision = np.concatenate([z, precision, z], axis=1)
    recall = np.concatenate([z, recall.astype(np.float64), z + 1.0], axis=1)
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    step = recall[:, 1:] - recall[:, :-1]
    return np.where(recall[:, 1:] != recall[:, :-1], step * precision[:, 1:], 0.0).sum(axis=1)
