"""NOCS-layout readers: labels, split lists, detection / ground-truth result files, model points."""

from __future__ import annotations

import numpy as np
import pytest

from monodiff9d.data.frames import DATA_ENV, resolve_root
from monodiff9d.data.nocs import (
    NocsFrameRef,
    NocsRoot,
    discover_frames,
    model_extents,
    mrcnn_dir,
    nocs_frames,
    read_detections,
    read_label,
    read_model_points,
    read_mrcnn,
    read_nocs_gts,
    read_segmentation,
    read_split_list,
    results_path,
)
from monodiff9d.geometry.camera import REAL275
from monodiff9d.io import load_pickle, save_pickle

LABEL = "Real/test/scene_4/0004_label.pkl"


def test_real_label(real275_dir):
    gt = read_label(real275_dir / LABEL)
    raw = load_pickle(real275_dir / LABEL)
    assert gt.class_ids.tolist() == [6, 1, 1, 3, 4, 4, 5] and gt.instance_ids.tolist() == list(range(1, 8))
    np.testing.assert_allclose(gt.sizes, raw["scales"][:, None] * raw["size"], rtol=1e-6)
    np.testing.assert_allclose(gt.poses, raw["poses"], atol=1e-5)  # sRT = [[s R, t], [0, 1]]
    assert gt.model_names[0] == "mug_anastasia_norm" and gt.handle_visible.all()
    np.testing.assert_array_equal(gt.bboxes[0], [192, 325, 242, 382])


def test_label_without_sizes_uses_model_extents(real275_dir, tmp_path):
    raw = dict(load_pickle(real275_dir / LABEL))
    del raw["size"]
    save_pickle(tmp_path / "l.pkl", raw)
    with pytest.raises(ValueError, match=r"l\.pkl: the label has no 'size' or 'sizes' key"):
        read_label(tmp_path / "l.pkl")
    models = read_model_points(real275_dir / "obj_models/real_test.pkl")
    gt = read_label(tmp_path / "l.pkl", model_extents(models))
    # SPD computed the test labels' 'size' so, 2 * max |p|, from its own draw of model points.
    np.testing.assert_allclose(gt.extents, load_pickle(real275_dir / LABEL)["size"], atol=5e-3)
    raw["model_list"] = ["nope", *raw["model_list"][1:]]
    save_pickle(tmp_path / "l.pkl", raw)
    with pytest.raises(ValueError, match=r"model 'nope' of model_list"):
        read_label(tmp_path / "l.pkl", model_extents(models))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("rotations"), r"missing label keys \['rotations'\]"),
        (lambda d: d.__setitem__("class_ids", np.array([6, 1, 1, 3, 4, 4, 9])), r"class_ids: expected values in"),
        (lambda d: d.__setitem__("scales", d["scales"][:3]), r"scales: 3 entries for 7 class_ids"),
        (lambda d: d.__setitem__("rotations", d["rotations"] * 2), r"rotations: not rotation matrices"),
        (lambda d: d.__setitem__("translations", d["translations"] * np.nan), r"translations: non-finite"),
        (lambda d: d.__setitem__("bboxes", d["bboxes"][:, :3]), r"bboxes: expected shape \(K, 4\)"),
    ],
)
def test_bad_labels_are_named(real275_dir, tmp_path, change, message):
    raw = dict(load_pickle(real275_dir / LABEL))
    change(raw)
    save_pickle(tmp_path / "bad_label.pkl", raw)
    with pytest.raises(ValueError, match=r"bad_label\.pkl: " + message):
        read_label(tmp_path / "bad_label.pkl")


def test_label_not_a_dict(tmp_path):
    save_pickle(tmp_path / "x.pkl", [1, 2])
    with pytest.raises(ValueError, match=r"x\.pkl: expected a dict of labels"):
        read_label(tmp_path / "x.pkl")


