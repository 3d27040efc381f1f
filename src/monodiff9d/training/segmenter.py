"""Training the ``synthetic-trained`` Mask R-CNN (:mod:`~monodiff9d.perception.segment.trained`) through the harness:
``monodiff9d train-segmenter --config configs/segmenter.yaml``.

:class:`SegmenterTraining` is what the segmenter brings to :class:`~monodiff9d.training.loop.Trainer` (the loop,
logs, checkpoints, exact resume, signals and DDP are the harness's):

* :class:`SegmenterTrainConfig`: the run (a frozen dataclass on the config base, read from YAML with dotted
  ``--set`` overrides).
* :func:`instance_targets` / :func:`frame_targets`: a NOCS-layout frame (colour PNG, instance-id mask
  PNG, ``_label.pkl`` class ids) -> torchvision detection targets (``boxes`` float ``(x1, y1, x2, y2)``
  with the mask's pixel extent, ``labels`` = NOCS ids, ``masks`` ``(N, H, W)`` uint8); instances with
  fewer than ``min_mask_pixels`` visible pixels are skipped.
* :class:`SegmentationDataset`: sample ``i`` of the run (a pure function of the seed and ``i``: the
  frame from a seeded per-epoch permutation, then a seeded horizontal flip and colour jitter); the batch of a
  step is samples ``g * batch_size ...`` of global batch ``g``.
* the step: torchvision's detection losses summed (each logged as its own column), SGD (or AdamW), a linear warm-up
  then a cosine / step decay (:func:`monodiff9d.training.lr.segmenter_lr_factor`), gradient clipping;
  multi-scale training draws the short side per batch from ``train_min_sizes`` (the RPN and RoI samplers and that
  draw use the global torch RNG, which the harness checkpoints).
* validation: mask AP50 / recall50 (:mod:`~monodiff9d.perception.segment.evaluate`) on the validation frames.
* output: ``out_dir/segmenter.pt``, the weights ``perception.segmenter("synthetic-trained", checkpoint=...)`` loads.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from monodiff9d.data.frames import FrameRef
from monodiff9d.data.nocs import NocsFrameRef, split_model_extents
from monodiff9d.perception.segment.evaluate import evaluate_segmenter
from monodiff9d.perception.segment.trained import (
    NUM_CLASSES,
    TRAIN_FORMAT,
    SegmenterNetConfig,
    build_segmenter_net,
    predict_instances,
    save_segmenter_weights,
)
from monodiff9d.training.config import FrameSetConfig
from monodiff9d.training.frames import FrameSetTraining
from monodiff9d.training.loop import StepBatchSampler, step_loader
from monodiff9d.training.lr import segmenter_lr_factor

__all__ = [
    "LOSS_KEYS",
    "WEIGHTS_NAME",
    "SegmentationDataset",
    "SegmenterTrainConfig",
    "SegmenterTraining",
    "augment_sample",
    "collate_detection",
    "frame_targets",
    "instance_targets",
]

OPTIMIZERS = ("sgd", "adamw")
LR_SCHEDULES = ("cosine", "step", "constant")
WEIGHTS_NAME = "segmenter.pt"
#: torchvision's Mask R-CNN training losses, each a column of ``train_log.csv``.
LOSS_KEYS = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")


@dataclass(frozen=True)
class SegmenterTrainConfig(FrameSetConfig):
    """A segmenter run; saved in every checkpoint (as plain dicts). The fields every run has are
    :class:`~monodiff9d.training.config.RunConfig`'s, the frames :class:`~monodiff9d.training.config.FrameSetConfig`'s
    (the project's generated scenes by default, ``monodiff9d synth``).

    Validation: mask AP50 / recall50 against the ground-truth masks on ``val_frames`` frames of ``val_split``
    every ``val_every`` steps and at the end.

    Augmentation: horizontal flip with probability ``flip_probability`` (masks and boxes flipped with the image);
    colour jitter: brightness, contrast and saturation factors drawn uniformly in ``[1 - color_jitter,
    1 + color_jitter]``; ``train_min_sizes``: the detector's short side drawn per batch from these sizes
    (torchvision's multi-scale training; None: ``net.min_size``).

    Optimisation: ``optimizer`` ``sgd`` (momentum) or ``adamw``, peak ``lr``, linear warmup from
    ``warmup_factor * lr`` over ``warmup_steps``, then ``cosine`` decay to ``min_lr_factor * lr`` at
    ``max_steps``, ``step`` decay by ``lr_gamma`` at each of ``lr_milestones``, or ``constant``;
    global gradient-norm clipping at ``grad_clip_norm`` (None: off). ``num_workers``: DataLoader workers decoding
    and augmenting the frames. The backbone starts from ``backbone_init``: ``"imagenet"`` (the packaged
    EfficientNet-Lite0 weights), a Lite0 weights file, or None (random).
    """

    out_dir: str = "runs/segmenter"
    max_steps: int = 800
    log_every: int = 10
    ckpt_every: int = 200
    val_frames: int | None = 40
    net: SegmenterNetConfig = field(default_factory=SegmenterNetConfig)
    batch_size: int = 2
    num_workers: int = 1
    min_mask_pixels: int = 20
    flip_probability: float = 0.5
    color_jitter: float = 0.3
    train_min_sizes: tuple[int, ...] | None = None
    optimizer: str = "sgd"
    lr: float = 0.02
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    warmup_factor: float = 0.001
    lr_schedule: str = "cosine"
    lr_milestones: tuple[int, ...] = ()
    lr_gamma: float = 0.1
    min_lr_factor: float = 0.01
    grad_clip_norm: float | None = 10.0
    backbone_init: str | None = "imagenet"

    SECTIONS: ClassVar[Mapping[str, Any]] = {"net": lambda d: SegmenterNetConfig.from_dict(d, source="net")}
    WHAT: ClassVar[str] = "YAML segmenter training config"

    def check(self) -> None:
        super().check()
        if self.min_mask_pixels < 1:
            raise ValueError(f"min_mask_pixels: expected a positive integer, got {self.min_mask_pixels!r}")
        if self.num_workers < 0 or self.warmup_steps < 0:
            raise ValueError("num_workers and warmup_steps: expected non-negative integers")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability: expected a value in [0, 1], got {self.flip_probability}")
        if not 0.0 <= self.color_jitter < 1.0:
            raise ValueError(f"color_jitter: expected a value in [0, 1), got {self.color_jitter}")
        if self.train_min_sizes is not None and (not self.train_min_sizes or min(self.train_min_sizes) < 16):
            raise ValueError(f"train_min_sizes: expected sizes >= 16 or null, got {self.train_min_sizes}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule: expected one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not self.lr > 0 or not 0 < self.warmup_factor <= 1 or not 0 <= self.min_lr_factor <= 1:
            raise ValueError("expected lr > 0, 0 < warmup_factor <= 1 and 0 <= min_lr_factor <= 1")
        if not 0 < self.lr_gamma <= 1 or list(self.lr_milestones) != sorted(self.lr_milestones):
            raise ValueError(f"expected 0 < lr_gamma <= 1 and increasing lr_milestones, got {self.lr_milestones}")
        if self.grad_clip_norm is not None and self.grad_clip_norm <= 0:
            raise ValueError(f"grad_clip_norm: expected a positive number or null, got {self.grad_clip_norm}")


# ---------------------------------------------------------------------------------------------------
# Targets and data
# ---------------------------------------------------------------------------------------------------


def instance_targets(
    instance_map: np.ndarray, class_ids: Sequence[int], instance_ids: Sequence[int], min_pixels: int = 1
) -> dict[str, np.ndarray]:
    """Detection targets of one image from its ``(H, W)`` instance-id map and labels.

    Returns ``{'boxes': (N, 4) float32 (x1, y1, x2, y2), 'labels': (N,) int64, 'masks': (N, H, W) uint8}``:
    the box spans the mask's pixels (``x2 = last column + 1``: torchvision's continuous edges, the
    project's exclusive ``(y1, x1, y2, x2)`` reordered). Instances with fewer than ``min_pixels``
    visible pixels or a class outside 1..6 are skipped.
    """
    imap = np.asarray(instance_map)
    if imap.ndim != 2:
        raise ValueError(f"instance_targets: expected an (H, W) instance map, got shape {imap.shape}")
    if len(class_ids) != len(instance_ids):
        raise ValueError(f"instance_targets: {len(class_ids)} class ids for {len(instance_ids)} instance ids")
    boxes, labels, masks = [], [], []
    for c, i in zip(class_ids, instance_ids, strict=True):
        m = imap == i
        if not 1 <= int(c) < NUM_CLASSES or int(m.sum()) < max(min_pixels, 1):
            continue
        ys, xs = np.nonzero(m)
        boxes.append((xs.min(), ys.min(), xs.max() + 1, ys.max() + 1))
        labels.append(int(c))
        masks.append(m)
    H, W = imap.shape
    return {
        "boxes": np.asarray(boxes, np.float32).reshape(-1, 4),
        "labels": np.asarray(labels, np.int64),
        "masks": np.stack(masks).astype(np.uint8) if masks else np.zeros((0, H, W), np.uint8),
    }


def frame_targets(
    ref: FrameRef, min_pixels: int = 1, model_extents: Mapping[str, np.ndarray] | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A frame's ``(H, W, 3) uint8`` colour image and its :func:`instance_targets`."""
    rgb = ref.read_color()
    gt = ref.read_ground_truth(model_extents)
    imap = ref.read_instance_map()
    if imap.shape != rgb.shape[:2]:
        raise ValueError(f"{ref.key}: instance mask {imap.shape} and colour image {rgb.shape[:2]} differ in size")
    return rgb, instance_targets(imap, gt.class_ids, gt.instance_ids, min_pixels)


def augment_sample(
    rgb: np.ndarray,
    targets: Mapping[str, np.ndarray],
    rng: np.random.Generator,
    flip_probability: float = 0.5,
    color_jitter: float = 0.0,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A horizontal flip (image, masks, boxes) with probability ``flip_probability``, then brightness,
    contrast and saturation factors uniform in ``[1 - color_jitter, 1 + color_jitter]``.
    The draws are the same whatever applies (three jitter factors and one flip draw per call)."""
    flip = rng.random() < flip_probability
    b, c, s = rng.uniform(1.0 - color_jitter, 1.0 + color_jitter, size=3)
    out = {k: np.asarray(v) for k, v in targets.items()}
    if flip:
        W = rgb.shape[1]
        rgb = rgb[:, ::-1]
        out["masks"] = np.ascontiguousarray(out["masks"][:, :, ::-1])
        x1, y1, x2, y2 = out["boxes"].T
        out["boxes"] = np.stack([W - x2, y1, W - x1, y2], axis=1).astype(np.float32)
    if color_jitter > 0:
        x = rgb.astype(np.float32) * b
        mean = (x @ np.array([0.299, 0.587, 0.114], np.float32)).mean()
        x = (x - mean) * c + mean
        gray = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
        x = (x - gray) * s + gray
        rgb = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(rgb), out


class SegmentationDataset(torch.utils.data.Dataset):
    """Sample ``i`` of a run: frame ``perm_e[i mod N]`` of epoch ``e = i // N`` (a seeded permutation
    per epoch), augmented with a generator seeded by (seed, i). Returns ``(image (3, H, W) uint8,
    target dict of tensors)``; the index space is unbounded (``len`` is the frame count)."""

    def __init__(
        self,
        frames: Sequence[FrameRef],
        *,
        seed: int = 0,
        min_mask_pixels: int = 20,
        flip_probability: float = 0.0,
        color_jitter: float = 0.0,
        model_extents: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        if not frames:
            raise ValueError("SegmentationDataset: no frames")
        self.frames = list(frames)
        self.seed = int(seed)
        self.min_mask_pixels = min_mask_pixels
        self.flip_probability = flip_probability
        self.color_jitter = color_jitter
        self.model_extents = model_extents
        self._perm: tuple[int, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def frame_index(self, sample: int) -> int:
        n = len(self.frames)
        epoch, pos = divmod(int(sample), n)
        if self._perm is None or self._perm[0] != epoch:
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0, epoch)))
            self._perm = (epoch, rng.permutation(n))
        return int(self._perm[1][pos])

    def __getitem__(self, sample: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ref = self.frames[self.frame_index(sample)]
        rgb, targets = frame_targets(ref, self.min_mask_pixels, self.model_extents)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1, int(sample))))
        rgb, targets = augment_sample(rgb, targets, rng, self.flip_probability, self.color_jitter)
        image = torch.from_numpy(np.array(rgb, np.uint8)).permute(2, 0, 1).contiguous()
        return image, {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in targets.items()}


def collate_detection(batch: Sequence[tuple[torch.Tensor, dict]]) -> tuple[list[torch.Tensor], list[dict]]:
    """A list of ``(image, target)`` -> ``(images, targets)`` lists (what torchvision's detectors take)."""
    return [b[0] for b in batch], [b[1] for b in batch]


class SampleBatches:
    """Global batch ``g`` of a run: samples ``g * batch_size .. (g + 1) * batch_size - 1`` of the
    :class:`SegmentationDataset` (every sample a pure function of the seed and its index)."""

    def __init__(self, batch_size: int) -> None:
        self.batch_size = int(batch_size)

    def __call__(self, g: int) -> list[int]:
        return list(range(g * self.batch_size, (g + 1) * self.batch_size))


# ---------------------------------------------------------------------------------------------------
# The task
# ---------------------------------------------------------------------------------------------------


class SegmenterTraining(FrameSetTraining):
    """The segmenter's part of a run (see the module docstring): ``Trainer(SegmenterTraining(cfg)).fit()``."""

    checkpoint_format: ClassVar[str] = TRAIN_FORMAT
    resume_sections: ClassVar[tuple[str, ...]] = ("net",)
    weights_name: ClassVar[str] = WEIGHTS_NAME
    loss_parts: ClassVar[tuple[str, ...]] = LOSS_KEYS

    config: SegmenterTrainConfig

    def __init__(
        self,
        config: SegmenterTrainConfig,
        frames: Sequence[FrameRef] | None = None,
        val_frames: Sequence[FrameRef] | None = None,
    ) -> None:
        super().__init__(config, frames, val_frames)
        cfg = self.config
        self.model_extents = split_model_extents(cfg.data_root, cfg.dataset, cfg.split, missing_ok=True)
        self.model: nn.Module | None = None

    def build_network(self, pretrained: bool) -> nn.Module:
        cfg = self.config
        self.model = build_segmenter_net(cfg.net, cfg.backbone_init if pretrained else None)
        return self.model

    def make_optimizer(self, net: nn.Module) -> torch.optim.Optimizer:
        cfg = self.config
        params = [p for p in net.parameters() if p.requires_grad]
        if cfg.optimizer == "sgd":
            return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)

    def make_lr_scheduler(self, optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
        cfg = self.config
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer,
            lambda step: segmenter_lr_factor(
                step,
                schedule=cfg.lr_schedule,
                warmup_steps=cfg.warmup_steps,
                warmup_factor=cfg.warmup_factor,
                max_steps=cfg.max_steps,
                min_factor=cfg.min_lr_factor,
                milestones=cfg.lr_milestones,
                gamma=cfg.lr_gamma,
            ),
        )

    # --- data ------------------------------------------------------------------------------------------
    def dataset(self) -> SegmentationDataset:
        c = self.config
        return SegmentationDataset(
            self.frames,
            seed=c.seed,
            min_mask_pixels=c.min_mask_pixels,
            flip_probability=c.flip_probability,
            color_jitter=c.color_jitter,
            model_extents=self.model_extents,
        )

    def batches(self, start_step: int, generator: torch.Generator) -> torch.utils.data.DataLoader:
        cfg, info = self.config, self.info
        sampler = StepBatchSampler(SampleBatches(cfg.batch_size), start_step, cfg.max_steps, info.rank, info.world_size)
        return step_loader(
            self.dataset(),
            sampler,
            collate_fn=collate_detection,
            num_workers=cfg.num_workers,
            generator=generator,
        )

    def batch_size(self, batch: tuple[list, list]) -> int:
        return len(batch[0])

    # --- one step --------------------------------------------------------------------------------------
    def loss(self, module: nn.Module, batch: tuple[list, list]) -> tuple[torch.Tensor, dict[str, float]]:
        """torchvision's detection losses of uint8 ``(3, H, W)`` images and their targets, summed."""
        images, targets = batch
        cfg, model = self.config, self.model
        ims = [im.to(self.device).float().div_(255.0) for im in images]
        tgs = [{k: v.to(self.device) for k, v in t.items()} for t in targets]
        if cfg.train_min_sizes is not None:
            model.transform.min_size = cfg.train_min_sizes  # torchvision draws one per batch (the global RNG)
        try:
            losses = module(ims, tgs)
        finally:
            model.transform.min_size = (cfg.net.min_size,)
        loss = sum(losses.values())
        return loss, {k: float(v.detach()) for k, v in losses.items()}

    # --- evaluation and output -----------------------------------------------------------------------------
    def evaluate(
        self,
        net: nn.Module,
        frames: Sequence[FrameRef] | None = None,
        recall_score_threshold: float = 0.5,
    ) -> dict[str, float] | None:
        """Mask AP50 (every detection above ``net.box_score_thresh``) and recall50 (detections with score >=
        ``recall_score_threshold``) of ``net`` on ``frames`` (default: the validation frames; None when there are
        none)."""
        frames = self.val_frames if frames is None else list(frames)
        if not frames:
            return None
        extents = None
        if isinstance(frames[0], NocsFrameRef):
            f0 = frames[0]
            extents = split_model_extents(f0.root, f0.dataset, f0.split, missing_ok=True)

        def segment(rgb: np.ndarray):
            return predict_instances(net, [rgb], 0.5, self.device)[0]

        result = evaluate_segmenter(
            segment, frames, model_extents=extents, recall_score_threshold=recall_score_threshold
        )
        return {"mask_ap50": result.ap50, "recall50": result.recall50, "frames": result.images}

    def provenance(self) -> dict[str, Any]:
        return {**super().provenance(), "backbone_init": self.config.backbone_init}

    def export(self, net: nn.Module, path: Path, provenance: Mapping[str, Any]) -> Path:
        """``segmenter.pt``: the weights, the net config and the provenance (what the segmenter loads)."""
        return save_segmenter_weights(path, net, self.config.net, provenance, provenance.get("steps"))
