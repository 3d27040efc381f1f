"""Training the synthetic-trained segmenter through the harness: the detection targets and their augmentation, a
learning check, and the ``train-segmenter`` CLI with an exact resume (on 160 x 120 generated frames, the detector at
128 x 96, one torch thread)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import torch

from monodiff9d.data.nocs import nocs_frames
from monodiff9d.training.segmenter import augment_sample, frame_targets, instance_targets
from segmenter_fixtures import LEARN_STEPS

REPO = Path(__file__).resolve().parents[2]


def test_training_lowers_the_loss(seg_trained):
    """The bar: over 40 steps of batch 2 at 128 x 96, the mean total loss of the last 5 steps is at most
    half that of the first 5, and so is the RPN objectness loss (the detector learns where objects are,
    not only the easy background class)."""
    trainer, logs = seg_trained
    assert [log.step for log in logs] == list(range(1, LEARN_STEPS + 1))
    first = np.mean([log.loss for log in logs[:5]])
    last = np.mean([log.loss for log in logs[-5:]])
    obj_first = np.mean([log.parts["loss_objectness"] for log in logs[:5]])
    obj_last = np.mean([log.parts["loss_objectness"] for log in logs[-5:]])
    assert last <= 0.5 * first, (first, last)
    assert obj_last <= 0.5 * obj_first, (obj_first, obj_last)
    out = Path(trainer.cfg.out_dir)
    assert (out / "segmenter.pt").is_file() and (out / "checkpoints" / "last.pt").is_file()


def test_targets_match_the_masks_extents(seg_root):
    ref = nocs_frames(seg_root, "synthetic", "train")[0]
    rgb, t = frame_targets(ref)
    gt = ref.read_ground_truth()
    imap = ref.read_instance_map()
    assert rgb.shape == (120, 160, 3) and t["masks"].shape[1:] == (120, 160) and t["masks"].dtype == np.uint8
    visible = [k for k in range(len(gt)) if (imap == gt.instance_ids[k]).any()]
    assert len(t["labels"]) == len(visible) > 0
    np.testing.assert_array_equal(t["labels"], gt.class_ids[visible])
    for box, mask, k in zip(t["boxes"], t["masks"], visible, strict=True):
        np.testing.assert_array_equal(mask.astype(bool), imap == gt.instance_ids[k])
        ys, xs = np.nonzero(mask)
        np.testing.assert_array_equal(box, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
        y1, x1, y2, x2 = gt.bboxes[k]  # the label's (y1, x1, y2, x2) exclusive box, reordered
        np.testing.assert_array_equal(box, [x1, y1, x2, y2])
    # flipped with the image, boxes still span the masks
    rgb_f, tf = augment_sample(rgb, t, np.random.default_rng(0), flip_probability=1.0, color_jitter=0.3)
    np.testing.assert_array_equal(tf["masks"], t["masks"][:, :, ::-1])
    for box, mask in zip(tf["boxes"], tf["masks"], strict=True):
        ys, xs = np.nonzero(mask)
        np.testing.assert_array_equal(box, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
    assert rgb_f.dtype == np.uint8 and rgb_f.shape == rgb.shape and not np.array_equal(rgb_f, rgb[:, ::-1])
    # empty, tiny and unknown-class instances are skipped
    m = np.full((10, 12), 255, np.uint8)
    m[2:6, 3:9] = 1
    m[8, 0] = 2
    out = instance_targets(m, [3, 4, 1, 0], [1, 2, 7, 1], min_pixels=4)
    np.testing.assert_array_equal(out["labels"], [3])
    np.testing.assert_array_equal(out["boxes"], [[3, 2, 9, 6]])
    assert instance_targets(m, [], [])["masks"].shape == (0, 10, 12)


def test_cli_trains_two_steps_and_resumes_exactly(seg_root, tmp_path):
    from monodiff9d.cli.main import main

    common = [
        "train-segmenter",
        "--config",
        str(REPO / "configs" / "segmenter.yaml"),
        "--set",
        f"data_root={seg_root}",
        "--set",
        "net.min_size=96",
        "--set",
        "net.max_size=128",
        "--set",
        "net.anchor_sizes=[[8, 12], [16, 24], [32, 48], [64, 112]]",
        "--set",
        "train_min_sizes=[80, 96]",
        "--set",
        "val_frames=1",
        "--set",
        "log_every=1",
        "--set",
        "min_mask_pixels=4",
        "--no-progress",
    ]
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*common, "--set", f"out_dir={a}", "--set", "max_steps=2"]) == 0
    ck = torch.load(a / "checkpoints" / "last.pt", weights_only=True)
    assert ck["step"] == 2 and ck["config"]["net"]["min_size"] == 96 and ck["config"]["threads"] == 1
    assert ck["provenance"]["steps"] == 2 and ck["provenance"]["frames"] == 8
    assert main([*common, "--set", f"out_dir={a}", "--set", "max_steps=3", "--resume"]) == 0
    assert main([*common, "--set", f"out_dir={b}", "--set", "max_steps=3"]) == 0
    rows_a = list(csv.DictReader((a / "train_log.csv").open()))
    rows_b = list(csv.DictReader((b / "train_log.csv").open()))
    assert [r["step"] for r in rows_a] == ["1", "2", "3"]
    rate = "samples_per_s"  # the only column that differs: wall time
    assert rows_a == [{**r, rate: ra[rate]} for r, ra in zip(rows_b, rows_a, strict=True)]
    # the resumed run's weights are the uninterrupted run's, bitwise
    wa = torch.load(a / "checkpoints" / "last.pt", weights_only=True)["model"]
    wb = torch.load(b / "checkpoints" / "last.pt", weights_only=True)["model"]
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    val = list(csv.DictReader((a / "val_log.csv").open()))
    assert [r["step"] for r in val] == ["2", "3"]
    assert main([*common, "--set", f"out_dir={a}", "--set", "bogus=1"]) == 2
