"""Training / test datasets, the mixed sampler, the collates, and seeding across workers."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np
import pytest
import torch

from monodiff9d.data.augment import AugmentConfig
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.loaders import (
    FrameSamples,
    MixedBatchSampler,
    MixedDataset,
    SampleKey,
    TestDataset,
    TrainingDataset,
    collate_frames,
    collate_objects,
    make_test_loader,
    make_train_loader,
)
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.samples import SampleConfig
from monodiff9d.data.sources import GroundTruthMasks, MrcnnMasks


@pytest.fixture(scope="module")
def mixed(synth_root, real_frames):
    syn = TrainingDataset(nocs_frames(synth_root, "synthetic", "train"), seed=5)
    real = TrainingDataset(real_frames, seed=5)
    return syn, real


def test_training_batch_matches_the_contract(mixed):
    syn, real = mixed
    batch = collate_objects([syn[SampleKey(0, i % len(syn), 0, i)] for i in range(3)] + [real[SampleKey(1, 0, 0, 0)]])
    assert isinstance(batch, ObjectBatch) and batch.has_labels and len(batch) == 4
    assert batch.rgb.shape == (4, 3, 192, 192) and batch.rgb.dtype == torch.float32
    assert batch.points.shape == (4, 1024, 3) and batch.category.dtype == torch.int64
    assert batch.rotation.shape == (4, 3, 3) and batch.translation.shape == (4, 3) and batch.size.shape == (4, 3)
    assert batch.handle_visible.dtype == torch.bool and batch.frame is None
    assert set(batch.category.tolist()) <= set(range(1, 7))
    # ImageNet-normalised: the black (masked) background is at -mean / std.
    assert batch.rgb.min() < -1.5 and batch.rgb.max() < 3.0


def test_same_key_same_sample_different_key_different_sample(mixed):
    syn, _ = mixed
    a, b = syn[SampleKey(0, 1, 2, 7)], syn[SampleKey(0, 1, 2, 7)]
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    c = syn[SampleKey(0, 1, 3, 7)]  # next epoch: fresh draws
    assert not np.array_equal(a.points, c.points)
    assert syn[3].frame_key == syn[SampleKey(0, 3, 0, 3)].frame_key


def test_mixed_sampler_composition():
    sampler = MixedBatchSampler([10, 3], (4, 2), batches_per_epoch=5, seed=1)
    batches = list(sampler)
    assert len(batches) == len(sampler) == 5
    for b in batches:
        assert [k.source for k in b] == [0] * 4 + [1] * 2
    # Each source's frames are visited in permutations: source 1 (3 frames) cycles evenly.
    counts = Counter(k.frame for b in batches for k in b if k.source == 1)
    assert sorted(counts.values()) == [3, 3, 4] or sorted(counts.values()) == [3, 3, 4][::1]
    assert sorted(Counter(k.frame for b in batches for k in b if k.source == 0).values()) == [2] * 10
    # Slots are unique per source and epoch (they seed the samples); epochs differ; same seed, same batches.
    slots = [(k.source, k.slot) for b in batches for k in b]
    assert len(set(slots)) == len(slots)
    assert list(MixedBatchSampler([10, 3], (4, 2), 5, seed=1)) == batches
    sampler.set_epoch(1)
    assert list(sampler) != batches and all(k.epoch == 1 for b in sampler for k in b)
    assert MixedBatchSampler([100, 30], (24, 24)).batches_per_epoch == 5
    with pytest.raises(ValueError, match=r"2 sources but 1 batch sizes"):
        MixedBatchSampler([1, 2], (24,))


def test_batches_do_not_depend_on_the_number_of_workers(mixed):
    syn, real = mixed
    got = []
    for workers in (0, 2):
        loader = make_train_loader(
            [syn, real], (3, 2), batches_per_epoch=2, seed=4, num_workers=workers, persistent_workers=False
        )
        loader.batch_sampler.set_epoch(1)
        got.append(list(loader))
    for b0, b2 in zip(*got, strict=True):
        assert len(b0) == 5
        torch.testing.assert_close(b0.points, b2.points, rtol=0, atol=0)
        torch.testing.assert_close(b0.rgb, b2.rgb, rtol=0, atol=0)
        torch.testing.assert_close(b0.rotation, b2.rotation, rtol=0, atol=0)


def test_mixed_dataset_dispatches_by_source(mixed):
    syn, real = mixed
    m = MixedDataset([syn, real])
    assert len(m) == len(syn) + len(real)
    assert m[SampleKey(1, 0, 0, 0)].frame_key == "Real/test/scene_4/0004"
    assert m[SampleKey(0, 0, 0, 0)].frame_key.startswith("CAMERA/train/")


def test_test_time_collate_batches_all_objects_of_a_frame(real_frames):
    ds = TestDataset(real_frames, MrcnnMasks())
    fb = collate_frames([ds[0], ds[0]])
    assert fb.objects.rgb.shape == (12, 3, 192, 192) and not fb.objects.has_labels
    assert fb.objects.frame.tolist() == [0] * 6 + [1] * 6
    assert fb.object_index == (0, 1, 2, 3, 4, 5) * 2
    assert fb.frames[0].objects == () and len(fb.frames[0].detections) == 6 and fb.frames[0].ground_truth is not None
    loader = make_test_loader(ds)
    (only,) = list(loader)
    assert len(only.objects) == 6 and only.frames[0].key == "Real/test/scene_4/0004"


def test_unusable_objects_and_frames_are_reported_not_replaced(real_frames, tmp_path):
    # A depth map with holes over two objects: those detections are skipped with a reason.
    ref = real_frames[0]
    gt = ref.read_ground_truth()
    depth = ref.read_sensor_depth()
    imap = ref.read_instance_map()
    depth[(imap == gt.instance_ids[0]) | (imap == gt.instance_ids[3])] = 0
    np.save(tmp_path / "holes.npy", depth)

    class Holes:
        name = "holes"

        def __call__(self, ref, rgb, intrinsics):
            return np.load(tmp_path / "holes.npy")

    fs = TestDataset(real_frames, GroundTruthMasks(), Holes())[0]
    assert [o.index for o in fs.objects] == [1, 2, 4, 5, 6]
    assert [j for j, _ in fs.skipped] == [0, 3] and "0 valid depth pixels" in fs.skipped[0][1]
    np.save(tmp_path / "holes.npy", np.zeros_like(depth))
    fs = TestDataset(real_frames, GroundTruthMasks(), Holes())[0]
    assert fs.objects == () and fs.skipped[-1] == (-1, "no usable object") and not fs.usable
    # The empty frame still collates (no objects), keeping its ground truth for the evaluation.
    fb = collate_frames([fs])
    assert len(fb.objects) == 0 and fb.objects.rgb.shape == (0, 3, 192, 192) and fb.frames[0].ground_truth is not None
    # Test-time draws are seeded by (seed, frame, detection): reproducible.
    a = TestDataset(real_frames, MrcnnMasks(), seed=3)[0]
    b = TestDataset(real_frames, MrcnnMasks(), seed=3)[0]
    np.testing.assert_array_equal(a.objects[2].points, b.objects[2].points)


def test_every_depth_source_goes_through_the_depth_check(real_frames):
    # A Python-API source that returns the sensor's integer millimetres, or centimetres as floats: the loaders
    # refuse them naming the source and the frame, for test and training samples alike.
    class Millimetres:
        name = "mm"

        def __call__(self, ref, rgb, intrinsics):
            return np.round(ref.read_sensor_depth() * 1000).astype(np.int64)

    class Centimetres(Millimetres):
        name = "cm"

        def __call__(self, ref, rgb, intrinsics):
            return ref.read_sensor_depth() * 100

    key = "Real/test/scene_4/0004"
    with pytest.raises(ValueError, match=rf"depth mm on {key}: integer depth \(int64\).*look like millimetres"):
        TestDataset(real_frames, GroundTruthMasks(), Millimetres())[0]
    with pytest.raises(ValueError, match=rf"depth cm on {key}: depths up to 186\.8 m .*centimetres \(by 100\)"):
        TrainingDataset(real_frames, Centimetres(), max_fallbacks=0)[0]


def test_min_points_rule(real_frames):
    fs = TestDataset(real_frames, GroundTruthMasks(), sample=SampleConfig(min_points=3000))[0]
    # Only the laptop (16k valid pixels) and the camera (3264) have 3000 valid depth pixels in view.
    assert [o.category for o in fs.objects] == [3, 5]


def test_training_falls_back_deterministically_and_then_fails(real_frames, synth_root, tmp_path):
    frames = nocs_frames(synth_root, "synthetic", "train")

    class NoDepthOn:
        name = "partial"

        def __init__(self, bad):
            self.bad = bad

        def __call__(self, ref, rgb, intrinsics):
            d = ref.read_sensor_depth()
            return np.zeros_like(d) if ref.key in self.bad else d

    ds = TrainingDataset(frames, NoDepthOn({frames[0].key}), augment=None)
    s = ds[SampleKey(0, 0, 0, 0)]
    assert s.frame_key == frames[1].key  # moved on to the next frame, not a random one
    assert ds[SampleKey(0, 0, 0, 0)].frame_key == frames[1].key
    ds = TrainingDataset(frames, NoDepthOn({f.key for f in frames}), augment=None, max_fallbacks=2)
    with pytest.raises(ValueError, match=r"no usable object .* in frames \['CAMERA/train/00000/0000'"):
        ds[0]
    with pytest.raises(ValueError, match="no frames given"):
        TrainingDataset([])


def test_consistent_mode_dataset(mixed):
    syn, _ = mixed
    ds = TrainingDataset(syn.frames, augment=AugmentConfig(mode="consistent"), seed=5)
    s = ds[SampleKey(0, 0, 0, 0)]
    assert s.rotation.shape == (3, 3) and s.points.dtype == np.float32


def test_frame_samples_defaults():
    fs = FrameSamples("k", None)
    assert not fs.usable and replace(fs, key="j").key == "j"


def test_object_batch_pin_memory_hook_keeps_every_field(monkeypatch):
    import torch

    from monodiff9d.data.batch import ObjectBatch

    # Pinning itself needs a CUDA runtime: record the calls instead, and check every tensor field is
    # pinned and the rest passes through.
    pinned = []
    monkeypatch.setattr(torch.Tensor, "pin_memory", lambda self: pinned.append(self.shape) or self.clone())
    b = ObjectBatch(torch.zeros(2, 3, 8, 8), torch.ones(2, 16, 3), torch.tensor([1, 2]), frame=torch.tensor([0, 0]))
    p = b.pin_memory()
    assert sorted(map(tuple, pinned)) == [(2,), (2,), (2, 3, 8, 8), (2, 16, 3)]
    assert p.rotation is None and p.size is None
    assert torch.equal(p.points, b.points) and p.points is not b.points and torch.equal(p.frame, b.frame)


def test_frame_cache_gives_identical_samples_and_decodes_each_frame_once(synth_root):
    frames = nocs_frames(synth_root, "synthetic", "train")
    plain = TrainingDataset(frames, seed=3)
    cached = TrainingDataset(frames, seed=3, cache_bytes=2**30)
    keys = [SampleKey(0, i % len(frames), e, i) for e in range(2) for i in range(2 * len(frames))]
    for k in keys:
        a, b = plain[k], cached[k]
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_array_equal(a.size, b.size)
    assert cached.cache.misses == len(frames) and cached.cache.hits == len(keys) - len(frames)
    assert plain.cache.max_bytes == 0 and len(plain.cache) == 0
    # Cached arrays cannot be changed by a caller.
    _, rgb, _, imap, depth = cached.cache.get(frames[0].key, lambda: None)[:5]
    assert not (rgb.flags.writeable or imap.flags.writeable or depth.flags.writeable)


def test_frame_cache_evicts_least_recently_used_past_its_budget():
    from monodiff9d.data.loaders import FrameCache

    cache = FrameCache(max_bytes=250)
    loads = []

    def load(key):
        loads.append(key)
        return (np.zeros(100, np.uint8), key)

    for key in "abcab":  # a, b fit; c evicts a; a comes back (b evicted), b reloads
        cache.get(key, lambda k=key: load(k))
    assert loads == ["a", "b", "c", "a", "b"] and cache.nbytes <= 250 and len(cache) == 2
    cache.get("b", lambda: load("b"))
    assert loads[-1] == "b" and cache.hits == 1
    assert FrameCache(10).get("x", lambda: (np.zeros(100, np.uint8),))[0].size == 100  # too big: not kept
    with pytest.raises(ValueError, match="max_bytes"):
        FrameCache(-1)


# ----------------------------------------------------------------------------------------------
# The masks training crops with: ground truth, ground truth with mask noise, a mask source.
# ----------------------------------------------------------------------------------------------


def _todays_sample(ds: TrainingDataset, key: SampleKey):
    """A training draw as the loader built it before the mask noise existed (ground-truth masks, the four
    augmentation streams), from the dataset's seeds: ``(rgb, points, R, t, size, index)``."""
    from monodiff9d.data.augment import AugmentStreams, augment_training_sample
    from monodiff9d.data.samples import crop_object, normalize_rgb, object_labels

    ss_object, ss_points, ss_aug = ds.seed_sequence(key).spawn(3)
    rng_object, rng_points = np.random.default_rng(ss_object), np.random.default_rng(ss_points)
    ref = ds.frames[key.frame]
    gt, imap, rgb = ref.read_ground_truth(), ref.read_instance_map(), ref.read_color()
    depth, intr = ref.read_sensor_depth(), ref.read_intrinsics()
    k = int(rng_object.permutation(len(gt))[0])  # every object of these frames is usable
    mask, box = imap == gt.instance_ids[k], tuple(int(v) for v in gt.bboxes[k])
    crop = crop_object(rgb, depth, mask, box, intr, rng_points, ds.sample, min_points=1)
    R, t, size, _ = object_labels(gt, k, canonicalize=False)
    streams = AugmentStreams(*(np.random.default_rng(s) for s in ss_aug.spawn(4)))
    out = augment_training_sample(crop.rgb, crop.points, R, t, size, int(gt.class_ids[k]), streams, ds.augment)
    return normalize_rgb(out[0]), *out[1:5], k


