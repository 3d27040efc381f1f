"""Datasets, the mixed synthetic + real sampler and the collates that feed the network.

Training (:class:`TrainingDataset`): one labelled object per draw. A draw is a :class:`SampleKey`
``(source, frame, epoch, slot)``; the sample's random numbers (which object, which points, every
augmentation) come from ``SeedSequence(seed, spawn_key=(source, epoch, slot))``, so a batch is the
same whatever the number of DataLoader workers and whichever worker builds it.

Mixing (:class:`MixedBatchSampler` over a :class:`MixedDataset`): every batch holds a fixed number
of draws from each source (the official 24 synthetic + 24 real); no data are copied, each source's
frames are visited in seeded per-epoch permutations (cycled when a source is shorter than the
epoch needs).

Test time (:class:`TestDataset` + :func:`collate_frames`): all usable objects of a frame (from any
mask source) become one :class:`~monodiff9d.data.batch.ObjectBatch`, ``frame`` telling which frame
each object came from, so a frame is one forward pass. Objects with too few valid depth pixels, and
frames without any usable object, are reported in :attr:`FrameSamples.skipped` (never replaced by
another draw); a frame without objects still appears in the batch's frame list with its ground
truth, so an evaluation counts its misses.

Where a training frame has no usable object the draw moves deterministically to the next frame of
the list (at most ``max_fallbacks`` times, then it raises naming the frames): the same key always
gives the same sample.

The official training setup (CAMERA + REAL275 train, DINOv2 depth next to the images)::

    from monodiff9d.data import loaders, nocs, sources
    depth = sources.DepthFile(sources.DINOV2_DEPTH)
    syn = loaders.TrainingDataset(nocs.nocs_frames(root, "CAMERA", "train"), depth,
                                  model_extents=nocs.split_model_extents(root, "CAMERA", "train"))
    real = loaders.TrainingDataset(nocs.nocs_frames(root, "Real", "train"), depth,
                                   model_extents=nocs.split_model_extents(root, "Real", "train"))
    loader = loaders.make_train_loader([syn, real], (24, 24), batches_per_epoch=2000, num_workers=2)
    for epoch in range(epochs):
        loader.batch_sampler.set_epoch(epoch)
        for batch in loader:  # ObjectBatch of 48
            ...

and a test pass over REAL275 with the Mask R-CNN masks and the ViT-L depth::

    test = loaders.TestDataset(nocs.nocs_frames(root, "Real", "test"), sources.MrcnnMasks(),
                               sources.DepthFile(sources.DINOV2_LARGE_DEPTH))
    for fb in loaders.make_test_loader(test):  # FrameBatch: one frame, all its objects
        ...
"""

from __future__ import annotations

import math
import random
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from monodiff9d.data.augment import AugmentConfig, AugmentStreams, augment_training_sample, noisy_mask
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.frames import FrameRef, GroundTruth
from monodiff9d.data.samples import (
    ObjectCrop,
    ObjectSample,
    SampleConfig,
    UnusableObject,
    crop_object,
    normalize_rgb,
    object_labels,
)
from monodiff9d.data.sources import DepthSource, Detection, MaskSource, SensorDepth, frame_depth, match_masks
from monodiff9d.geometry.camera import Intrinsics

DEFAULT_SAMPLE = SampleConfig()
DEFAULT_AUGMENT = AugmentConfig()
#: What a training object without a matching detection does (``TrainingDataset(unmatched=...)``).
UNMATCHED_CHOICES: tuple[str, ...] = ("gt", "drop")


class SampleKey(NamedTuple):
    """One training draw: ``frame`` of dataset ``source``; ``(source, epoch, slot)`` seeds it."""

    source: int
    frame: int
    epoch: int = 0
    slot: int = 0


def _key(key: int | SampleKey | tuple) -> SampleKey:
    if isinstance(key, SampleKey):
        return key
    if isinstance(key, (int, np.integer)):
        return SampleKey(0, int(key), 0, int(key))
    return SampleKey(*key)


