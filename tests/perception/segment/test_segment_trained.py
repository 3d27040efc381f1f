"""The synthetic-trained segmenter: its instances, checkpoints, targets, mask AP, learning and CLI.

Everything runs on 160 x 120 generated frames with the detector at 128 x 96, on one torch thread
(two threads stall badly when the CPU is shared with other jobs).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from monodiff9d import perception
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.perception import Instance
from monodiff9d.perception.segment.evaluate import evaluate_masks, evaluate_segmenter, ground_truth_instances, mask_iou
from monodiff9d.perception.segment.trained import (
    SEGMENTER_NAME,
    SegmenterNetConfig,
    SyntheticTrainedSegmenter,
    build_segmenter_net,
    save_segmenter_weights,
    xyxy_to_box,
)
from monodiff9d.training.segmenter import (
    SegmenterTrainConfig,
    SegmenterTrainer,
    augment_sample,
    frame_targets,
    instance_targets,
)

REPO = Path(__file__).resolve().parents[3]
TINY_NET = {
    "min_size": 96,
    "max_size": 128,
    "anchor_sizes": ((8, 12), (16, 24), (32, 48), (64, 112)),
    "rpn_batch_size_per_image": 64,
    "box_batch_size_per_image": 64,
}
LEARN_STEPS = 40

GENERATE = """
import json, sys
from monodiff9d.data.synthetic import SynthConfig, generate
from monodiff9d.geometry.camera import Intrinsics
cam = Intrinsics(144.375, 144.375, 79.5, 59.5, 160, 120)  # CAMERA25 / 4
for cfg in json.loads(sys.argv[2]):
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
    generate(sys.argv[1], SynthConfig(intrinsics=cam, **kw))
