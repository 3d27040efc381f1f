"""Per-object samples on the real REAL275 frame (ground-truth masks and Mask R-CNN results, sensor
depth) and on generated synthetic scenes: points inside the label box, crops aligned with masks."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from monodiff9d.data.check import draw_crop_figure
from monodiff9d.data.loaders import TestDataset, TrainingDataset
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.samples import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ObjectSample,
    SampleConfig,
    UnusableObject,
    crop_object,
    denormalize_rgb,
    normalize_rgb,
    square_crop_window,
)
from monodiff9d.data.sources import GroundTruthMasks, MrcnnMasks
from monodiff9d.geometry.camera import REAL275, backproject, backproject_pixels
from monodiff9d.io import atomic_write_bytes

DOCS = Path(__file__).resolve().parents[2] / "docs"


def official_get_bbox(bbox, H=480, W=640):
    """The published ``get_bbox`` (SPD/DPDN ``data_utils``), as the oracle for the crop window."""
    y1, x1, y2, x2 = bbox
    window_size = (max(y2 - y1, x2 - x1) // 40 + 1) * 40
    window_size = min(window_size, 440)
    center = [(y1 + y2) // 2, (x1 + x2) // 2]
    rmin, rmax = center[0] - int(window_size / 2), center[0] + int(window_size / 2)
    cmin, cmax = center[1] - int(window_size / 2), center[1] + int(window_size / 2)
    if rmin < 0:
        rmax, rmin = rmax - rmin, 0
    if cmin < 0:
        cmax, cmin = cmax - cmin, 0
    if rmax > H:
        rmin, rmax = rmin - (rmax - H), H
    if cmax > W:
        cmin, cmax = cmin - (cmax - W), W
    return rmin, rmax, cmin, cmax


def test_crop_window_is_the_published_one():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        y1, x1 = rng.integers(0, 470), rng.integers(0, 630)
        y2, x2 = rng.integers(y1 + 1, 481), rng.integers(x1 + 1, 641)
        box = (int(y1), int(x1), int(y2), int(x2))
        win = square_crop_window(box, (480, 640))
        assert win == official_get_bbox(box)
        assert win[1] - win[0] == win[3] - win[2] and win[0] >= 0 and win[1] <= 480 and win[2] >= 0 and win[3] <= 640
    # Portrait images (Wild6D) and small images keep the window square and inside.
    assert square_crop_window((600, 400, 640, 480), (640, 480)) == (520, 640, 360, 480)
    assert square_crop_window((0, 0, 300, 300), (240, 320)) == (0, 240, 30, 270)


def fraction_in_box(points, R, t, size, tol):
    q = (points.astype(np.float64) - t) @ R
    return float(np.mean(np.all(np.abs(q) <= size / 2 + tol, axis=1)))


def test_real_frame_ground_truth_samples_lie_in_their_boxes(real_frames):
    fs = TestDataset(real_frames, GroundTruthMasks())[0]
    gt = fs.ground_truth
    assert len(fs.objects) == 7 and fs.skipped == ()
    for o in fs.objects:
        k = o.index
        assert o.points.shape == (1024, 3) and o.points.dtype == np.float32 and o.rgb.shape == (3, 192, 192)
        assert o.category == gt.class_ids[k]
        # Sensor depth under a real mask includes some background at the silhouette: most points,
        # not all, are within 2 cm of the label box; the median point is well inside.
        assert fraction_in_box(o.points, gt.rotations[k], gt.translations[k], gt.sizes[k], 0.02) >= 0.85
        q = np.abs((o.points - gt.translations[k]) @ gt.rotations[k]) / (gt.sizes[k] / 2)
        assert np.all(np.median(q, axis=0) < 1.0)


def test_real_frame_mrcnn_samples_lie_in_the_matching_boxes(real_frames):
    fs = TestDataset(real_frames, MrcnnMasks())[0]
    gt = fs.ground_truth
    assert [d.class_id for d in fs.detections] == [3, 1, 6, 1, 4, 4]  # the laptop was not detected
    assert len(fs.objects) == 6
    for o in fs.objects:
        d = fs.detections[o.index]
        assert d.gt_index == -1 and o.score == pytest.approx(d.score)
        k = next(k for k in range(len(gt)) if gt.class_ids[k] == d.class_id and np.abs(gt.bboxes[k] - d.box).sum() < 20)
        assert fraction_in_box(o.points, gt.rotations[k], gt.translations[k], gt.sizes[k], 0.02) >= 0.85


def test_synthetic_samples_lie_in_their_label_boxes(synth_root):
    frames = nocs_frames(synth_root, "synthetic", "train")
    ds = TrainingDataset(frames, augment=None)
    n = 0
    for i in range(len(frames)):
        for slot in range(4):
            s = ds[(0, i, 0, slot)]
            # Rendered depth, 1 mm quantised: every point within 2 mm of the (canonical) label box.
            assert fraction_in_box(s.points, s.rotation, s.translation, s.size, 0.002) == 1.0
            n += 1
    assert n == 4 * len(frames)


def mask_image(mask, depth):
    """An image that is white exactly on the pixels a sample may use (mask with valid depth)."""
    return np.repeat(((mask & (depth > 0)) * 255).astype(np.uint8)[..., None], 3, axis=2)


@pytest.mark.parametrize("which", ["real", "synthetic"])
def test_crops_and_masks_line_up(which, real_frames, request):
    if which == "real":
        ref = real_frames[0]
    else:
        ref = nocs_frames(request.getfixturevalue("synth_root"), "synthetic", "train")[0]
    rgb, depth, intr = ref.read_color(), ref.read_sensor_depth(), ref.read_intrinsics()
    cfg = SampleConfig(mask_rgb=False)
    for det in GroundTruthMasks()(ref, rgb):
        rng = np.random.default_rng(1)
        crop = crop_object(mask_image(det.mask, depth), depth, det.mask, det.box, intr, rng, cfg)
        rmin, rmax, cmin, _cmax = crop.window
        S = cfg.crop_size
        scale = S / (rmax - rmin)
        # Each point's pixel, mapped into the 192 x 192 crop, falls on the resized mask ...
        u = np.clip(((crop.pixels[:, 1] - cmin + 0.5) * scale - 0.5).round().astype(int), 0, S - 1)
        v = np.clip(((crop.pixels[:, 0] - rmin + 0.5) * scale - 0.5).round().astype(int), 0, S - 1)
        assert np.mean(crop.rgb[v, u, 0] > 0) > 0.99
        # ... the points are the back-projection of those very pixels ...
        assert np.all(det.mask[crop.pixels[:, 0], crop.pixels[:, 1]])
        point_map = np.zeros((*depth.shape, 3))
        point_map[depth > 0] = backproject(depth, intr, depth > 0)
        np.testing.assert_allclose(crop.points, point_map[crop.pixels[:, 0], crop.pixels[:, 1]], atol=1e-6)
        # ... and the masked RGB crop is black exactly off the object (same window, same resize).
        rng = np.random.default_rng(1)
        masked = crop_object(rgb, depth, det.mask, det.box, intr, rng, SampleConfig())
        off = crop.rgb[..., 0] == 0
        assert np.all(masked.rgb[off] == 0)
        np.testing.assert_array_equal(masked.points, crop.points)


def test_crop_figure(real_frames, tmp_path):
    ref = real_frames[0]
    fs = TestDataset(real_frames, MrcnnMasks())[0]
    img = draw_crop_figure(ref.read_color(), list(fs.objects))
    assert img.dtype == np.uint8 and img.shape[0] >= 480 and img.shape[1] > 640 + 3 * 192
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", optimize=True)
    atomic_write_bytes(tmp_path / "crop_example.png", buf.getvalue())
    if os.environ.get("MONODIFF9D_WRITE_DOCS") == "1":  # refresh docs/crop_example.png on request
        atomic_write_bytes(DOCS / "crop_example.png", buf.getvalue())


def test_point_sampling_rules():
    H, W = 60, 80
    rgb = np.full((H, W, 3), 100, np.uint8)
    depth = np.ones((H, W), np.float32)
    mask = np.zeros((H, W), bool)
    mask[10:20, 10:15] = True  # 50 pixels: drawn with replacement
    intr = REAL275.scaled(W / 640)
    intr = type(intr)(intr.fx, intr.fy, intr.cx, intr.cy, W, H)
    cfg = SampleConfig(num_points=64, crop_size=32)
    c = crop_object(rgb, depth, mask, (10, 10, 20, 15), intr, np.random.default_rng(0), cfg)
    assert c.points.shape == (64, 3) and c.num_valid == 50 and len({tuple(p) for p in c.pixels}) <= 50
    mask[10:30, 10:30] = True  # 400 pixels: without replacement
    c = crop_object(rgb, depth, mask, (10, 10, 30, 30), intr, np.random.default_rng(0), cfg)
    assert len({tuple(p) for p in c.pixels}) == 64
    # Same generator state, same draw.
    c2 = crop_object(rgb, depth, mask, (10, 10, 30, 30), intr, np.random.default_rng(0), cfg)
    np.testing.assert_array_equal(c.points, c2.points)
    depth[:] = 0
    with pytest.raises(UnusableObject, match="0 valid depth pixels"):
        crop_object(rgb, depth, mask, (10, 10, 30, 30), intr, np.random.default_rng(0), cfg)
    with pytest.raises(ValueError, match=r"intrinsics are for 640x480"):
        crop_object(rgb, depth, mask, (10, 10, 30, 30), REAL275, np.random.default_rng(0), cfg)


def test_normalisation_and_backprojection():
    rgb = np.random.default_rng(0).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    x = normalize_rgb(rgb)
    assert x.shape == (3, 8, 8)
    np.testing.assert_allclose(x[:, 2, 3], (rgb[2, 3] / 255.0 - IMAGENET_MEAN) / IMAGENET_STD, rtol=1e-5)
    np.testing.assert_array_equal(denormalize_rgb(x), rgb)
    depth = np.random.default_rng(1).uniform(0.3, 2.0, (480, 640))
    r, c = np.nonzero(np.ones((480, 640), bool))
    np.testing.assert_allclose(backproject_pixels(r, c, depth[r, c], REAL275), backproject(depth, REAL275))


def test_sample_config_validation():
    with pytest.raises(ValueError, match=r"SampleConfig.num_points: expected a positive integer"):
        SampleConfig(num_points=0)
    assert ObjectSample(np.zeros((3, 2, 2)), np.zeros((4, 3)), 1).rotation is None


def test_resize_is_bilinear_with_half_pixel_centres():
    import torch
    import torch.nn.functional as F

    from monodiff9d.data.samples import resize_bilinear

    rng = np.random.default_rng(0)
    for side in (40, 120, 193, 440):
        img = rng.integers(0, 256, (side, side, 3), dtype=np.uint8)
        t = torch.from_numpy(img).permute(2, 0, 1)[None].float()
        ref = F.interpolate(t, size=(192, 192), mode="bilinear", align_corners=False)[0].permute(1, 2, 0).numpy()
        out = resize_bilinear(img, 192)
        assert out.dtype == np.uint8 and out.shape == (192, 192, 3)
        assert np.abs(out.astype(float) - ref).max() <= 0.51  # rounding (float32 weights) only
