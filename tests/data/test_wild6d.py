"""The Wild6D test-set reader on a tiny fixture in the release's layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from monodiff9d.data import wild6d as wild6d_mod
from monodiff9d.data.loaders import TestDataset, collate_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.data.wild6d import parse_list_line, read_metadata_K, wild6d_frames
from monodiff9d.io import save_pickle


def test_frames_paths_and_camera(wild6d):
    frames = wild6d_frames(wild6d["root"], "bottle")
    assert [f.key for f in frames] == [f"Wild6D/bottle/0007/2/{i}" for i in range(4)]
    f = frames[0]
    base = wild6d["root"] / "Wild6D/test_set/bottle/0007/2"
    # 'rgbd' in the list stands for the 'images' folder; side files are '<i>-depth.png', '<i>-mask.png'.
    assert f.color_path == base / "images/0.jpg" and f.files()["depth"] == base / "images/0-depth.png"
    assert f.files()["mask"] == base / "images/0-mask.png"
    assert f.side_file("dinov2_depth.npy") == base / "images/0_dinov2_depth.npy"
    intr = f.read_intrinsics()
    K = wild6d["K"]  # the metadata stores it column-major: read back transposed
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    assert (intr.width, intr.height) == (480, 640)  # the image's own grid, not the metadata's w/h


def test_mask_is_the_red_channel_at_255(wild6d):
    f = wild6d_frames(wild6d["root"], "bottle")[0]
    imap = f.read_instance_map()
    np.testing.assert_array_equal(imap == 1, wild6d["truth"][0]["mask"])  # green/blue bands ignored
    assert set(np.unique(imap).tolist()) == {1, 255}


def test_ground_truth_and_samples_lie_in_the_box(wild6d):
    frames = wild6d_frames(wild6d["root"], "bottle")
    ds = TestDataset(frames, GroundTruthMasks())
    for i in (0, 1):
        fs = ds[i]
        gt, truth = fs.ground_truth, wild6d["truth"][i]
        assert len(gt) == 1 and gt.class_ids.tolist() == [1]  # the list's category, NOCS id
        np.testing.assert_allclose(gt.sizes[0], truth["size"], rtol=1e-12)
        np.testing.assert_allclose(gt.rotations[0], truth["R"])
        (o,) = fs.objects
        q = (o.points - truth["t"]) @ truth["R"]
        assert np.all(np.abs(q) <= truth["size"] / 2 + 0.002)  # exact ray-cast depth, mm-quantised
        assert o.category == 1 and o.points.shape == (1024, 3)


def test_unusable_frames_are_reported_and_skipped(wild6d):
    frames = wild6d_frames(wild6d["root"], "bottle")
    ds = TestDataset(frames, GroundTruthMasks())
    empty, beyond = ds[2], ds[3]
    assert empty.objects == () and empty.skipped[0][0] == 0 and empty.skipped[-1] == (-1, "no usable object")
    assert beyond.objects == () and beyond.ground_truth is None
    assert "no annotation for frame 3 (3 annotated)" in beyond.skipped[0][1]
    fb = collate_frames([ds[i] for i in range(4)])
    assert fb.objects.frame.tolist() == [0, 1] and [len(f.skipped) for f in fb.frames] == [0, 0, 2, 1]


def test_list_lines():
    assert parse_list_line("a/b/test_set/mug/0001/3/rgbd/12.jpg", "mug") == ("0001", "3", 12)
    assert parse_list_line("mug/0001/3/images/0.jpg\n", "mug") == ("0001", "3", 0)
    with pytest.raises(ValueError, match=r"expected '.../mug/<video>/<seq>/rgbd/<i>.jpg'"):
        parse_list_line("mug/0001/3/depth/0.png", "mug")
    with pytest.raises(ValueError, match=r"expected a mug image path"):
        parse_list_line("bowl/0001/3/rgbd/0.jpg", "mug")


def test_bad_wild6d_inputs(wild6d, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"test_list_mug\.txt: no such file"):
        wild6d_frames(wild6d["root"], "mug")
    with pytest.raises(KeyError, match="unknown category 'cup'"):
        wild6d_frames(wild6d["root"], "cup")
    (tmp_path / "Wild6D/test_set").mkdir(parents=True)
    (tmp_path / "Wild6D/test_set/test_list_bowl.txt").write_text("bowl/1/1/rgbd/0.jpg\nbowl/1/1/rgbd/x.jpg\n")
    with pytest.raises(ValueError, match=r"test_list_bowl\.txt:2: expected an integer frame index"):
        wild6d_frames(tmp_path, "bowl")
    (tmp_path / "metadata").write_text(json.dumps({"K": [1, 2, 3]}))
    with pytest.raises(ValueError, match=r"metadata: 'K': expected 9 numbers"):
        read_metadata_K(tmp_path / "metadata")
    (tmp_path / "metadata").write_text(json.dumps({"K": [*np.eye(3).reshape(-1).tolist()[:8], 0.0]}))
    with pytest.raises(ValueError, match=r"metadata: 'K' is not a camera matrix"):
        read_metadata_K(tmp_path / "metadata")
    (tmp_path / "metadata").write_text("{nope")
    with pytest.raises(ValueError, match=r"metadata: not valid JSON"):
        read_metadata_K(tmp_path / "metadata")
    (tmp_path / "Wild6D/test_set/test_list_bowl.txt").write_text("bowl/1/1/rgbd/0.jpg\n")
    frames = wild6d_frames(tmp_path, "bowl")
    with pytest.raises(FileNotFoundError, match=r"pkl_annotations/bowl/bowl-1-1\.pkl: no such file"):
        frames[0].read_ground_truth()
    save_pickle(tmp_path / "Wild6D/test_set/pkl_annotations/bowl/bowl-1-1.pkl", {"frames": []})
    with pytest.raises(ValueError, match=r"bowl-1-1\.pkl: expected a dict with an 'annotations' list"):
        frames[0].read_ground_truth()
    with pytest.raises(FileNotFoundError, match=r"images/0\.jpg: no such file"):
        TestDataset(frames, GroundTruthMasks(), ground_truth=False)[0]


def test_mask_png_is_decoded_once_per_frame(wild6d, monkeypatch):
    # Ground truth (its box) and the ground-truth masks both need the mask: one decode serves both.
    calls = []
    real = wild6d_mod.read_mask
    monkeypatch.setattr(wild6d_mod, "read_mask", lambda p: calls.append(p) or real(p))
    wild6d_mod._instance_map_cached.cache_clear()
    fs = TestDataset(wild6d_frames(wild6d["root"], "bottle"), GroundTruthMasks())[0]
    assert len(fs.objects) == 1 and len(calls) == 1
