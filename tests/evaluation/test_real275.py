"""The evaluator on a real REAL275 frame: ground truth against itself and known perturbations."""

from __future__ import annotations

import numpy as np
import pytest

from monodiff9d.evaluation.metrics import evaluate
from monodiff9d.evaluation.results import ImageResult
from monodiff9d.geometry.rotations import rotation_about_axis
from monodiff9d.io import load_pickle


@pytest.fixture(scope="module")
def label(real275_dir):
    return load_pickle(real275_dir / "Real/test/scene_4/0004_label.pkl")


def _result(label, pred_RTs=None, keep=None) -> ImageResult:
    n = len(label["class_ids"])
    keep = np.arange(n) if keep is None else np.asarray(keep)
    pred = label["poses"] if pred_RTs is None else pred_RTs
    return ImageResult.from_dict(
        {
            "gt_class_ids": label["class_ids"],
            "gt_RTs": label["poses"],
            "gt_scales": label["size"],
            "gt_handle_visibility": label["handle_visibility"],
            "pred_class_ids": label["class_ids"][keep],
            "pred_RTs": np.asarray(pred)[keep],
            "pred_scales": label["size"][keep],
            "pred_scores": np.linspace(0.9, 0.5, n)[keep],
        }
    )


def _turned(label, axis, degrees, which=None):
    """Poses turned by ``degrees`` about an object axis (``RT @ Rot``), for the objects in ``which``."""
    RTs = label["poses"].copy()
    rot = np.eye(4)
    rot[:3, :3] = rotation_about_axis(axis, np.deg2rad(degrees))
    for i in range(len(RTs)) if which is None else which:
        RTs[i] = RTs[i] @ rot
    return RTs


@pytest.mark.parametrize("variant", ["aabb", "obb"])
def test_ground_truth_against_itself_is_perfect(label, variant):
    res = evaluate([_result(label)], iou_variant=variant)
    iou = np.asarray(res.thresholds.iou)
    present = res.num_gt > 0
    # This frame holds every category but the bowl, which is then left out of the means.
    assert present.tolist() == [True, False, True, True, True, True]
    assert np.isnan(res.iou_ap[1]).all() and np.isnan(res.pose_ap[1]).all()
    np.testing.assert_allclose(res.iou_ap[present][:, iou < 1.0], 1.0)
    np.testing.assert_allclose(res.iou_map[iou < 1.0], 1.0)
    # IoU matching is strict, so nothing can match at IoU 1.0.
    np.testing.assert_allclose(res.iou_ap[present][:, iou == 1.0], 0.0)
    np.testing.assert_allclose(res.pose_ap[present][:, 1:, 1:], 1.0)
    np.testing.assert_allclose(res.pose_map[1:, 1:], 1.0)
    # Inclusive shift threshold: the exact copy passes even at 0 cm.
    np.testing.assert_allclose(res.pose_map[1:, 0], 1.0)
    np.testing.assert_allclose(res.pairs.degrees[res.pairs.pred == res.pairs.gt], 0.0, atol=1e-6)


@pytest.mark.parametrize("variant", ["aabb", "obb"])
def test_five_cm_shift_along_object_up_axis(label, variant):
    RTs = label["poses"].copy()
    R = label["rotations"]
    RTs[:, :3, 3] += 0.05 * R[:, :, 1]  # 5 cm along each object's own y axis
    res = evaluate([_result(label, RTs)], iou_variant=variant)
    same = res.pairs.pred == res.pairs.gt
    # The label rotations are float32, so their columns are unit length to about 1e-7.
    np.testing.assert_allclose(res.pairs.cm[same], 5.0, rtol=1e-6)
    np.testing.assert_allclose(res.pairs.degrees[same], 0.0, atol=1e-4)
    if variant == "obb":
        # A box slid along its own axis by d overlaps (h - d) / (h + d) of itself.
        h = label["scales"] * label["size"][:, 1]
        np.testing.assert_allclose(res.pairs.iou[same], (h - 0.05) / (h + 0.05), rtol=1e-6)
    deg = list(res.thresholds.degrees)
    cm = list(res.thresholds.shifts_cm)
    # The errors sit on the 5 cm threshold up to round-off; the neighbouring thresholds are clear.
    np.testing.assert_allclose(res.pose_map[deg.index(1), cm.index(5.5)], 1.0)
    np.testing.assert_allclose(res.pose_map[deg.index(60), cm.index(4.5)], 0.0)


def test_ten_degree_turn_about_x(label):
    res = evaluate([_result(label, _turned(label, [1.0, 0.0, 0.0], 10.0))], iou_variant="aabb")
    same = res.pairs.pred == res.pairs.gt
    # Both the geodesic and the y-axis error of a turn about x equal the turn.
    np.testing.assert_allclose(res.pairs.degrees[same], 10.0, atol=1e-4)
    np.testing.assert_allclose(res.pairs.cm[same], 0.0, atol=1e-9)
    deg = list(res.thresholds.degrees)
    np.testing.assert_allclose(res.pose_map[deg.index(11), 0], 1.0)
    # At 0 cm only its own GT is in reach (at "any shift" a bottle may take the other bottle).
    np.testing.assert_allclose(res.pose_map[deg.index(9), 0], 0.0)


def _clip_polygon(poly: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: keep the part of convex polygon ``poly`` left of the edge a->b (naive, 2D)."""
    out = []
    side = lambda p: (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])  # noqa: E731
    for k in range(len(poly)):
        p, q = poly[k], poly[(k + 1) % len(poly)]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if sp * sq < 0:
            out.append(p + (q - p) * sp / (sp - sq))
    return np.array(out)


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_twenty_degree_turn_of_a_can_about_y(label):
    can = int(np.nonzero(label["class_ids"] == 4)[0][0])
    res = evaluate([_result(label, _turned(label, [0.0, 1.0, 0.0], 20.0, [can]))], iou_variant="obb")
    pair = (res.pairs.pred == can) & (res.pairs.gt == can)
    assert res.pairs.degrees[pair] == pytest.approx(0.0, abs=1e-4)  # symmetric about y: no error
    # The 20-step search (every 18°) leaves a 2° residual turn about the shared y axis: the IoU is
    # that of the x-z rectangles turned by 2° (computed here independently in 2D) times the height.
    w, _, d = label["scales"][can] * label["size"][can]
    rect = np.array([[w, d], [-w, d], [-w, -d], [w, -d]]) / 2
    c, s = np.cos(np.deg2rad(2.0)), np.sin(np.deg2rad(2.0))
    turned = rect @ np.array([[c, s], [-s, c]])
    inter = rect
    for k in range(4):
        inter = _clip_polygon(inter, turned[k], turned[(k + 1) % 4])
    want = _area(inter) / (2 * w * d - _area(inter))
    assert res.pairs.iou[pair][0] == pytest.approx(want, rel=1e-6)
