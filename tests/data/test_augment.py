"""Symmetric canonicalisation and the training augmentations (official and consistent modes)."""

from __future__ import annotations

import numpy as np
import pytest

from monodiff9d.data.augment import (
    MASK_NOISE_FIELDS,
    AugmentConfig,
    AugmentStreams,
    augment_pose,
    augment_training_sample,
    color_jitter,
    euler_rotation,
    jitter_points,
    mask_error_stats,
    noisy_mask,
)
from monodiff9d.data.categories import canonicalized_about_y
from monodiff9d.data.loaders import TrainingDataset
from monodiff9d.data.samples import canonicalize_y_rotation, mask_box, object_labels
from monodiff9d.geometry.rotations import geodesic_angle, random_rotations, rotation_about_y, y_axis_angle
from monodiff9d.geometry.symmetry import CATEGORY_SYMMETRY, Symmetry


def streams(seed: int) -> AugmentStreams:
    return AugmentStreams.from_seed(np.random.SeedSequence(seed))


def test_canonicalised_classes_come_from_the_shared_symmetry_table():
    names = ["bottle", "bowl", "camera", "can", "laptop", "mug"]
    assert (
        [canonicalized_about_y(i + 1) for i in range(6)]
        == [CATEGORY_SYMMETRY[n] is Symmetry.Y_CONTINUOUS for n in names]
        == [True, True, False, True, False, False]
    )


def test_canonical_label_is_unique_and_keeps_the_box(real_frames):
    gt = real_frames[0].read_ground_truth()
    rng = np.random.default_rng(0)
    Rs = np.concatenate([gt.rotations, random_rotations(50, rng)])
    for R in Rs:
        Rc, S = canonicalize_y_rotation(R)
        # The box is unchanged: same y (symmetry) axis, only a rotation about it; t and s untouched.
        np.testing.assert_allclose(Rc[:, 1], R[:, 1], atol=1e-12)
        np.testing.assert_allclose(S, rotation_about_y(np.arctan2(S[0, 2], S[0, 0])), atol=1e-12)
        assert y_axis_angle(Rc, R) < 1e-6
        np.testing.assert_allclose(Rc @ Rc.T, R @ R.T, atol=1e-12)  # S is a rotation: nothing else changes
        # Unique: every member of the symmetry orbit maps to the same label; idempotent.
        for phi in rng.uniform(-np.pi, np.pi, 5):
            np.testing.assert_allclose(canonicalize_y_rotation(R @ rotation_about_y(phi))[0], Rc, atol=1e-9)
        np.testing.assert_allclose(canonicalize_y_rotation(Rc)[0], Rc, atol=1e-12)


def test_training_labels_are_canonical_for_symmetric_classes_only(real_frames):
    gt = real_frames[0].read_ground_truth()
    for k in range(len(gt)):
        R, t, size, _handle = object_labels(gt, k)
        np.testing.assert_allclose(t, gt.translations[k]) and np.testing.assert_allclose(size, gt.sizes[k])
        if canonicalized_about_y(int(gt.class_ids[k])):  # bottles, cans here
            np.testing.assert_allclose(R, canonicalize_y_rotation(gt.rotations[k])[0])
        else:
            np.testing.assert_allclose(R, gt.rotations[k])
    # The degenerate orbit (y axis along the camera's -y) keeps its label.
    R = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_array_equal(canonicalize_y_rotation(R)[0], R)


def object_frame(points, R, t):
    return (points.astype(np.float64) - t) @ R