def test_split_lists(tmp_path):
    (tmp_path / "Real").mkdir()
    (tmp_path / "Real/train_list.txt").write_text("train/scene_1/0000\n\ntrain/scene_1/0001\n")
    frames = nocs_frames(tmp_path, "Real", "train")
    assert [f.key for f in frames] == ["Real/train/scene_1/0000", "Real/train/scene_1/0001"]
    assert frames[1].color_path == tmp_path / "Real/train/scene_1/0001_color.png" and frames[0].intrinsics == REAL275
    (tmp_path / "Real/train_list.txt").write_text("train/scene_1\n")
    with pytest.raises(ValueError, match=r"train_list\.txt:1: expected '<split>/<scene>/<frame>'"):
        read_split_list(tmp_path / "Real/train_list.txt")
    with pytest.raises(FileNotFoundError, match=r"Real/test_list\.txt: no such file \(expected a split list"):
        nocs_frames(tmp_path, "Real", "test")
    with pytest.raises(FileNotFoundError, match=r"no split list, and no Real/test/\*/\*_color\.png frames"):
        nocs_frames(tmp_path, "Real", "test", discover=True)
    with pytest.raises(ValueError, match=r"dataset: expected 'CAMERA', 'Real' or 'synthetic'"):
        nocs_frames(tmp_path, "real", "test")


def test_root_from_argument_or_environment(tmp_path, monkeypatch, real275_dir):
    monkeypatch.delenv(DATA_ENV, raising=False)
    with pytest.raises(ValueError, match=r"set the MONODIFF9D_DATA environment variable"):
        resolve_root(None)
    monkeypatch.setenv(DATA_ENV, str(real275_dir))
    assert resolve_root(None) == real275_dir
    assert [f.key for f in nocs_frames(None, "Real", "test", discover=True)] == ["Real/test/scene_4/0004"]
    with pytest.raises(NotADirectoryError, match=r"nowhere: dataset root is not a folder"):
        resolve_root(tmp_path / "nowhere")


def test_a_resolved_root_is_handed_down_as_it_is(tmp_path, monkeypatch, real275_dir):
    monkeypatch.setenv(DATA_ENV, str(real275_dir))
    data = NocsRoot.resolve(None)
    assert data.path == real275_dir and NocsRoot.resolve(data) is data
    assert data.splits() == [("Real", "test")] and data.folder("Real") == "Real"
    monkeypatch.setenv(DATA_ENV, str(tmp_path / "gone"))  # not looked up again: the resolved root is used
    assert nocs_frames(data, "Real", "test", discover=True) == data.frames("Real", "test", discover=True)
    assert [f.key for f in data.frames("Real", "test", discover=True)] == ["Real/test/scene_4/0004"]
    with pytest.raises(NotADirectoryError, match=r"gone: dataset root is not a folder"):
        NocsRoot.resolve(None)


def test_discovery_and_paths(real275_dir):
    assert discover_frames(real275_dir, "Real", "test") == ["test/scene_4/0004"]
    ref = nocs_frames(real275_dir, "Real", "test", discover=True)[0]
    assert isinstance(ref, NocsFrameRef) and ref.scene == "scene_4" and ref.frame == "0004"
    assert ref.side_file("dinov2_large_depth.npy") == real275_dir / "Real/test/scene_4/0004_dinov2_large_depth.npy"
    assert results_path(mrcnn_dir(real275_dir, "Real", "test"), ref) == (
        real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl"
    )
    camera = NocsFrameRef(real275_dir, "CAMERA/val/00012/0003", "CAMERA", "val", REAL275)
    assert results_path(mrcnn_dir(real275_dir, "CAMERA", "val"), camera).name == "results_val_00012_0003.pkl"
    # No camera_full_depths here: the CAMERA sample falls back to the objects-only _depth.png.
    assert camera.depth_path.name == "0003_depth.png"