"""


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    """Generated 160 x 120 scenes; rendered in a child process (Mesa's LLVM and triton, which
    torchvision.ops imports, must not share a process)."""
    pytest.importorskip("monodiff9d.data.synthetic")
    out = tmp_path_factory.mktemp("segsynth")
    configs = [
        {"split": "train", "scenes": 4, "frames_per_scene": 2, "objects": [2, 4], "seed": 3},
        {"split": "val", "scenes": 1, "frames_per_scene": 2, "objects": [2, 4], "seed": 4},
    ]
    proc = subprocess.run(
        [sys.executable, "-c", GENERATE, str(out), json.dumps(configs)], capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        if "OpenGL" in proc.stderr or "EGL" in proc.stderr:
            pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
        raise RuntimeError(f"synthetic generator failed:\n{proc.stderr}")
    return out


@pytest.fixture(scope="module")
def trained(tiny_root, tmp_path_factory):
    """A few dozen steps on the tiny train split, no augmentation: (trainer, step logs)."""
    cfg = SegmenterTrainConfig(
        net=SegmenterNetConfig(**TINY_NET),
        data_root=str(tiny_root),
        out_dir=str(tmp_path_factory.mktemp("segrun")),
        val_dataset=None,
        batch_size=2,
        num_workers=0,
        min_mask_pixels=4,
        flip_probability=0.0,
        color_jitter=0.0,
        lr=0.01,
        warmup_steps=5,
        max_steps=LEARN_STEPS,
        log_every=5,
        ckpt_every=LEARN_STEPS,
        seed=0,
    )
    trainer = SegmenterTrainer(cfg)
    return trainer, trainer.fit()


def _same(a: list[Instance], b: list[Instance]) -> bool:
    return len(a) == len(b) and all(
        x.category == y.category and x.score == y.score and x.box == y.box and np.array_equal(x.mask, y.mask)
        for x, y in zip(a, b, strict=True)
    )


# ---------------------------------------------------------------------------------------------------


def test_training_lowers_the_loss(trained):
    """The bar: over 40 steps of batch 2 at 128 x 96, the mean total loss of the last 5 steps is at most
    half that of the first 5, and so is the RPN objectness loss (the detector learns where objects are,
    not only the easy background class)."""
    trainer, logs = trained
    assert [log.step for log in logs] == list(range(1, LEARN_STEPS + 1))
    first = np.mean([log.loss for log in logs[:5]])
    last = np.mean([log.loss for log in logs[-5:]])
    obj_first = np.mean([log.losses["loss_objectness"] for log in logs[:5]])
    obj_last = np.mean([log.losses["loss_objectness"] for log in logs[-5:]])
    assert last <= 0.5 * first, (first, last)
    assert obj_last <= 0.5 * obj_first, (obj_first, obj_last)
    out = Path(trainer.cfg.out_dir)
    assert (out / "segmenter.pt").is_file() and (out / "checkpoints" / "last.pt").is_file()


def test_instances_are_valid(trained, tiny_root):
    trainer, _ = trained
    seg = SyntheticTrainedSegmenter(Path(trainer.cfg.out_dir) / "segmenter.pt", score_threshold=0.05, device="cpu")
    assert isinstance(seg, perception.Segmenter) and seg.name == SEGMENTER_NAME
    assert seg.metadata["config"]["min_size"] == 96 and seg.metadata["step"] == LEARN_STEPS
    prov = seg.metadata["provenance"]
    assert prov["seed"] == 0 and prov["steps"] == LEARN_STEPS and Path(prov["data_root"]) == tiny_root.resolve()
    n_found = 0
    for ref in nocs_frames(tiny_root, "synthetic", "train")[:3]:
        rgb = ref.read_color()
        H, W = rgb.shape[:2]
        insts = seg(rgb)
        assert len(insts) <= 20
        assert [i.score for i in insts] == sorted((i.score for i in insts), reverse=True)
        for inst in insts:
            assert isinstance(inst, Instance) and 1 <= inst.category <= 6 and 0.05 <= inst.score <= 1
            assert inst.mask.shape == (H, W) and inst.mask.dtype == bool and inst.mask.any()
            y1, x1, y2, x2 = inst.box
            assert 0 <= y1 < y2 <= H and 0 <= x1 < x2 <= W
            ys, xs = np.nonzero(inst.mask)  # torchvision pastes the mask into its box (1 px margin)
            assert ys.min() >= y1 - 2 and ys.max() < y2 + 2 and xs.min() >= x1 - 2 and xs.max() < x2 + 2
        n_found += len(insts)
    assert n_found > 0
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        seg(np.zeros((120, 160), np.uint8))


def test_xyxy_to_box_uses_the_exclusive_convention():
    assert xyxy_to_box((10.2, 5.7, 20.0, 30.1), 480, 640) == (5, 10, 31, 20)
    assert xyxy_to_box((-3.0, -1.0, 700.0, 500.0), 480, 640) == (0, 0, 480, 640)
    assert xyxy_to_box((5.0, 5.0, 5.0, 5.0), 480, 640) == (5, 5, 5, 5)


def test_registry_round_trip_gives_the_same_output(trained, tiny_root):
    trainer, _ = trained
    out = Path(trainer.cfg.out_dir)
    b = perception.backend("masks", "synthetic-trained")
    assert b.image_only and "train-segmenter" in b.weights
    rgb = nocs_frames(tiny_root, "synthetic", "val")[0].read_color()
    direct = SyntheticTrainedSegmenter(out / "segmenter.pt", score_threshold=0.05, device="cpu")
    by_name = perception.segmenter("synthetic-trained", checkpoint=out / "segmenter.pt", score_threshold=0.05)
    from_train = perception.segmenter(
        "synthetic-trained", checkpoint=out / "checkpoints" / "last.pt", score_threshold=0.05, device="cpu"
    )
    ref = direct(rgb)
    assert _same(ref, direct(rgb))  # deterministic
    assert _same(ref, by_name(rgb)) and _same(ref, from_train(rgb))
    fewer = perception.segmenter(
        "synthetic-trained", checkpoint=out / "segmenter.pt", score_threshold=0.05, max_detections=1
    )
    assert _same(fewer(rgb), ref[:1])
    # the trained model feeds the data pipeline as a mask source
    src = perception.mask_source(
        "synthetic-trained", checkpoint=out / "segmenter.pt", score_threshold=0.05, min_score=0.05
    )
    assert len(src(nocs_frames(tiny_root, "synthetic", "val")[0], rgb)) == len(ref)


def test_checkpoint_errors_name_the_file(trained, tmp_path):
    trainer, _ = trained
    good = Path(trainer.cfg.out_dir) / "segmenter.pt"
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match=r"nope\.pt"):
        perception.segmenter("synthetic-trained", checkpoint=missing)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"truncated\.pt: not a checkpoint that loads safely \(RuntimeError"):
        SyntheticTrainedSegmenter(truncated)
    pose = tmp_path / "pose.pt"
    torch.save({"format": "monodiff9d-weights-v1", "model": {}, "config": {}}, pose)
    with pytest.raises(
        ValueError, match=r"pose\.pt: not a synthetic-trained segmenter checkpoint.*'monodiff9d-weights-v1'"
    ):
        SyntheticTrainedSegmenter(pose)
    plain = tmp_path / "state_dict.pt"
    torch.save({"w": torch.zeros(2)}, plain)
    with pytest.raises(ValueError, match=r"state_dict\.pt: not a synthetic-trained segmenter checkpoint"):
        SyntheticTrainedSegmenter(plain)
    other = tmp_path / "other_net.pt"  # a valid file whose weights do not fit the config it records
    net = build_segmenter_net(SegmenterNetConfig(**TINY_NET))
    save_segmenter_weights(other, net, SegmenterNetConfig(**TINY_NET, fpn_channels=32))
    with pytest.raises(ValueError, match=r"other_net\.pt: the weights do not fit"):
        SyntheticTrainedSegmenter(other)
    with pytest.raises(ValueError, match="score_threshold"):
        SyntheticTrainedSegmenter(good, score_threshold=1.5)


def test_targets_match_the_masks_extents(tiny_root):
    ref = nocs_frames(tiny_root, "synthetic", "train")[0]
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


def _inst(cat: int, score: float, y: int, x: int, size: int = 10, shape=(40, 40)) -> Instance:
    mask = np.zeros(shape, bool)
    mask[y : y + size, x : x + size] = True
    return Instance(cat, score, mask)


def test_mask_ap_and_recall_on_known_cases():
    gts = [[_inst(1, 1, 0, 0), _inst(2, 1, 20, 20)], [_inst(1, 1, 5, 25)]]
    perfect = evaluate_masks([[_inst(1, 0.9, 0, 0), _inst(2, 0.8, 20, 20)], [_inst(1, 0.7, 5, 25)]], gts)
    assert perfect.ap50 == 1.0 and perfect.recall50 == 1.0 and perfect.gt == 3 and perfect.predictions == 3
    none = evaluate_masks([[], []], gts)
    assert none.ap50 == 0.0 and none.recall50 == 0.0
    # shifted by 4 px of 10: IoU 6*10 / 140 = 0.43 < 0.5 -> a miss, and a false positive
    shifted = evaluate_masks([[_inst(1, 0.9, 0, 4)]], [[_inst(1, 1, 0, 0)]])
    assert mask_iou(_inst(1, 1, 0, 4).mask[None], _inst(1, 1, 0, 0).mask[None])[0, 0] == pytest.approx(60 / 140)
    assert shifted.ap50 == 0.0 and shifted.recall50 == 0.0
    # shifted by 2 px: IoU 80 / 120 = 0.67 -> a hit
    assert evaluate_masks([[_inst(1, 0.9, 0, 2)]], [[_inst(1, 1, 0, 0)]]).ap50 == 1.0
    # the right mask with the wrong class is a miss
    assert evaluate_masks([[_inst(2, 0.9, 0, 0)]], [[_inst(1, 1, 0, 0)]]).recall50 == 0.0
    # a higher-scored false positive before the hit: precision 1/2 at full recall
    fp_first = evaluate_masks([[_inst(1, 0.9, 25, 25), _inst(1, 0.8, 0, 0)]], [[_inst(1, 1, 0, 0)]])
    assert fp_first.ap50 == pytest.approx(0.5) and fp_first.recall50 == 1.0
    # a duplicate detection of a matched object is a false positive; recall counts scores >= threshold
    dup = evaluate_masks(
        [[_inst(1, 0.9, 0, 0), _inst(1, 0.8, 0, 0)]], [[_inst(1, 1, 0, 0)]], recall_score_threshold=0.95
    )
    assert dup.ap50 == 1.0 and dup.recall50 == 0.0 and dup.per_class["bottle"]["predictions"] == 2
    # classes are averaged: one class perfect, one missed
    two = evaluate_masks([[_inst(1, 0.9, 0, 0)]], [[_inst(1, 1, 0, 0), _inst(2, 1, 20, 20)]])
    assert two.ap50 == 0.5 and two.recall50 == 0.5 and np.isnan(evaluate_masks([[]], [[]]).ap50)


def test_ground_truth_segmenter_scores_perfectly(tiny_root):
    frames = nocs_frames(tiny_root, "synthetic", "val")
    truth = iter([ground_truth_instances(ref) for ref in frames])
    result = evaluate_segmenter(lambda rgb: next(truth), frames)
    assert result.ap50 == 1.0 and result.recall50 == 1.0 and result.gt > 0


def test_cli_trains_two_steps_and_resumes_exactly(tiny_root, tmp_path):
    from monodiff9d.cli.main import main

    common = [
        "train-segmenter",
        "--config",
        str(REPO / "configs" / "segmenter.yaml"),
        "--set",
        f"data_root={tiny_root}",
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
    assert rows_a == [{**r, "seconds": ra["seconds"]} for r, ra in zip(rows_b, rows_a, strict=True)]
    val = list(csv.DictReader((a / "val_log.csv").open()))
    assert [r["step"] for r in val] == ["2", "3"]
    assert main([*common, "--set", f"out_dir={a}", "--set", "bogus=1"]) == 2
