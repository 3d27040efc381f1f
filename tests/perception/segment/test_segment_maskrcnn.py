"""Backend ``maskrcnn``: torchvision Mask R-CNN from a local state_dict (NOCS or COCO classes), and the NOCS
Mask R-CNN's own masks on the real REAL275 frame.

The networks are randomly initialised (fixed seed; nothing can be downloaded), saved as torchvision saves them
(``torch.save(model.state_dict())``) and read through the real loader; images are small (96x128, ``min_size``
96) and the RPN keeps few proposals, so each forward pass takes about a second on a CPU.
"""

from __future__ import annotations

import argparse
import shutil

import numpy as np
import pytest
import torch
import torchvision
from torchvision.models.detection import maskrcnn_resnet50_fpn, maskrcnn_resnet50_fpn_v2

from monodiff9d import perception
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.samples import mask_box
from monodiff9d.perception import Instance, Segmenter
from monodiff9d.perception.segment.maskrcnn import (
    COCO_TO_NOCS,
    MaskRCNNSegmenter,
    _check_keys,
    detect_arch,
    postprocess,
    read_weights,
)

SMALL = {"min_size": 96, "max_size": 128, "rpn_proposals": 50, "max_detections": 5, "device": "cpu"}


def random_maskrcnn(num_classes, builder=maskrcnn_resnet50_fpn, seed=0):
    torch.manual_seed(seed)
    model = builder(weights=None, weights_backbone=None, num_classes=num_classes)
    with torch.no_grad():  # confident masks: each covers its box, so boxes and masks can be compared
        model.roi_heads.mask_predictor.mask_fcn_logits.bias.fill_(5.0)
    return model


@pytest.fixture(scope="module")
def weights_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("maskrcnn")


@pytest.fixture(scope="module")
def nocs_file(weights_dir):
    path = weights_dir / "nocs_maskrcnn.pth"
    torch.save(random_maskrcnn(7).state_dict(), path)
    return path


@pytest.fixture(scope="module")
def coco_file(weights_dir):
    model = random_maskrcnn(91)
    with torch.no_grad():  # COCO 'cup' (47) wins every box
        model.roi_heads.box_predictor.cls_score.bias.zero_()
        model.roi_heads.box_predictor.cls_score.bias[47] = 100.0
    path = weights_dir / "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
    torch.save(model.state_dict(), path)
    return path


@pytest.fixture(scope="module")
def seg0(nocs_file):
    return perception.segmenter("maskrcnn", weights=nocs_file, score_threshold=0.0, **SMALL)


@pytest.fixture(scope="module")
def images():
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (96, 128, 3), dtype=np.uint8) for _ in range(2)] + [
        rng.integers(0, 256, (120, 100, 3), dtype=np.uint8)
    ]


@pytest.fixture(scope="module")
def first(seg0, images):
    return seg0(images[0])


def same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.category == y.category and x.score == y.score and x.box == y.box
        np.testing.assert_array_equal(x.mask, y.mask)


def test_nocs_weights_give_instances(seg0, first, images):
    assert isinstance(seg0, MaskRCNNSegmenter) and isinstance(seg0, Segmenter)
    assert seg0.name == "maskrcnn-r50-fpn-nocs" and seg0.arch == "v1"
    md = seg0.metadata
    assert md["classes"] == "nocs" and md["num_classes"] == 7 and md["undetectable"] == []
    assert md["class_map"] == {1: "bottle", 2: "bowl", 3: "camera", 4: "can", 5: "laptop", 6: "mug"}
    assert 0 < len(first) <= 5
    h, w = images[0].shape[:2]
    for inst in first:
        assert isinstance(inst, Instance) and 1 <= inst.category <= 6 and 0.0 <= inst.score <= 1.0
        assert inst.mask.shape == (h, w) and inst.mask.dtype == bool and inst.mask.any()
        y1, x1, y2, x2 = inst.box
        assert 0 <= y1 < y2 <= h and 0 <= x1 < x2 <= w
        # the mask is pasted into its box (torchvision widens it by 2/28): its extent is the box, loosely
        my1, mx1, my2, mx2 = mask_box(inst.mask)
        pad_y, pad_x = 2 + 0.1 * (y2 - y1), 2 + 0.1 * (x2 - x1)
        assert y1 - pad_y <= my1 and my2 <= y2 + pad_y and x1 - pad_x <= mx1 and mx2 <= x2 + pad_x
        assert inst.mask[y1:y2, x1:x2].sum() >= 0.8 * inst.mask.sum()
    assert [i.score for i in first] == sorted((i.score for i in first), reverse=True)


