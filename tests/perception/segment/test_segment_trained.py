"""The synthetic-trained segmenter: its instances, checkpoints and mask AP (training: tests/training/test_segmenter.py).

Everything runs on 160 x 120 generated frames with the detector at 128 x 96, on one torch thread
(two threads stall badly when the CPU is shared with other jobs).
"""

from __future__ import annotations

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
from segmenter_fixtures import LEARN_STEPS, TINY_NET

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


def _same(a: list[Instance], b: list[Instance]) -> bool:
    return len(a) == len(b) and all(
        x.category == y.category and x.score == y.score and x.box == y.box and np.array_equal(x.mask, y.mask)
        for x, y in zip(a, b, strict=True)
    )


# ---------------------------------------------------------------------------------------------------


def test_instances_are_valid(seg_trained, seg_root):
    trainer, _ = seg_trained
    seg = SyntheticTrainedSegmenter(Path(trainer.cfg.out_dir) / "segmenter.pt", score_threshold=0.05, device="cpu")
    assert isinstance(seg, perception.Segmenter) and seg.name == SEGMENTER_NAME
    assert seg.metadata["config"]["min_size"] == 96 and seg.metadata["step"] == LEARN_STEPS
    prov = seg.metadata["provenance"]
    assert prov["seed"] == 0 and prov["steps"] == LEARN_STEPS and Path(prov["data_root"]) == seg_root.resolve()
    n_found = 0
    for ref in nocs_frames(seg_root, "synthetic", "train")[:3]:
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


def test_registry_round_trip_gives_the_same_output(seg_trained, seg_root):
    trainer, _ = seg_trained
    out = Path(trainer.cfg.out_dir)
    b = perception.backend("masks", "synthetic-trained")
    assert b.image_only and "train-segmenter" in b.weights
    rgb = nocs_frames(seg_root, "synthetic", "val")[0].read_color()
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
    assert len(src(nocs_frames(seg_root, "synthetic", "val")[0], rgb)) == len(ref)


def test_checkpoint_errors_name_the_file(seg_trained, tmp_path):
    trainer, _ = seg_trained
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


def test_ground_truth_segmenter_scores_perfectly(seg_root):
    frames = nocs_frames(seg_root, "synthetic", "val")
    truth = iter([ground_truth_instances(ref) for ref in frames])
    result = evaluate_segmenter(lambda rgb: next(truth), frames)
    assert result.ap50 == 1.0 and result.recall50 == 1.0 and result.gt > 0