@pytest.mark.parametrize("mode", ["official", "consistent"])
def test_mask_noise_off_or_never_firing_is_todays_sample_bitwise(real_frames, mode):
    aug = AugmentConfig(mode=mode, box_scale_p=0.5, rigid_p=0.5)
    off = TrainingDataset(real_frames, augment=aug, seed=2)
    never = TrainingDataset(real_frames, augment=replace(aug, mask_noise=True, mask_noise_p=0.0), seed=2)
    for slot in range(6):
        key = SampleKey(0, 0, 1, slot)
        rgb, points, R, t, size, k = _todays_sample(off, key)
        for s in (off[key], never[key]):
            assert s.index == k
            got = (s.rgb, s.points, s.rotation, s.translation, s.size)
            for a, b in zip(got, (rgb, points, R, t, size), strict=True):
                np.testing.assert_array_equal(a, np.asarray(b, dtype=np.float32))


def _noisy_mask_of(ds: TrainingDataset, key: SampleKey, gt, imap):
    """The noisy mask the draw ``key`` cropped with (its first object, usable in these frames)."""
    from monodiff9d.data.augment import AugmentStreams, noisy_mask

    ss_object, _, ss_aug = ds.seed_sequence(key).spawn(3)
    k = int(np.random.default_rng(ss_object).permutation(len(gt))[0])
    others = np.isin(imap, np.delete(np.asarray(gt.instance_ids), k))
    return k, noisy_mask(imap == gt.instance_ids[k], AugmentStreams.from_seed(ss_aug).mask, ds.augment, others)