def test_mrcnn_results(real275_dir):
    det = read_mrcnn(real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl")
    assert len(det) == 6 and det.masks.shape == (6, 480, 640) and det.masks.dtype == bool
    assert det.class_ids.tolist() == [3, 1, 6, 1, 4, 4]
    np.testing.assert_array_equal(det.boxes[0], [195, 432, 258, 519])


MRCNN = "mrcnn_results/real_test/results_test_scene_4_0004.pkl"


@pytest.mark.parametrize(
    ("key", "row", "value", "message"),
    [
        ("class_ids", 1, 9, r"'class_ids' row 1 holds 9; expected a NOCS class id 1\.\.6"),
        ("class_ids", 4, 0, r"'class_ids' row 4 holds 0; expected a NOCS class id 1\.\.6"),
        ("class_ids", 2, 1.5, r"'class_ids' row 2 holds 1\.5; expected a NOCS class id"),
        ("scores", 1, np.nan, r"'scores' row 1 holds nan; expected a finite detection score"),
        ("scores", 5, np.inf, r"'scores' row 5 holds inf"),
        ("rois", 3, np.nan, r"'rois' row 3 holds \[nan, .*\]; expected whole-number pixels"),
    ],
)
def test_detection_rows_are_checked(real275_dir, tmp_path, key, row, value, message):
    d = load_pickle(real275_dir / MRCNN)
    d[key] = d[key].astype(np.float64) if isinstance(value, float) else d[key].copy()
    d[key][row] = value
    path = tmp_path / "results_x.pkl"
    save_pickle(path, d)
    for reader in (read_mrcnn, read_detections):
        with pytest.raises(ValueError, match=r"results_x\.pkl: " + message):
            reader(path)


def test_read_detections_tells_the_layouts_apart(real275_dir, tmp_path):
    det = read_detections(real275_dir / MRCNN)
    assert det.class_ids.tolist() == [3, 1, 6, 1, 4, 4] and det.masks.shape == (6, 480, 640)
    save_pickle(
        tmp_path / "seg.pkl",
        {
            "pred_class_ids": det.class_ids,
            "pred_bboxes": det.boxes,
            "pred_scores": np.array([0.9, 0.8, 0.7, 0.6, 0.5, np.nan]),
            "pred_masks": np.moveaxis(det.masks, 0, 2),
        },
    )
    # its own error, not the Mask R-CNN layout's "missing keys"
    with pytest.raises(ValueError, match=r"seg\.pkl: 'pred_scores' row 5 holds nan"):
        read_detections(tmp_path / "seg.pkl")
    save_pickle(tmp_path / "strings.pkl", {**load_pickle(real275_dir / MRCNN), "scores": ["high"] * 6})
    with pytest.raises(ValueError, match=r"strings\.pkl: 'scores' is not numeric"):
        read_detections(tmp_path / "strings.pkl")


def test_a_mask_pickle_bomb_is_refused_before_any_copy(real275_dir, tmp_path):
    d = load_pickle(real275_dir / MRCNN)
    d["masks"] = [[d["masks"][..., 0]] * 1000] * 1000  # 307 GB once np.asarray copies every reference
    save_pickle(tmp_path / "bomb.pkl", d)
    with pytest.raises(ValueError, match=r"bomb\.pkl: refusing a pickle whose shared references expand"):
        read_mrcnn(tmp_path / "bomb.pkl")


def test_segmentation_and_gts_results(real275_dir, tmp_path):
    det = read_mrcnn(real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl")
    gt = read_label(real275_dir / LABEL)
    save_pickle(
        tmp_path / "results_test_scene_4_0004.pkl",
        {
            "image_path": "data/real/test/scene_4/0004",
            "gt_class_ids": gt.class_ids,
            "gt_bboxes": gt.bboxes,
            "gt_RTs": gt.poses,
            "gt_scales": gt.extents,
            "gt_handle_visibility": gt.handle_visible.astype(int),
            "pred_class_ids": det.class_ids,
            "pred_bboxes": det.boxes,
            "pred_scores": det.scores,
            "pred_masks": np.moveaxis(det.masks, 0, 2),
        },
    )
    seg = read_segmentation(tmp_path / "results_test_scene_4_0004.pkl")
    np.testing.assert_array_equal(seg.masks, det.masks)
    g = read_nocs_gts(tmp_path / "results_test_scene_4_0004.pkl")
    assert g.class_ids.tolist() == gt.class_ids.tolist() and g.image_path.endswith("scene_4/0004")
    np.testing.assert_allclose(g.RTs, gt.poses)
    save_pickle(
        tmp_path / "bad.pkl",
        {
            "pred_class_ids": [1],
            "pred_bboxes": [[0, 0, 1, 1]],
            "pred_scores": [1.0],
            "pred_masks": np.zeros((4, 4, 2), bool),
        },
    )
    with pytest.raises(ValueError, match=r"bad\.pkl: pred_masks: expected \(H, W, 1\) masks"):
        read_segmentation(tmp_path / "bad.pkl")
    save_pickle(tmp_path / "bad2.pkl", {"rois": [], "scores": []})
    with pytest.raises(ValueError, match=r"bad2\.pkl: missing keys \['class_ids', 'masks'\]"):
        read_mrcnn(tmp_path / "bad2.pkl")
    with pytest.raises(ValueError, match=r"bad2\.pkl: missing keys \['gt_class_ids'"):
        read_nocs_gts(tmp_path / "bad2.pkl")


def test_model_points(real275_dir, tmp_path):
    models = read_model_points(real275_dir / "obj_models/real_test.pkl")
    assert len(models) == 18 and all(v.shape == (1024, 3) for v in models.values())
    ext = model_extents(models)
    assert all(0.5 < np.linalg.norm(e) < 1.05 for e in ext.values())  # NOCS-normalised boxes
    save_pickle(tmp_path / "m.pkl", {"a": np.zeros((3, 2))})
    with pytest.raises(ValueError, match=r"m\.pkl: model 'a': expected finite \(P, 3\) points"):
        read_model_points(tmp_path / "m.pkl")


def test_synthetic_frames_read_their_camera(synth_root, tmp_path):
    import json

    from monodiff9d.data.nocs import split_model_extents
    from monodiff9d.geometry.camera import CAMERA25

    frames = nocs_frames(synth_root, "synthetic", "val")
    assert len(frames) == 2 and frames[0].intrinsics == CAMERA25 and frames[0].key.startswith("CAMERA/val/00000/")
    ext = split_model_extents(synth_root, "synthetic", "val")
    gt = frames[0].read_ground_truth()
    np.testing.assert_allclose(gt.extents, [ext[m] for m in gt.model_names], atol=0.02)
    # A camera recorded in dataset.json is used; a broken record is named.
    (tmp_path / "CAMERA").mkdir()
    (tmp_path / "CAMERA/train_list.txt").write_text("train/00000/0000\n")
    intr = {"fx": 500.0, "fy": 501.0, "cx": 300.0, "cy": 200.0, "width": 600, "height": 400}
    (tmp_path / "dataset.json").write_text(json.dumps({"splits": {"train": {"params": {"intrinsics": intr}}}}))
    assert nocs_frames(tmp_path, "synthetic", "train")[0].intrinsics.fx == 500.0
    (tmp_path / "dataset.json").write_text(json.dumps({"splits": {}}))
    with pytest.raises(ValueError, match=r"dataset\.json: no intrinsics recorded for split 'train'"):
        nocs_frames(tmp_path, "synthetic", "train")


def test_registry():
    from monodiff9d.data.categories import DATASET_INTRINSICS, category, category_by_synset

    assert category_by_synset("02876657").name == "bottle" and category("mug").synset == "03797390"
    assert DATASET_INTRINSICS["Real"] == REAL275
    with pytest.raises(KeyError, match="unknown synset '123'"):
        category_by_synset("123")


def test_lower_case_dataset_folders(real275_dir, tmp_path):
    import shutil

    shutil.copytree(real275_dir / "Real", tmp_path / "real")  # the DPDN README's names
    (tmp_path / "real/test_list.txt").write_text("test/scene_4/0004\n")
    (ref,) = nocs_frames(tmp_path, "Real", "test")
    assert ref.key == "real/test/scene_4/0004" and ref.read_ground_truth().class_ids.tolist() == [6, 1, 1, 3, 4, 4, 5]


def test_split_model_extents_missing_file(synth_root, tmp_path):
    from monodiff9d.data.nocs import split_model_extents

    assert split_model_extents(synth_root, "synthetic", "val", missing_ok=True) is not None
    assert split_model_extents(tmp_path, "Real", "train", missing_ok=True) is None  # no obj_models here
    assert split_model_extents(tmp_path, "Real", "nope", missing_ok=True) is None  # no file defined
    with pytest.raises(FileNotFoundError):
        split_model_extents(tmp_path, "Real", "train")
    with pytest.raises(ValueError, match="no model-points file is defined"):
        split_model_extents(tmp_path, "Real", "nope")