def test_score_threshold_filters(nocs_file, first, images):
    t = float(np.median([i.score for i in first]))
    hi = MaskRCNNSegmenter(nocs_file, score_threshold=t, **SMALL)(images[0])
    kept = [i for i in first if i.score >= t]
    assert 0 < len(kept) < len(first) and all(i.score >= t for i in hi)
    order = lambda insts: sorted(insts, key=lambda i: (-i.score, i.box))  # noqa: E731 (some scores tie)
    same(order(kept), order(hi[: len(kept)]))  # the best stay what they were


def test_batch_equals_one_by_one(seg0, first, images):
    batch = seg0.segment_batch(images)
    alone = [first, seg0(images[1]), seg0(images[2])]
    assert [i.mask.shape for i in batch[2]] == [(120, 100)] * len(batch[2])
    for b, a in zip(batch, alone, strict=True):  # a batch of two differs from one image in rounding only
        assert len(a) == len(b)
        for x in a:
            y = max(b, key=lambda y: (y.category == x.category, (x.mask & y.mask).sum() / (x.mask | y.mask).sum()))
            assert y.category == x.category and abs(y.score - x.score) < 1e-3
            assert (x.mask & y.mask).sum() / (x.mask | y.mask).sum() > 0.98
    same(batch[2], alone[2])  # alone in its size group: the same pass


def test_checkpoint_dicts_load_like_the_bare_state_dict_and_runs_are_deterministic(
    nocs_file, weights_dir, first, images
):
    """torchvision's reference scripts save {"model", "optimizer", "args": Namespace, "epoch"}; the same weights
    loaded again give the same output bit for bit."""
    path = weights_dir / "checkpoint.pth"
    sd = torch.load(nocs_file, weights_only=True)
    torch.save({"model": sd, "args": argparse.Namespace(lr=0.02, epochs=26), "epoch": 25}, path)
    same(MaskRCNNSegmenter(path, score_threshold=0.0, **SMALL)(images[0]), first)
    assert list(read_weights(path)) == list(sd)
    small = weights_dir / "ddp.pt"
    torch.save({"state_dict": {"module.a": torch.zeros(1)}}, small)
    assert list(read_weights(small)) == ["a"]


def test_coco_weights_map_to_nocs(coco_file, images):
    seg = perception.segmenter("maskrcnn", weights=coco_file, **{**SMALL, "rpn_proposals": 10})
    assert seg.name == "maskrcnn-r50-fpn-coco"
    md = seg.metadata
    assert md["classes"] == "coco" and md["num_classes"] == 91 and md["bn_eps"] == 0.0
    assert md["class_map"] == {44: "bottle", 47: "mug", 51: "bowl", 73: "laptop"}
    assert md["undetectable"] == ["camera", "can"] and "camera or can" in md["note"]
    out = seg(images[0])
    assert out and {i.category for i in out} == {6}  # every box is a COCO cup: a NOCS mug
    with pytest.raises(ValueError, match=r"coco-bf2d0c1e\.pth: classes='nocs' needs a model with 7 classes.* 91"):
        MaskRCNNSegmenter(coco_file, classes="nocs")


def test_coco_categories_match_torchvision():
    names = torchvision.models._meta._COCO_CATEGORIES
    assert {names[k]: v for k, v in COCO_TO_NOCS.items()} == {"bottle": 1, "bowl": 2, "cup": 6, "laptop": 5}