def test_points_and_crop_come_from_under_the_noisy_mask_and_the_labels_stay(real_frames):
    from monodiff9d.data.samples import square_crop_window

    ref = real_frames[0]
    gt, imap = ref.read_ground_truth(), ref.read_instance_map()
    aug = AugmentConfig(box_scale_p=1.0, rigid_p=1.0)  # every label-changing draw fires
    clean = TrainingDataset(real_frames, augment=aug, seed=4)
    grow = TrainingDataset(real_frames, augment=replace(aug, mask_noise=True, mask_offset_range=(0.06, 0.1)), seed=4)
    shrink = TrainingDataset(real_frames, augment=replace(aug, mask_noise=True), seed=4)
    outside = 0
    for slot in range(8):
        key = SampleKey(0, 0, 0, slot)
        c = clean[key]
        for ds in (grow, shrink):
            s = ds[key]
            k, noise = _noisy_mask_of(ds, key, gt, imap)
            assert s.index == c.index == k and noise.applied
            rows, cols = s.pixels.T
            assert noise.mask[rows, cols].all()  # every point under the noisy mask
            assert s.window == square_crop_window(noise.box, imap.shape)  # the crop follows the noisy box
            # The labels are the ground truth's, augmented by the same draws as without the noise.
            np.testing.assert_array_equal(s.rotation, c.rotation)
            np.testing.assert_array_equal(s.translation, c.translation)
            np.testing.assert_array_equal(s.size, c.size)
            assert s.category == c.category and not np.array_equal(s.points, c.points)
            if ds is grow:
                outside += int((imap[rows, cols] != gt.instance_ids[k]).sum())
    assert outside > 0  # a dilated mask samples points off the object (background, other objects)


