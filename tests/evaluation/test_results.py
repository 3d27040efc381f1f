"""Validation of the results layout and the results folder reader."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from monodiff9d.evaluation.results import ImageResult, load_results_dir, save_results_dir
from monodiff9d.io import UnsafePickleError


def _valid():
    RT = np.eye(4)
    return {
        "gt_class_ids": [1],
        "gt_RTs": [RT],
        "gt_scales": [[0.5, 0.7, 0.5]],
        "gt_handle_visibility": [1],
        "pred_class_ids": [1],
        "pred_RTs": [RT],
        "pred_scales": [[0.5, 0.7, 0.5]],
        "pred_scores": [0.9],
    }


def test_empty_lists_become_empty_arrays():
    d = _valid()
    for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores"):
        d[k] = []
    r = ImageResult.from_dict(d)
    assert r.pred_RTs.shape == (0, 4, 4) and r.pred_scales.shape == (0, 3) and r.num_pred == 0


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("gt_RTs", None, "missing results key"),
        ("gt_RTs", [[1, 2]], r"'gt_RTs' must have shape \(N, 4, 4\)"),
        ("pred_scores", [0.9, 0.8], "'pred_scores' has 2 rows but 'pred_class_ids' has 1"),
        ("pred_class_ids", [7], "expected class ids 1..6"),
        ("gt_class_ids", [0], "expected class ids 1..6"),
        ("pred_RTs", [np.full((4, 4), np.nan)], "non-finite"),
        ("pred_RTs", [np.ones((4, 4))], r"last rows must be exactly \[0, 0, 0, 1\]"),
        ("gt_scales", [["a", "b", "c"]], "not numeric"),
    ],
)
def test_bad_input_is_named(key, value, message):
    d = _valid()
    if value is None:
        del d[key]
    else:
        d[key] = value
    with pytest.raises(ValueError, match=message) as e:
        ImageResult.from_dict(d, source="results_0001.pkl")
    assert "results_0001.pkl" in str(e.value)


def test_folder_round_trip(tmp_path):
    rs = [ImageResult.from_dict({**_valid(), "image_id": f"scene_1_{i:04d}"}) for i in range(3)]
    save_results_dir(tmp_path, rs)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"results_scene_1_{i:04d}.pkl" for i in range(3)]
    back = load_results_dir(tmp_path)
    assert [r.image_id for r in back] == ["scene_1_0000", "scene_1_0001", "scene_1_0002"]
    np.testing.assert_array_equal(back[1].gt_RTs, rs[1].gt_RTs)


def test_folder_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a folder"):
        load_results_dir(tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="no results_"):
        load_results_dir(tmp_path)
    (tmp_path / "results_x.pkl").write_bytes(pickle.dumps(__import__("collections").Counter()))
    with pytest.raises(UnsafePickleError, match=r"results_x\.pkl"):
        load_results_dir(tmp_path)


# --------------------------------------------------------------------------------------------------
# Degenerate entries: ground truth always an error; predictions an error, or misses when lenient.
# --------------------------------------------------------------------------------------------------

ZERO_ROTATION = np.diag([0.0, 0.0, 0.0, 1.0])


def _two_preds():
    """Two GTs of class 1 and a prediction on each (row 1 is the one made degenerate)."""
    RT1 = np.eye(4)
    RT1[:3, 3] = [0.5, 0.0, 1.0]
    d = _valid()
    d.update(
        gt_class_ids=[1, 1],
        gt_RTs=[np.eye(4), RT1],
        gt_scales=[[0.5, 0.7, 0.5]] * 2,
        gt_handle_visibility=[1, 1],
        pred_class_ids=[1, 1],
        pred_RTs=[np.eye(4), RT1],
        pred_scales=[[0.5, 0.7, 0.5]] * 2,
        pred_scores=[0.9, 0.8],
        pred_bboxes=[[0, 0, 10, 10], [5, 5, 20, 20]],
    )
    return d


def _set_row(d, key, row, value):
    a = [np.asarray(v, dtype=float) for v in d[key]]
    a[row] = np.asarray(value, dtype=float)
    d[key] = a


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("gt_scales", [0, 0, 0], r"'gt_scales' row 1 is \[0, 0, 0\]: expected finite positive extents"),
        ("gt_scales", [0.5, -0.7, 0.5], r"'gt_scales' row 1 is \[0.5, -0.7, 0.5\]"),
        ("gt_scales", [0.5, np.nan, 0.5], r"'gt_scales' row 1 is \[0.5, nan, 0.5\]"),
        ("gt_RTs", ZERO_ROTATION, r"'gt_RTs' row 1 has a rotation block with determinant 0: expected a finite sRT"),
        ("gt_RTs", np.diag([1e-5, 1e-5, 1e-5, 1.0]), r"'gt_RTs' row 1 has a rotation block with determinant 1e-15"),
        ("gt_RTs", np.diag([np.inf, 1.0, 1.0, 1.0]), r"'gt_RTs' row 1 holds non-finite values"),
    ],
)
@pytest.mark.parametrize("lenient", [False, True])
def test_degenerate_ground_truth_is_an_error(key, value, message, lenient):
    d = _two_preds()
    _set_row(d, key, 1, value)
    with pytest.raises(ValueError, match=r"^results_x\.pkl: " + message):
        ImageResult.from_dict(d, source="results_x.pkl", lenient=lenient)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("pred_class_ids", [1, 1.7], r"'pred_class_ids' holds non-integer values \[1.7\]: expected integers"),
        ("gt_class_ids", [np.nan, 1], r"'gt_class_ids' holds non-integer values \[nan\]"),
        ("gt_handle_visibility", [1, 0.5], r"'gt_handle_visibility' holds non-integer values \[0.5\]"),
        ("gt_handle_visibility", [1, 2], r"'gt_handle_visibility' holds \[2\]; expected 0 \(hidden\) or 1"),
        ("pred_RTs", [np.eye(4), np.ones((4, 4))], r"'pred_RTs' last rows must be exactly \[0, 0, 0, 1\]"),
    ],
)
def test_ids_and_flags_must_be_integers_and_are_never_truncated(key, value, message):
    d = _two_preds()
    d[key] = value
    for lenient in (False, True):
        with pytest.raises(ValueError, match=r"^results_x\.pkl: " + message):
            ImageResult.from_dict(d, source="results_x.pkl", lenient=lenient)
    # Integer-valued floats (as numpy writes ids in float arrays) are fine.
    d = _two_preds()
    d[key if key != "pred_RTs" else "pred_class_ids"] = [1.0, 1.0]
    assert ImageResult.from_dict(d).gt_class_ids.dtype == np.int64


DEGENERATE_PREDICTIONS = [
    ("pred_scales", [np.nan, 0.7, 0.5], r"'pred_scales' row 1 is \[nan, 0.7, 0.5\]: expected finite positive extents"),
    ("pred_scales", [0.5, 0.0, 0.5], r"'pred_scales' row 1 is \[0.5, 0, 0.5\]"),
    ("pred_scales", [-0.5, 0.7, 0.5], r"'pred_scales' row 1 is \[-0.5, 0.7, 0.5\]"),
    ("pred_scales", [np.inf, 0.7, 0.5], r"'pred_scales' row 1 is \[inf, 0.7, 0.5\]"),
    ("pred_RTs", ZERO_ROTATION, r"'pred_RTs' row 1 has a rotation block with determinant 0"),
    ("pred_RTs", np.diag([1.0, 1.0, np.nan, 1.0]), r"'pred_RTs' row 1 holds non-finite values"),
    ("pred_scores", np.inf, r"'pred_scores' row 1 is inf: expected a finite score"),
    ("pred_scores", np.nan, r"'pred_scores' row 1 is nan"),
]


@pytest.mark.parametrize(("key", "value", "message"), DEGENERATE_PREDICTIONS)
def test_degenerate_prediction_is_an_error_or_a_dropped_miss(key, value, message):
    d = _two_preds()
    _set_row(d, key, 1, value)
    with pytest.raises(ValueError, match=r"^results_x\.pkl: " + message + r".*1 in this file.*--lenient") as e:
        ImageResult.from_dict(d, source="results_x.pkl")
    assert "\n" not in str(e.value)
    r = ImageResult.from_dict(d, source="results_x.pkl", lenient=True)
    assert r.num_pred == 1 and r.extra["dropped_predictions"] == 1 and r.num_gt == 2
    np.testing.assert_array_equal(r.pred_RTs[0], np.eye(4))
    assert r.pred_scores.tolist() == [0.9] and r.pred_bboxes.tolist() == [[0, 0, 10, 10]]
    clean = ImageResult.from_dict(_two_preds(), lenient=True)
    assert clean.num_pred == 2 and clean.extra["dropped_predictions"] == 0


@pytest.mark.parametrize(("key", "value"), [(k, v) for k, v, _ in DEGENERATE_PREDICTIONS])
def test_a_dropped_prediction_scores_exactly_as_a_miss(key, value):
    from monodiff9d.evaluation.metrics import evaluate

    d = _two_preds()
    _set_row(d, key, 1, value)
    lenient = evaluate([ImageResult.from_dict(d, lenient=True)])
    missed = _two_preds()
    for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores", "pred_bboxes"):
        missed[k] = missed[k][:1]
    miss = evaluate([ImageResult.from_dict(missed)])
    full = evaluate([ImageResult.from_dict(_two_preds())])
    np.testing.assert_array_equal(lenient.iou_ap, miss.iou_ap)
    np.testing.assert_array_equal(lenient.pose_ap, miss.pose_ap)
    # Never a free match: the missed GT lowers the IoU APs (recall 1/2), where both predictions score 1.
    assert lenient.headline()["bottle"]["IoU50"] == pytest.approx(0.5)
    assert full.headline()["bottle"]["IoU50"] == pytest.approx(1.0)
    assert (lenient.pairs.pred == 0).all()


def test_untrained_looking_valid_results_evaluate_without_warnings():
    """Random rotations, scales, translations, classes and scores: valid input, so no numpy RuntimeWarning."""
    import warnings

    from monodiff9d.evaluation.metrics import evaluate
    from monodiff9d.geometry.rotations import random_rotations

    rng = np.random.default_rng(3)

    def srt(n):
        RT = np.tile(np.eye(4), (n, 1, 1))
        RT[:, :3, :3] = rng.uniform(0.01, 0.5, (n, 1, 1)) * random_rotations(n, rng)
        RT[:, :3, 3] = rng.normal([0, 0, 1], 0.1, (n, 3))
        return RT

    results = []
    for _ in range(6):
        G, P = int(rng.integers(0, 6)), int(rng.integers(0, 10))
        gt_RT, pred_RT = srt(G), srt(P)
        pred_RT[: min(G, P)] = gt_RT[: min(G, P)]  # some exact copies too (arccos at the clamp)
        d = {
            "gt_class_ids": rng.integers(1, 7, G),
            "gt_RTs": gt_RT,
            "gt_scales": rng.uniform(1e-3, 1.0, (G, 3)),
            "gt_handle_visibility": rng.integers(0, 2, G),
            "pred_class_ids": rng.integers(1, 7, P),
            "pred_RTs": pred_RT,
            "pred_scales": rng.uniform(1e-3, 1.0, (P, 3)),
            "pred_scores": rng.uniform(-1.0, 1.0, P),
        }
        d["pred_class_ids"][: min(G, P)] = d["gt_class_ids"][: min(G, P)]
        d["pred_scales"][: min(G, P)] = d["gt_scales"][: min(G, P)]
        results.append(ImageResult.from_dict(d))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for variant in ("legacy", "aabb", "obb"):
            res = evaluate(results, iou_variant=variant)
            assert np.all(np.isfinite(res.pairs.iou)) and np.all(np.isfinite(res.pairs.degrees))


def test_evaluate_results_cli_rejects_or_scores_degenerate_predictions(tmp_path, capsys):
    from monodiff9d.cli.main import main

    d = _two_preds()
    _set_row(d, "pred_scales", 1, [np.nan, 0.7, 0.5])
    save_results_dir(tmp_path, [ImageResult.from_dict(_two_preds(), lenient=True)])
    (tmp_path / "results_bad.pkl").write_bytes(pickle.dumps(d))
    assert main(["evaluate-results", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "results_bad.pkl: 'pred_scales' row 1 is [nan, 0.7, 0.5]" in err
    assert main(["evaluate-results", str(tmp_path), "--lenient"]) == 0
    assert "1 degenerate predictions scored as misses (--lenient)" in capsys.readouterr().out


@pytest.mark.parametrize("pattern", ["/etc/*.pkl", "../*.pkl", "sub/results_*.pkl", ""])
def test_a_pattern_with_folders_is_refused(tmp_path, pattern):
    with pytest.raises(ValueError, match="file-name pattern"):
        load_results_dir(tmp_path, pattern=pattern)


def test_evaluate_results_with_an_absolute_pattern_is_one_line(tmp_path, capsys):
    from monodiff9d.cli.main import main

    assert main(["evaluate-results", str(tmp_path), "--pattern", "/etc/*.pkl"]) == 2
    err = capsys.readouterr().err
    assert "file-name pattern" in err and err.count("\n") == 1