class FrameCache:
    """Decoded frames kept in memory, the least recently used dropped past ``max_bytes``.

    Every training draw decodes a whole frame (colour, depth and mask PNGs, the label pickle) to
    cut out one object, so a small training set decodes each frame over and over. The cache keeps
    what a key decoded (a tuple of arrays and small objects; arrays are made read-only so no caller
    can change a cached frame) and hands the same objects back. One cache per process: each
    DataLoader worker fills its own. ``max_bytes = 0`` turns it off.
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes < 0:
            raise ValueError(f"FrameCache: max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[str, tuple[tuple, int]] = OrderedDict()
        self.nbytes = 0
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: str, load: Callable[[], tuple]) -> tuple:
        """The cached value of ``key``, or ``load()`` (cached when it fits)."""
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
            self.hits += 1
            return item[0]
        self.misses += 1
        value = load()
        if self.max_bytes == 0:
            return value
        size = 0
        for v in value:
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
                size += v.nbytes
        if size > self.max_bytes:
            return value
        self._items[key] = (value, size)
        self.nbytes += size
        while self.nbytes > self.max_bytes:
            _, (_, n) = self._items.popitem(last=False)
            self.nbytes -= n
        return value


class TrainingDataset(Dataset):
    """Labelled per-object training samples of a list of frames (one random object per draw).

    Which mask an object is cut out with (the labels are always the ground truth's):

    * the ground-truth instance mask and label box (the default);
    * with ``augment.mask_noise``, the ground-truth mask with a segmenter's error modes
      (:func:`~monodiff9d.data.augment.noisy_mask`, from the sample's mask stream) and the noisy mask's box;
    * with ``masks``, a mask source's detection (e.g. a segmenter run on the training images) matched to the
      object by mask IoU >= 0.5 (:func:`~monodiff9d.data.sources.match_masks`, one-to-one, whatever the
      detected class) and its box; an object without a match keeps its ground-truth mask
      (``unmatched='gt'``) or is not drawn (``'drop'``: the draw passes to the frame's next object).

    A noisy or detected mask with fewer than ``sample.min_points`` valid depth pixels in its crop window is
    replaced by the ground-truth mask and box (which, as without them, needs one).

    Args:
        frames: the frames (e.g. :func:`monodiff9d.data.nocs.nocs_frames`); ground-truth masks
            and labels are used.
        depth: the depth source (sensor depth, a :class:`~monodiff9d.data.sources.DepthFile`, an
            estimator).
        sample: crop / point settings.
        augment: the augmentations (None: none; labels are canonicalised either way).
        seed: root seed of every draw.
        model_extents: model name -> extents, for labels without sizes (SPD's train labels).
        max_fallbacks: frames to move on to when a frame has no usable object.
        cache_bytes: decoded frames kept per process (:class:`FrameCache`; 0: decode every draw).
            The samples are identical either way.
        masks: a mask source whose detections replace the ground-truth masks (see above); None: none.
        unmatched: ``'gt'`` or ``'drop'``, for ``masks``.
    """

    def __init__(
        self,
        frames: Sequence[FrameRef],
        depth: DepthSource | None = None,
        *,
        sample: SampleConfig = DEFAULT_SAMPLE,
        augment: AugmentConfig | None = DEFAULT_AUGMENT,
        seed: int = 0,
        model_extents: Mapping[str, np.ndarray] | None = None,
        max_fallbacks: int = 10,
        cache_bytes: int = 0,
        masks: MaskSource | None = None,
        unmatched: str = "gt",
    ) -> None:
        if len(frames) == 0:
            raise ValueError("TrainingDataset: no frames given")
        if unmatched not in UNMATCHED_CHOICES:
            raise ValueError(f"TrainingDataset: unmatched: expected one of {UNMATCHED_CHOICES}, got {unmatched!r}")
        self.masks = masks
        self.unmatched = unmatched
        self.cache = FrameCache(cache_bytes)
        self.frames = list(frames)
        self.depth = depth if depth is not None else SensorDepth()
        self.sample = sample
        self.augment = augment if augment is not None else AugmentConfig.disabled()
        self.seed = int(seed)
        self.model_extents = model_extents
        self.max_fallbacks = int(max_fallbacks)

    def __len__(self) -> int:
        return len(self.frames)

    def seed_sequence(self, key: SampleKey) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.seed, spawn_key=(key.source, key.epoch, key.slot))

    def __getitem__(self, key: int | SampleKey) -> ObjectSample:
        key = _key(key)
        ss_object, ss_points, ss_aug = self.seed_sequence(key).spawn(3)
        rng_object, rng_points = np.random.default_rng(ss_object), np.random.default_rng(ss_points)
        # Spawned once per draw (the children of ss_aug do not depend on when): the mask stream runs through
        # the objects tried, the others start at the object used.
        streams = AugmentStreams.from_seed(ss_aug)
        tried = []
        for attempt in range(self.max_fallbacks + 1):
            ref = self.frames[(key.frame + attempt) % len(self.frames)]
            tried.append(ref.key)
            out = self._try_frame(ref, rng_object, rng_points, streams)
            if out is not None:
                return out
        raise ValueError(f"no usable object (with valid depth under its mask) in frames {tried}")

    def _crop(self, frame: tuple, k: int, rng_points: np.random.Generator, streams: AugmentStreams) -> ObjectCrop:
        """Object ``k``'s crop with the mask the dataset trains on (see the class docstring)."""
        gt, rgb, intr, imap, depth, det_masks, det_boxes, matched = frame
        mask = imap == gt.instance_ids[k]
        box = tuple(int(v) for v in gt.bboxes[k])
        other: tuple[np.ndarray, tuple[int, ...]] | None = None
        if det_masks is not None:
            if matched[k]:
                other = det_masks[k], tuple(int(v) for v in det_boxes[k])
            elif self.unmatched == "drop":
                raise UnusableObject(f"object {k}: no detection matches it")
        elif self.augment.mask_noise:
            others = np.isin(imap, np.delete(np.asarray(gt.instance_ids), k)) if self.augment.mask_bleed_p > 0 else None
            noise = noisy_mask(mask, streams.mask, self.augment, others)  # type: ignore[arg-type]
            if noise.applied:
                other = noise.mask, noise.box
        if other is not None:
            try:
                return crop_object(
                    rgb, depth, other[0], other[1], intr, rng_points, self.sample, min_points=self.sample.min_points
                )
            except UnusableObject:
                pass  # too few points under the noisy / detected mask: the ground truth's
        return crop_object(rgb, depth, mask, box, intr, rng_points, self.sample, min_points=1)  # type: ignore[arg-type]

    def _try_frame(
        self,
        ref: FrameRef,
        rng_object: np.random.Generator,
        rng_points: np.random.Generator,
        streams: AugmentStreams,
    ) -> ObjectSample | None:
        frame = self.cache.get(ref.key, lambda: self._read_frame(ref))
        gt = frame[0]
        if gt is None or len(gt) == 0:
            return None
        # The official code draws one object uniformly; an unusable one passes to the next of a
        # seeded permutation instead of a fresh random frame.
        for k in rng_object.permutation(len(gt)):
            try:
                crop = self._crop(frame, int(k), rng_points, streams)
            except UnusableObject:
                continue
            R, t, size, handle = object_labels(gt, int(k), canonicalize=False)
            cid = int(gt.class_ids[k])
            rgb_c, pts, R, t, size, _ = augment_training_sample(
                crop.rgb, crop.points, R, t, size, cid, streams, self.augment
            )
            return ObjectSample(
                rgb=normalize_rgb(rgb_c),
                points=pts.astype(np.float32),
                category=cid,
                rotation=R.astype(np.float32),
                translation=t.astype(np.float32),
                size=size.astype(np.float32),
                handle_visible=handle,
                frame_key=ref.key,
                index=int(k),
                window=crop.window,
                pixels=crop.pixels,
            )
        return None

    def _read_frame(self, ref: FrameRef) -> tuple:
        """``(gt, rgb, intrinsics, instance map, depth, detected masks, their boxes, matched)``; the images are None
        for a frame without labels, the last three without a mask source (else (K, H, W) bool, (K, 4) and (K,)
        bool: object k's matched detection)."""
        gt = ref.read_ground_truth(self.model_extents)
        if gt is None or len(gt) == 0:
            return gt, None, None, None, None, None, None, None
        rgb = ref.read_color()
        intr = ref.read_intrinsics()
        imap = ref.read_instance_map()
        det_masks = det_boxes = matched = None
        if self.masks is not None:
            dets = self.masks(ref, rgb)
            gt_masks = np.stack([imap == i for i in gt.instance_ids])
            found = match_masks(gt_masks, np.stack([d.mask for d in dets]) if dets else gt_masks[:0])
            matched = found >= 0
            det_masks = np.stack([dets[j].mask if j >= 0 else np.zeros(imap.shape, bool) for j in found])
            det_boxes = np.array([dets[j].box if j >= 0 else (0, 0, 0, 0) for j in found], dtype=np.int64)
        return gt, rgb, intr, imap, frame_depth(self.depth, ref, rgb, intr), det_masks, det_boxes, matched


class MixedDataset(Dataset):
    """Several training datasets behind one index space of :class:`SampleKey` (``source`` picks one)."""

    def __init__(self, datasets: Sequence[TrainingDataset]) -> None:
        if not datasets:
            raise ValueError("MixedDataset: no datasets given")
        self.datasets = list(datasets)

    def __len__(self) -> int:
        return sum(len(d) for d in self.datasets)

    def __getitem__(self, key: SampleKey) -> ObjectSample:
        key = _key(key)
        return self.datasets[key.source][key]


class MixedBatchSampler(Sampler[list[SampleKey]]):
    """Batches of ``batch_sizes[s]`` draws from each source ``s`` (the official 24 + 24).

    Args:
        lengths: number of frames of each source.
        batch_sizes: draws per batch from each source.
        batches_per_epoch: batches per epoch (default: enough to visit the largest source once,
            in units of its batch share).
        seed: seeds the per-epoch permutations.
    Call :meth:`set_epoch` before each epoch (the keys carry the epoch, so persistent workers see it).
    """

    def __init__(
        self,
        lengths: Sequence[int],
        batch_sizes: Sequence[int] = (24, 24),
        batches_per_epoch: int | None = None,
        seed: int = 0,
    ) -> None:
        if len(lengths) != len(batch_sizes) or not lengths:
            raise ValueError(f"MixedBatchSampler: {len(lengths)} sources but {len(batch_sizes)} batch sizes")
        if any(n < 1 for n in lengths) or any(b < 0 for b in batch_sizes) or sum(batch_sizes) < 1:
            raise ValueError(f"MixedBatchSampler: bad lengths {list(lengths)} or batch sizes {list(batch_sizes)}")
        self.lengths = [int(n) for n in lengths]
        self.batch_sizes = [int(b) for b in batch_sizes]
        if batches_per_epoch is None:
            batches_per_epoch = max(math.ceil(n / b) for n, b in zip(self.lengths, self.batch_sizes, strict=True) if b)
        if batches_per_epoch < 1:
            raise ValueError(f"MixedBatchSampler: batches_per_epoch must be positive, got {batches_per_epoch}")
        self.batches_per_epoch = int(batches_per_epoch)
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.batches_per_epoch

    def draws(self, source: int, epoch: int) -> np.ndarray:
        """The frame order of ``source`` in ``epoch``: seeded permutations, cycled as needed."""
        n, need = self.lengths[source], self.batches_per_epoch * self.batch_sizes[source]
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1, source, epoch)))
        reps = max(1, math.ceil(need / n))
        return np.concatenate([rng.permutation(n) for _ in range(reps)])[:need]

    def global_batch(self, g: int) -> list[SampleKey]:
        """Batch ``g`` of the endless sequence of epochs: batch ``g % batches_per_epoch`` of epoch
        ``g // batches_per_epoch`` (the same keys :meth:`__iter__` gives in that epoch). The training harness's
        step sampler calls it with ``g = step * world_size + rank``; the epoch's draws are kept until the next."""
        epoch, b = divmod(int(g), self.batches_per_epoch)
        if getattr(self, "_cached_epoch", None) != epoch:
            self._orders = [self.draws(s, epoch) for s in range(len(self.lengths))]
            self._cached_epoch = epoch
        keys = []
        for s, bs in enumerate(self.batch_sizes):
            for slot in range(b * bs, (b + 1) * bs):
                keys.append(SampleKey(s, int(self._orders[s][slot]), epoch, slot))
        return keys

    def __iter__(self) -> Iterator[list[SampleKey]]:
        e = self.epoch
        orders = [self.draws(s, e) for s in range(len(self.lengths))]
        for b in range(self.batches_per_epoch):
            batch = []
            for s, bs in enumerate(self.batch_sizes):
                for slot in range(b * bs, (b + 1) * bs):
                    batch.append(SampleKey(s, int(orders[s][slot]), e, slot))
            yield batch


def collate_objects(samples: Sequence[ObjectSample]) -> ObjectBatch:
    """Stack per-object samples into an :class:`ObjectBatch` (labels kept when every sample has them)."""
    if not samples:
        raise ValueError("collate_objects: empty batch")
    rgb = torch.from_numpy(np.stack([s.rgb for s in samples]))
    points = torch.from_numpy(np.stack([s.points for s in samples]))
    category = torch.tensor([s.category for s in samples], dtype=torch.int64)
    if all(s.rotation is not None for s in samples):
        return ObjectBatch(
            rgb,
            points,
            category,
            rotation=torch.from_numpy(np.stack([s.rotation for s in samples])),
            translation=torch.from_numpy(np.stack([s.translation for s in samples])),
            size=torch.from_numpy(np.stack([s.size for s in samples])),
            handle_visible=torch.tensor([s.handle_visible for s in samples], dtype=torch.bool),
        )
    return ObjectBatch(rgb, points, category)


# ----------------------------------------------------------------------------------------------
# Test time.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectionSummary:
    """A detection without its mask: ``class_id``, ``score``, ``box`` (y1, x1, y2, x2), ``gt_index``."""

    class_id: int
    score: float
    box: tuple[int, int, int, int]
    gt_index: int = -1


@dataclass(frozen=True, eq=False)
class FrameSamples:
    """All objects of one test frame.

    Attributes:
        key: the frame's key.
        intrinsics: its camera.
        objects: the usable objects' samples, in detection order (``ObjectSample.index`` is the
            detection index).
        detections: every detection of the frame (used or not), without masks.
        skipped: ``(detection index, reason)`` for each object left out; ``(-1, reason)`` when the
            whole frame was (e.g. no annotation for it).
        ground_truth: the frame's labels for evaluation (None when not read).
        crop_size, num_points: the sample shape, so an empty frame still collates.
    """

    key: str
    intrinsics: Intrinsics | None
    objects: tuple[ObjectSample, ...] = ()
    detections: tuple[DetectionSummary, ...] = ()
    skipped: tuple[tuple[int, str], ...] = ()
    ground_truth: GroundTruth | None = None
    crop_size: int = 192
    num_points: int = 1024

    @property
    def usable(self) -> bool:
        return len(self.objects) > 0


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """Test frames batched for one forward pass: ``objects.frame[i]`` indexes ``frames``; the
    frames keep their detections, skips and ground truth (their ``objects`` are emptied)."""

    objects: ObjectBatch
    frames: tuple[FrameSamples, ...] = field(default_factory=tuple)
    object_index: tuple[int, ...] = ()  # detection index of each object within its frame


class TestDataset(Dataset):
    """Per-frame test samples: every detection of a frame that has enough valid depth.

    Args:
        frames: the frames.
        masks: the mask source (ground truth, Mask R-CNN results, a segmenter, ...).
        depth: the depth source.
        sample: crop / point settings (``min_points`` decides usability).
        seed: seeds the point draws (per frame and detection).
        ground_truth: read each frame's labels for evaluation.
        model_extents: for labels without sizes.
    """

    __test__ = False  # not a pytest test class despite its name

    def __init__(
        self,
        frames: Sequence[FrameRef],
        masks: MaskSource,
        depth: DepthSource | None = None,
        *,
        sample: SampleConfig = DEFAULT_SAMPLE,
        seed: int = 0,
        ground_truth: bool = True,
        model_extents: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        self.frames = list(frames)
        self.masks = masks
        self.depth = depth if depth is not None else SensorDepth()
        self.sample = sample
        self.seed = int(seed)
        self.ground_truth = bool(ground_truth)
        self.model_extents = model_extents

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> FrameSamples:
        ref = self.frames[int(index)]
        shape = {"crop_size": self.sample.crop_size, "num_points": self.sample.num_points}
        gt = None
        if self.ground_truth:
            try:
                gt = ref.read_ground_truth(self.model_extents)
            except IndexError as e:  # Wild6D: the sequence annotation stops before this frame
                return FrameSamples(ref.key, None, skipped=((-1, str(e)),), **shape)
        rgb = ref.read_color()
        intr = ref.read_intrinsics()
        dets = self.masks(ref, rgb)
        # no depth estimate for a frame without objects
        depth = frame_depth(self.depth, ref, rgb, intr) if dets else None
        return frame_samples(ref.key, rgb, intr, dets, depth, self.sample, self.seed, int(index), gt, self.masks.name)


def frame_samples(
    key: str,
    rgb: np.ndarray,
    intrinsics: Intrinsics,
    detections: Sequence[Detection],
    depth: np.ndarray | None,
    sample: SampleConfig = DEFAULT_SAMPLE,
    seed: int = 0,
    index: int = 0,
    ground_truth: GroundTruth | None = None,
    mask_source: str = "masks",
) -> FrameSamples:
    """The network inputs of every detection of one frame (the test-time half of the data path, shared by
    :class:`TestDataset` and :class:`monodiff9d.pipeline.MonoDiff9DPipeline`).

    Args:
        key: the frame's name.
        rgb: (H, W, 3) uint8.
        intrinsics: the frame's camera.
        detections: the objects (class, score, box, mask).
        depth: (H, W) float32 metres (0 = no depth); may be None only when there are no detections.
        sample: crop / point settings.
        seed, index: the point draws of detection j come from ``SeedSequence(seed, spawn_key=(index,))``'s j-th
            child, so a frame gives the same points wherever it is processed.
        ground_truth: the frame's labels, carried along for evaluation.
        mask_source: named in the skip reason of a frame without detections.
    """
    shape = {"crop_size": sample.crop_size, "num_points": sample.num_points}
    summaries = tuple(DetectionSummary(d.class_id, d.score, d.box, d.gt_index) for d in detections)
    if not detections:
        return FrameSamples(
            key, intrinsics, (), summaries, ((-1, f"{mask_source}: no objects"),), ground_truth, **shape
        )
    if depth is None:
        raise ValueError(f"{key}: a depth map is needed for the {len(detections)} detection(s)")
    seeds = np.random.SeedSequence(seed, spawn_key=(int(index),)).spawn(len(detections))
    objects, skipped = [], []
    for j, (d, ss) in enumerate(zip(detections, seeds, strict=True)):
        try:
            crop = crop_object(
                rgb, depth, d.mask, d.box, intrinsics, np.random.default_rng(ss), sample, min_points=sample.min_points
            )
        except UnusableObject as e:
            skipped.append((j, str(e)))
            continue
        objects.append(
            ObjectSample(
                rgb=normalize_rgb(crop.rgb),
                points=crop.points,
                category=d.class_id,
                frame_key=key,
                index=j,
                score=d.score,
                window=crop.window,
                pixels=crop.pixels,
            )
        )
    if not objects:
        skipped.append((-1, "no usable object"))
    return FrameSamples(key, intrinsics, tuple(objects), summaries, tuple(skipped), ground_truth, **shape)


def collate_frames(items: Sequence[FrameSamples]) -> FrameBatch:
    """Batch test frames: all their objects in one :class:`ObjectBatch` (``frame`` = position of
    the object's frame in ``items``); frames without usable objects contribute none."""
    objs = [(i, o) for i, fs in enumerate(items) for o in fs.objects]
    if objs:
        batch = collate_objects([o for _, o in objs])
        batch = replace(batch, frame=torch.tensor([i for i, _ in objs], dtype=torch.int64))
    else:
        S = items[0].crop_size if items else 192
        N = items[0].num_points if items else 1024
        batch = ObjectBatch(
            torch.zeros((0, 3, S, S)),
            torch.zeros((0, N, 3)),
            torch.zeros((0,), dtype=torch.int64),
            frame=torch.zeros((0,), dtype=torch.int64),
        )
    frames = tuple(replace(fs, objects=()) for fs in items)
    return FrameBatch(batch, frames, tuple(o.index for _, o in objs))


# ----------------------------------------------------------------------------------------------
# DataLoaders.
# ----------------------------------------------------------------------------------------------


def worker_init_fn(worker_id: int) -> None:
    """Seed the global RNGs of a DataLoader worker from torch's per-worker seed. The pipeline
    itself never uses them (every draw is keyed by its sample); this only keeps third-party code
    that does (e.g. inside an estimator) from repeating the same numbers in every worker."""
    s = torch.initial_seed() % 2**32
    np.random.seed(s)  # noqa: NPY002 - the legacy global state is what third-party code uses
    random.seed(s)


def make_train_loader(
    datasets: Sequence[TrainingDataset],
    batch_sizes: Sequence[int] = (24, 24),
    *,
    batches_per_epoch: int | None = None,
    seed: int = 0,
    num_workers: int = 2,
    prefetch_factor: int = 4,
    persistent_workers: bool = True,
    **kwargs: Any,
) -> DataLoader:
    """A DataLoader of mixed training batches (``sum(batch_sizes)`` objects each).

    Call ``loader.batch_sampler.set_epoch(e)`` before each epoch.
    """
    sampler = MixedBatchSampler([len(d) for d in datasets], batch_sizes, batches_per_epoch, seed)
    extra: dict[str, Any] = {}
    if num_workers > 0:
        extra = {
            "prefetch_factor": prefetch_factor,
            "persistent_workers": persistent_workers,
            "worker_init_fn": worker_init_fn,
        }
    return DataLoader(
        MixedDataset(datasets),
        batch_sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate_objects,
        **extra,
        **kwargs,
    )


def make_test_loader(
    dataset: TestDataset, frames_per_batch: int = 1, num_workers: int = 0, **kwargs: Any
) -> DataLoader:
    """A DataLoader of :class:`FrameBatch` es, frames in order."""
    extra: dict[str, Any] = {"worker_init_fn": worker_init_fn} if num_workers > 0 else {}
    return DataLoader(
        dataset,
        batch_size=frames_per_batch,
        shuffle=False,
        num_workers=num_workers,
        collate_fn=collate_frames,
        **extra,
        **kwargs,
    )