def test_too_few_points_under_the_noisy_mask_fall_back_to_the_ground_truth(real_frames):
    # No noisy mask has a million valid pixels: every draw takes the ground-truth mask (which needs one),
    # exactly the sample without the noise.
    sample = SampleConfig(min_points=10**6)
    clean = TrainingDataset(real_frames, sample=sample, seed=1)
    noisy = TrainingDataset(real_frames, sample=sample, augment=AugmentConfig(mask_noise=True), seed=1)
    for slot in range(4):
        a, b = clean[SampleKey(0, 0, 0, slot)], noisy[SampleKey(0, 0, 0, slot)]
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.rgb, b.rgb)


def test_match_masks_is_greedy_one_to_one_above_the_threshold():
    from monodiff9d.data.sources import match_masks

    g = np.zeros((3, 10, 10), bool)
    g[0, :5, :5] = g[1, :5, 3:8] = g[2, 8:, 8:] = True
    d = np.zeros((2, 10, 10), bool)
    d[0, :5, :4] = True  # IoU 0.8 with object 0, 0.1 with object 1
    d[1, :5, 2:8] = True  # IoU 0.83 with object 1, 0.27 with object 0
    assert list(match_masks(g, d)) == [0, 1, -1]
    assert list(match_masks(g, d[:1])) == [0, -1, -1]
    assert list(match_masks(g, d, min_iou=0.82)) == [-1, 1, -1]
    assert list(match_masks(g, d[:0])) == [-1, -1, -1]