@pytest.mark.parametrize("class_id", [1, 3, 4, 6])
@pytest.mark.parametrize("mode", ["official", "consistent"])
def test_pose_augmentation_moves_labels_and_points_together(class_id, mode):
    rng = np.random.default_rng(class_id)
    cfg = AugmentConfig(mode=mode, box_scale_p=1.0, rigid_p=1.0)
    for trial in range(20):
        R = random_rotations(1, rng)[0]
        t = np.array([0.1, -0.05, 1.2]) + rng.normal(0, 0.1, 3)
        size = rng.uniform(0.05, 0.3, 3)
        q0 = rng.uniform(-0.5, 0.5, (256, 3)) * size  # points inside the box, object frame
        pts = (q0 @ R.T + t).astype(np.float32)
        p2, R2, t2, s2, rec = augment_pose(pts, R, t, size, class_id, streams(trial), cfg)
        assert not np.allclose(rec.rotation, np.eye(3)) and not np.allclose(rec.box_scale, 1)
        np.testing.assert_allclose(s2, size * rec.box_scale)
        # R'^T (p' - t') = S^T diag(e) R^T (p - t): the labels and points moved together.
        expect = (q0 * rec.box_scale) @ rec.canonicalization
        np.testing.assert_allclose(object_frame(p2, R2, t2), expect, atol=2e-6)
        if canonicalized_about_y(class_id):
            assert rec.box_scale[0] == rec.box_scale[2]  # a solid of revolution stays one
        if mode == "consistent":
            # The motion pivots on the object centre, and the symmetric label stays canonical.
            np.testing.assert_allclose(t2, t + rec.shift)
            np.testing.assert_allclose(R2, rec.rotation @ R @ rec.canonicalization, atol=1e-12)
            if canonicalized_about_y(class_id):
                np.testing.assert_allclose(canonicalize_y_rotation(R2)[0], R2, atol=1e-9)
        else:
            # The published formula: box scaling in the (canonical) object frame, then a rotation
            # about the camera centre after the shift.
            Rc = R @ rec.canonicalization
            scaled = ((pts - t) @ Rc * rec.box_scale) @ Rc.T + t
            np.testing.assert_allclose(t2, rec.rotation @ (t + rec.shift))
            np.testing.assert_allclose(p2, (scaled + rec.shift) @ rec.rotation.T, atol=1e-5)


def test_official_mode_loses_the_canonical_label():
    # Documented difference: after the official rotation a bottle's label is not canonical any more.
    R = canonicalize_y_rotation(euler_rotation(100, 20, 5))[0]
    p = np.zeros((4, 3), np.float32) + np.float32([0, 0, 1])
    cfg = AugmentConfig(box_scale=False, rigid_p=1.0)
    _, R_off, *_ = augment_pose(p, R, np.array([0, 0, 1.0]), np.ones(3) * 0.1, 1, streams(3), cfg)
    _, R_con, *_ = augment_pose(
        p,
        R,
        np.array([0, 0, 1.0]),
        np.ones(3) * 0.1,
        1,
        streams(3),
        AugmentConfig(mode="consistent", box_scale=False, rigid_p=1.0),
    )
    assert geodesic_angle(canonicalize_y_rotation(R_off)[0], R_off) > 1e-3
    assert geodesic_angle(canonicalize_y_rotation(R_con)[0], R_con) < 1e-6


def test_rigid_parameters_follow_the_recipe():
    cfg = AugmentConfig(box_scale=False, rigid_p=1.0)
    for s in range(200):
        _, _, _, _, rec = augment_pose(
            np.zeros((1, 3), np.float32), np.eye(3), np.zeros(3), np.ones(3), 3, streams(s), cfg
        )
        assert np.all(np.abs(rec.shift) <= 0.05)
        # Rz Ry Rx with each angle within 15 degrees: total angle at most ~26 degrees.
        assert geodesic_angle(rec.rotation, np.eye(3)) <= np.radians(15) * np.sqrt(3) + 1e-9
    fired = sum(
        not np.allclose(
            augment_pose(
                np.zeros((1, 3), np.float32), np.eye(3), np.zeros(3), np.ones(3), 3, streams(s), AugmentConfig()
            )[4].box_scale,
            1,
        )
        for s in range(400)
    )
    assert 0.22 < fired / 400 < 0.38  # probability 0.3


def test_point_jitter_is_clipped():
    p = np.zeros((5000, 3), np.float32)
    j = jitter_points(p, np.random.default_rng(0), 0.001, 0.005)
    assert np.abs(j).max() <= 0.005 + 1e-9 and 0.0008 < j.std() < 0.0012
    j = jitter_points(p, np.random.default_rng(0), 0.01, 0.005)
    assert np.abs(j).max() == pytest.approx(0.005)