def fake_output(boxes, labels, scores, h=40, w=60):
    masks = torch.zeros(len(boxes), 1, h, w)
    for j, (x1, y1, x2, y2) in enumerate(boxes):
        masks[j, 0, int(y1) : int(y2), int(x1) : int(x2)] = 0.9
    return {
        "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "labels": torch.tensor(labels, dtype=torch.int64),
        "scores": torch.tensor(scores, dtype=torch.float32),
        "masks": masks,
    }


def test_postprocess_maps_coco_labels():
    labels = [1, 44, 47, 51, 62, 73, 3, 77]  # person, bottle, cup, bowl, chair, laptop, car, cell phone
    boxes = [(2 * j, 1, 2 * j + 5.5, 9.2) for j in range(len(labels))]
    scores = [0.9 - 0.01 * j for j in range(len(labels))]
    out = postprocess(fake_output(boxes, labels, scores), (40, 60), COCO_TO_NOCS, score_threshold=0.5)
    assert [i.category for i in out] == [1, 6, 2, 5]
    assert [i.score for i in out] == pytest.approx([0.89, 0.88, 0.87, 0.85])
    assert out[0].box == (1, 2, 10, 8)  # (x1, y1, x2, y2) floats -> (y1, x1, y2, x2), rounded outwards
    high = postprocess(fake_output(boxes, labels, scores), (40, 60), COCO_TO_NOCS, score_threshold=0.875)
    assert [i.category for i in high] == [1, 6]
    assert postprocess(fake_output([], [], []), (40, 60), COCO_TO_NOCS) == []


def test_postprocess_nms_removes_overlapping_duplicates():
    # one object found as a bottle (0.9) and as a mug (0.8), IoU ~0.82, and a separate bowl
    boxes = [(10, 10, 30, 30), (11, 11, 31, 31), (40, 5, 55, 20)]
    out = fake_output(boxes, [1, 6, 2], [0.9, 0.8, 0.7])
    nocs = {k: k for k in range(1, 7)}
    assert [i.category for i in postprocess(out, (40, 60), nocs)] == [1, 6, 2]
    assert [i.category for i in postprocess(out, (40, 60), nocs, nms_iou=0.5)] == [1, 2]
    assert [i.category for i in postprocess(out, (40, 60), nocs, nms_iou=0.5, nms_per_class=True)] == [1, 6, 2]
    assert [i.category for i in postprocess(out, (40, 60), nocs, nms_iou=0.9)] == [1, 6, 2]
    assert len(postprocess(out, (40, 60), nocs, max_detections=2)) == 2
    assert postprocess(out, (40, 60), nocs, mask_threshold=0.95) == []  # empty masks are dropped


def test_v2_architecture_from_the_keys(weights_dir):
    with torch.device("meta"):
        v2 = maskrcnn_resnet50_fpn_v2(weights=None, weights_backbone=None, num_classes=7).state_dict()
        v1 = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91).state_dict()
    assert detect_arch(v2) == "v2" and detect_arch(v1) == "v1"
    path = weights_dir / "v2.pth"
    torch.save(random_maskrcnn(7, maskrcnn_resnet50_fpn_v2).state_dict(), path)
    seg = MaskRCNNSegmenter(path, **SMALL)
    assert seg.arch == "v2" and seg.name == "maskrcnn-r50-fpn-v2-nocs"
    assert seg.metadata["arch"] == "maskrcnn_resnet50_fpn_v2"
    with pytest.raises(ValueError, match=r"v2\.pth: arch='v1' was asked for, but the file holds a v2 Mask R-CNN"):
        MaskRCNNSegmenter(path, arch="v1")