@pytest.mark.parametrize("unmatched", ["gt", "drop"])
def test_training_on_a_mask_source_matched_to_the_ground_truth(real_frames, unmatched):
    """The NOCS Mask R-CNN masks of the real frame: 6 of its 7 objects matched, the laptop (6) missed."""
    from monodiff9d.data.nocs import read_mrcnn

    ref = real_frames[0]
    gt, imap = ref.read_ground_truth(), ref.read_instance_map()
    det = read_mrcnn(MrcnnMasks().path(ref))
    found = [2, 1, 3, 0, 4, 5, -1]
    ds = TrainingDataset(real_frames, masks=MrcnnMasks(), unmatched=unmatched, seed=0, cache_bytes=2**28)
    seen = set()
    for slot in range(40):
        s = ds[SampleKey(0, 0, 0, slot)]
        seen.add(s.index)
        rows, cols = s.pixels.T
        j = found[s.index]
        under = det.masks[j] if j >= 0 else imap == gt.instance_ids[s.index]
        assert under[rows, cols].all()
        assert s.category == int(gt.class_ids[s.index])  # the labels stay the ground truth's
    assert seen == ({0, 1, 2, 3, 4, 5, 6} if unmatched == "gt" else {0, 1, 2, 3, 4, 5})
    with pytest.raises(ValueError, match=r"unmatched: expected one of \('gt', 'drop'\), got 'keep'"):
        TrainingDataset(real_frames, masks=MrcnnMasks(), unmatched="keep")