def test_color_jitter_is_seeded_and_switchable():
    rgb = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    a = color_jitter(rgb, np.random.default_rng(1))
    b = color_jitter(rgb, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == rgb.shape and not np.array_equal(a, rgb)
    cfg = AugmentConfig.disabled()
    out = augment_training_sample(
        rgb, np.zeros((8, 3), np.float32), np.eye(3), np.zeros(3), np.ones(3), 3, streams(0), cfg
    )
    np.testing.assert_array_equal(out[0], rgb)
    np.testing.assert_array_equal(out[1], np.zeros((8, 3)))


def test_switching_one_augmentation_changes_no_other():
    rgb = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    pts = np.random.default_rng(1).normal(0, 0.05, (64, 3)).astype(np.float32) + np.float32([0, 0, 1])
    R, t, s = euler_rotation(10, 20, 30), np.array([0, 0, 1.0]), np.array([0.1, 0.2, 0.1])
    base = AugmentConfig(mode="consistent", box_scale_p=1.0, rigid_p=1.0)
    full = augment_training_sample(rgb, pts, R, t, s, 3, streams(7), base)
    no_colour = augment_training_sample(
        rgb,
        pts,
        R,
        t,
        s,
        3,
        streams(7),
        AugmentConfig(mode="consistent", box_scale_p=1.0, rigid_p=1.0, color_jitter=False),
    )
    for a, b in zip(full[1:5], no_colour[1:5], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(no_colour[0], rgb)


def test_augment_config_validation():
    with pytest.raises(ValueError, match=r"mode: expected one of \('official', 'consistent'\)"):
        AugmentConfig(mode="fancy")
    with pytest.raises(ValueError, match=r"box_scale_p: expected a probability"):
        AugmentConfig(box_scale_p=1.5)
    with pytest.raises(ValueError, match=r"box_scale_range: expected 0 < min <= max"):
        AugmentConfig(box_scale_range=(1.2, 0.8))


@pytest.mark.parametrize("mode", ["official", "consistent"])
def test_augmented_synthetic_samples_stay_in_their_boxes(synth_root, mode):
    from monodiff9d.data.nocs import nocs_frames

    frames = nocs_frames(synth_root, "synthetic", "train")
    ds = TrainingDataset(frames, augment=AugmentConfig(mode=mode, box_scale_p=1.0, rigid_p=1.0), seed=3)
    for i in range(len(frames)):
        s = ds[(0, i, 0, 0)]
        q = object_frame(s.points, s.rotation.astype(np.float64), s.translation.astype(np.float64))
        # Scaled, moved, jittered by at most 5 mm per coordinate (and 1.2 x that in official mode,
        # where the jitter comes before the box scaling): inside the augmented label box.
        assert np.all(np.abs(q) <= s.size / 2 + 0.002 + 0.005 * 1.2 * np.sqrt(3))
        if mode == "consistent" and canonicalized_about_y(s.category):
            np.testing.assert_allclose(canonicalize_y_rotation(s.rotation)[0], s.rotation, atol=1e-5)


# ----------------------------------------------------------------------------------------------
# Ground truth with mask noise.
# ----------------------------------------------------------------------------------------------


def only(**kw) -> AugmentConfig:
    """The mask noise with only what ``kw`` switches on: a zero boundary offset, no jitter, thin parts, holes or
    bleeding otherwise."""
    base = dict(mask_noise=True, mask_jitter=0.0, mask_thin_p=0.0, mask_hole_p=0.0, mask_bleed_p=0.0)
    return AugmentConfig(**{**base, "mask_offset_range": (0.0, 0.0), **kw})


def mug_mask(shape=(128, 160)) -> np.ndarray:
    """A disc of radius 30 with a 3 px wide, 16 px long 'handle' on its right."""
    rows, cols = np.indices(shape)
    m = (rows - 64) ** 2 + (cols - 70) ** 2 <= 30**2
    m[63:66, 99:116] = True
    return m


def test_mask_noise_is_seeded_and_off_by_default():
    assert not AugmentConfig().mask_noise and not AugmentConfig.disabled().mask_noise
    m = mug_mask()
    cfg = AugmentConfig(mask_noise=True, mask_thin_p=1.0, mask_hole_p=1.0, mask_bleed_p=1.0)
    a = noisy_mask(m, np.random.default_rng(3), cfg)
    b = noisy_mask(m, np.random.default_rng(3), cfg)
    c = noisy_mask(m, np.random.default_rng(4), cfg)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.box == b.box and a.applied and a.operations == ("boundary", "thin", "holes", "bleed")
    assert not np.array_equal(a.mask, c.mask)
    assert a.box == mask_box(a.mask) != mask_box(m)
    # Not firing (p = 0) or a zero offset without the other operations: the ground truth itself.
    for cfg in (AugmentConfig(mask_noise=True, mask_noise_p=0.0), only()):
        out = noisy_mask(m, np.random.default_rng(0), cfg)
        np.testing.assert_array_equal(out.mask, m)
        assert out.box == mask_box(m) and out.iou == 1.0


def test_boundary_offset_erodes_and_dilates_by_its_radius():
    from scipy import ndimage

    m = mug_mask()
    a = np.sqrt(m.sum())
    inside, outside = ndimage.distance_transform_edt(m), ndimage.distance_transform_edt(~m)
    for o in (-0.05, -0.02, 0.02, 0.05):
        out = noisy_mask(m, np.random.default_rng(0), only(mask_offset_range=(o, o))).mask
        r = abs(o) * a
        if o < 0:  # erosion: exactly the pixels farther than r (+ half a pixel) from the background
            np.testing.assert_array_equal(out, inside - 0.5 > r)
        else:
            np.testing.assert_array_equal(out, m | (outside - 0.5 < r))
    # The low-frequency jitter moves the contour both ways, by a few percent of the size.
    j = noisy_mask(m, np.random.default_rng(1), only(mask_jitter=0.05)).mask
    assert (j & ~m).any() and (m & ~j).any()
    moved = np.concatenate([outside[j & ~m], inside[m & ~j]])
    assert moved.max() <= 4 * 0.05 * a + 1


def test_thin_parts_holes_and_bleeding():
    m = mug_mask()
    a = np.sqrt(m.sum())
    thin = noisy_mask(m, np.random.default_rng(0), only(mask_thin_p=1.0, mask_thin_radius=(0.06, 0.06))).mask
    assert not thin[63:66, 103:116].any() and thin[64, 60:90].all()  # the handle goes, the body stays
    assert (thin <= m).all()

    holes = noisy_mask(m, np.random.default_rng(0), only(mask_hole_p=1.0, mask_hole_fraction=(0.1, 0.1))).mask
    assert (holes <= m).all() and (m & ~holes).sum() / m.sum() == pytest.approx(0.1, abs=0.005)

    # Bleeding aims at the nearest other instance and grows into it by at most its distance.
    from scipy import ndimage

    rows, cols = np.indices(m.shape)
    other = ((rows - 64) ** 2 + (cols - 70) ** 2 > 33**2) & (rows > 90)  # an object just below the mug
    cfg = only(mask_bleed_p=1.0, mask_bleed_range=(0.1, 0.1), mask_bleed_angle_deg=(60.0, 60.0))
    for seed in range(5):
        out = noisy_mask(m, np.random.default_rng(seed), cfg, others=other).mask
        grown = out & ~m
        assert (m <= out).all() and grown.any() and (grown & other).any()
        assert ndimage.distance_transform_edt(~m)[grown].max() <= 0.1 * a + 1e-9
        assert rows[grown].mean() > 64  # towards the other object
    # Without other instances the sector's direction is random (seeded).
    dirs = {noisy_mask(m, np.random.default_rng(s), cfg).mask.tobytes() for s in range(4)}
    assert len(dirs) == 4


def test_each_mask_operation_has_its_own_stream():
    m = mug_mask()
    base = AugmentConfig(mask_noise=True, mask_thin_p=0.0, mask_hole_p=0.0, mask_bleed_p=0.0)
    plain = noisy_mask(m, np.random.default_rng(5), base).mask
    # Switching an operation on changes nothing the others did: holes and thin parts only remove, bleeding
    # only adds, to the same boundary.
    for field, relation in (("mask_hole_p", "sub"), ("mask_thin_p", "sub"), ("mask_bleed_p", "super")):
        out = noisy_mask(m, np.random.default_rng(5), AugmentConfig(**{**base.__dict__, field: 1.0})).mask
        assert not np.array_equal(out, plain)
        assert (out <= plain).all() if relation == "sub" else (plain <= out).all()


def test_a_poor_or_empty_noisy_mask_falls_back_to_the_ground_truth():
    m = mug_mask()
    for cfg, why in ((only(mask_offset_range=(-0.2, -0.2)), "IoU"), (only(mask_offset_range=(-0.9, -0.9)), "empty")):
        out = noisy_mask(m, np.random.default_rng(0), cfg)
        assert not out.applied and out.operations[0].startswith(f"fallback: {why}")
        np.testing.assert_array_equal(out.mask, m)
    ok = noisy_mask(m, np.random.default_rng(0), only(mask_offset_range=(-0.2, -0.2), mask_min_iou=0.1))
    assert ok.applied and 0.1 <= ok.iou < 0.5


def test_mask_noise_config_validation():
    for kw, message in (
        ({"mask_noise_p": 1.5}, r"mask_noise_p: expected a probability"),
        ({"mask_bleed_p": -0.1}, r"mask_bleed_p: expected a probability"),
        ({"mask_offset_range": (0.05, -0.05)}, r"mask_offset_range: expected -1.0 <= min <= max <= 1.0"),
        ({"mask_thin_radius": (0.1,)}, r"mask_thin_radius: expected 0.0 <= min <= max <= 1.0"),
        ({"mask_jitter": -1.0}, r"mask_jitter: expected a non-negative value"),
        ({"mask_hole_scale": 0.0}, r"mask_hole_scale: expected a positive value"),
        ({"mask_min_iou": 1.0}, r"mask_min_iou: expected a value in \[0, 1\)"),
    ):
        with pytest.raises(ValueError, match=message):
            AugmentConfig(**kw)
    assert set(MASK_NOISE_FIELDS) == {f for f in AugmentConfig.__dataclass_fields__ if f.startswith("mask_")} - {
        "mask_noise"
    }


def test_the_mask_stream_leaves_the_other_streams_as_they_were():
    """AugmentStreams.mask is the fifth child: colour, jitter, box and rigid draw what they drew before it."""
    new = AugmentStreams.from_seed(np.random.SeedSequence(9, spawn_key=(1, 2)))
    old = [np.random.default_rng(s) for s in np.random.SeedSequence(9, spawn_key=(1, 2)).spawn(4)]
    for g, h in zip((new.color, new.jitter, new.box, new.rigid), old, strict=True):
        np.testing.assert_array_equal(g.random(8), h.random(8))
    assert new.mask is not None


def _window_stats(pred, gt):
    y1, x1, y2, x2 = mask_box(gt)
    H, W = gt.shape
    w = (slice(max(0, y1 - 80), min(H, y2 + 80)), slice(max(0, x1 - 80), min(W, x2 + 80)))
    return mask_error_stats(pred[w], gt[w])


def test_default_mask_noise_resembles_the_nocs_mask_rcnn_on_the_real_frame(real_frames, real275_dir):
    """The numbers in AugmentConfig's docstring: the NOCS Mask R-CNN masks of Real/test/scene_4/0004 against the
    ground truth, and the default noise's on the same ground-truth masks."""
    from monodiff9d.data.nocs import read_mrcnn
    from monodiff9d.data.sources import match_masks

    ref = real_frames[0]
    gt, imap = ref.read_ground_truth(), ref.read_instance_map()
    gt_masks = np.stack([imap == i for i in gt.instance_ids])
    det = read_mrcnn(real275_dir / "mrcnn_results" / "real_test" / "results_test_scene_4_0004.pkl")
    found = match_masks(gt_masks, det.masks)
    assert list(found) == [2, 1, 3, 0, 4, 5, -1]  # the laptop is missed
    real = [_window_stats(det.masks[j], g) for g, j in zip(gt_masks, found, strict=True) if j >= 0]
    iou = np.array([s["iou"] for s in real])
    dist = np.array([s["boundary_distance"] for s in real])
    rel = dist / np.array([s["size"] for s in real])
    assert iou.min() == pytest.approx(0.816, abs=1e-3) and iou.max() == pytest.approx(0.925, abs=1e-3)
    assert iou.mean() == pytest.approx(0.864, abs=1e-3)
    assert dist.min() >= 0.97 and dist.max() <= 2.22 and rel.min() >= 0.019 and rel.max() <= 0.048
    assert max(s["over"] for s in real) <= 0.031 and min(s["under"] for s in real) >= 0.05
    assert max(s["under"] for s in real) <= 0.185
    assert min(s["boundary_f"] for s in real) >= 0.54 and max(s["boundary_f"] for s in real) <= 0.96

    cfg = AugmentConfig(mask_noise=True)
    draws = []
    for k, g in enumerate(gt_masks):
        others = gt_masks[np.arange(len(gt_masks)) != k].any(axis=0)
        for d in range(25):
            out = noisy_mask(g, np.random.default_rng([k, d]), cfg, others)
            draws.append(_window_stats(out.mask, g))
    n_iou = np.array([s["iou"] for s in draws])
    q10, q50, q90 = np.quantile(n_iou, [0.1, 0.5, 0.9])
    assert n_iou.min() >= cfg.mask_min_iou and n_iou.max() < 1.0  # in the configured range, never the GT itself
    assert 0.83 <= q50 <= 0.88 and 0.90 <= q90 <= 0.95 and 0.70 <= q10 <= 0.82  # real: 0.82 / 0.855 / 0.92
    n_rel = np.median([s["boundary_distance"] / s["size"] for s in draws])
    assert rel.min() <= n_rel <= rel.max()
    assert np.median([s["over"] for s in draws]) <= 0.03
    assert min(s["under"] for s in real) <= np.median([s["under"] for s in draws]) <= max(s["under"] for s in real)