def test_bad_files_give_errors_naming_them(nocs_file, weights_dir, seg0):
    with pytest.raises(FileNotFoundError, match=r"absent\.pth: no such checkpoint file"):
        MaskRCNNSegmenter(weights_dir / "absent.pth")
    cut = weights_dir / "truncated.pth"
    with open(nocs_file, "rb") as f:
        cut.write_bytes(f.read(1 << 20))
    with pytest.raises(ValueError, match=r"truncated\.pth: not a checkpoint that loads safely \(RuntimeError"):
        MaskRCNNSegmenter(cut)
    r18 = weights_dir / "resnet18.pth"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), r18)
    with pytest.raises(ValueError, match=r"resnet18\.pth: not a torchvision Mask R-CNN ResNet-50 FPN state_dict"):
        MaskRCNNSegmenter(r18)
    other = weights_dir / "other.pth"
    torch.save({"epoch": 3, "lr": torch.tensor(0.1), "note": "x"}, other)
    with pytest.raises(ValueError, match=r"other\.pth: expected a Mask R-CNN state_dict .* got a dict with keys"):
        MaskRCNNSegmenter(other)
    # keys and shapes are checked against the architecture
    with torch.device("meta"):
        sd = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=7).state_dict()
    ref = dict(sd)
    bad = {k: v for k, v in ref.items() if k != "backbone.fpn.layer_blocks.0.0.weight"} | {
        "extra.weight": ref["rpn.head.cls_logits.bias"]
    }
    bad["roi_heads.mask_predictor.mask_fcn_logits.weight"] = torch.empty(91, 256, 1, 1, device="meta")
    with pytest.raises(
        ValueError,
        match=r"x\.pth: does not match .* 1 missing keys .*layer_blocks.0.0.weight.* 1 "
        r"unexpected keys .*extra\.weight.* 1 shape mismatches .*mask_fcn_logits\.weight: \(91, 256, 1, 1\)",
    ):
        _check_keys(bad, ref, "x.pth")
    with pytest.raises(ValueError, match=r"classes: expected 'nocs', 'coco' or a mapping"):
        MaskRCNNSegmenter(nocs_file, classes="lvis")
    with pytest.raises(ValueError, match=r"backend 'maskrcnn': missing a required argument: 'weights'"):
        perception.segmenter("maskrcnn")
    with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) uint8 RGB image, got float64 shape \(4, 4\)"):
        seg0(np.zeros((4, 4)))


def test_maskrcnn_as_a_mask_source_on_the_real_frame(nocs_file, real275_dir):
    ref = nocs_frames(real275_dir, "Real", "test", discover=True)[0]
    rgb = ref.read_color()
    src = perception.mask_source("maskrcnn", weights=nocs_file, min_score=0.5, **SMALL)
    dets = src(ref, rgb)
    assert src.name == "segmenter:maskrcnn-r50-fpn-nocs"
    assert all(d.mask.shape == (480, 640) and d.score >= 0.5 and 1 <= d.class_id <= 6 for d in dets)


def mask_iou(a, b):
    return float((a & b).sum() / (a | b).sum())


def test_nocs_mask_rcnn_masks_overlap_the_ground_truth(real275_dir, tmp_path):
    """REAL275 test scene_4/0004: the NOCS Mask R-CNN (``nocs-results``) finds 6 of the 7 labelled objects
    (the laptop is missed); matched by category and best IoU, their masks' IoUs with the ground truth are
    camera 0.925, bottle 0.816 and 0.864, mug 0.907, can 0.826 and 0.845."""
    shutil.copytree(real275_dir / "Real", tmp_path / "Real")
    shutil.copytree(real275_dir / "mrcnn_results", tmp_path / "mrcnn_results")
    ref = nocs_frames(tmp_path, "Real", "test", discover=True)[0]
    rgb = ref.read_color()
    gt = perception.mask_source("ground-truth")(ref, rgb)
    pred = perception.mask_source("nocs-results")(ref, rgb)
    assert len(gt) == 7 and len(pred) == 6
    free = list(range(len(gt)))
    found = {}
    for p in sorted(pred, key=lambda p: -p.score):
        same_cat = [g for g in free if gt[g].class_id == p.class_id]
        assert same_cat, f"no ground-truth object of category {p.class_id} left"
        g = max(same_cat, key=lambda g: mask_iou(p.mask, gt[g].mask))
        free.remove(g)
        found[g] = round(mask_iou(p.mask, gt[g].mask), 3)
    assert [gt[g].class_id for g in free] == [5]  # the laptop
    assert min(found.values()) > 0.7
    assert dict(sorted(found.items())) == {0: 0.907, 1: 0.816, 2: 0.864, 3: 0.925, 4: 0.826, 5: 0.845}
