"""Training the ``synthetic-trained`` depth network (:mod:`~monodiff9d.perception.depth.trained`) through the harness.

``monodiff9d train-depth --config configs/depth.yaml`` runs :class:`DepthTraining` on :class:`DepthTrainConfig` with
:class:`~monodiff9d.training.loop.Trainer` (the loop, logs, checkpoints, exact resume, signals and DDP are the
harness's). What the depth network brings:

* data: the frames of a NOCS-layout split (the project's generated scenes by default: colour + the exact rendered
  depth, ``_depth_clean.png`` where the generator also wrote a sensor-like ``_depth.png``: the target is the truth,
  not a sensor's noise and holes; :meth:`~monodiff9d.data.frames.FrameRef.read_clean_depth`),
  resized once to the network size and kept in memory (:class:`DepthFrameSet`; the colour with the estimator's own
  resize, the depth by nearest neighbour so no value is invented across an edge), the target depth scaled to the
  network's canonical focal length (``focal_px / f``, 1 for the generator's camera). Pixels without a depth, or
  outside ``[min_depth, max_depth]``, are masked out of the loss. The frames of a step and their augmentations are a
  pure function of ``(seed, global batch index)`` (:func:`batch_plan`);
* augmentation: colour jitter (torchvision ``ColorJitter`` semantics, :func:`monodiff9d.data.augment.color_jitter`)
  and horizontal flips (the image and its depth together; the focal length is unchanged);
* loss: the scale-invariant log loss (SILog; Eigen et al. 2014, as AdaBins, DPT and ZoeDepth use it),
  ``sqrt(mean(g^2) - lambda mean(g)^2)`` with ``g = log pred - log target`` over the valid pixels of each image,
  averaged over the batch, plus ``log_l1_weight`` times the mean ``|g|`` (L1 on log depth);
* optimiser: Adam, the encoder at ``encoder_lr_scale`` times the decoder's rate, a linear warm-up then a cosine
  decay to ``lr_min`` (:func:`monodiff9d.training.lr.warmup_cosine`), gradient-norm clipping;
* validation: :func:`~monodiff9d.perception.depth.evaluate.evaluate_depth` of the current network on the
  validation frames (AbsRel, RMSE, the object pixels' error);
* output: ``out_dir/depth_net.pt``, the weights the ``synthetic-trained`` depth backend loads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from monodiff9d.data.augment import AugmentConfig, color_jitter
from monodiff9d.data.frames import FrameRef
from monodiff9d.perception.depth.evaluate import DepthMetrics, evaluate_depth
from monodiff9d.perception.depth.trained import (
    DEPTH_TRAIN_FORMAT,
    DEPTH_TRAIN_FORMAT_V1,
    DepthNet,
    DepthNetConfig,
    SyntheticTrainedDepth,
    focal_in_net_pixels,
    net_input_rgb,
    save_depth_weights,
)
from monodiff9d.training.config import FrameSetConfig
from monodiff9d.training.frames import FrameSetTraining
from monodiff9d.training.loop import ProgressFactory, StepBatchSampler, step_loader
from monodiff9d.training.lr import warmup_cosine

__all__ = [
    "WEIGHTS_NAME",
    "DepthFrameSet",
    "DepthTrainConfig",
    "DepthTraining",
    "batch_plan",
    "nearest_resize_depth",
    "silog_loss",
]

WEIGHTS_NAME = "depth_net.pt"


@dataclass(frozen=True)
class DepthTrainConfig(FrameSetConfig):
    """A depth-network run; saved into every checkpoint. The fields every run has are
    :class:`~monodiff9d.training.config.RunConfig`'s, the frames :class:`~monodiff9d.training.config.FrameSetConfig`'s.

    Attributes:
        net: the network (:class:`~monodiff9d.perception.depth.trained.DepthNetConfig`).
        batch_size: images per step (per rank under DDP).
        lr, lr_min, warmup_steps: the decoder's peak rate, the end of the cosine decay, the linear warm-up.
        encoder_lr_scale: the encoder's rate relative to the decoder's (a pretrained encoder learns slower).
        weight_decay, grad_clip_norm: Adam's (L2) weight decay; the global gradient-norm clip (None: off).
        silog_weight, silog_lambda, log_l1_weight: the loss (module docstring).
        color_jitter, brightness, contrast, saturation, hue: the colour jitter.
        hflip: mirror half of the images.
        freeze_encoder_bn: keep the encoder's BatchNorm statistics (the ImageNet ones) fixed; needs a pretrained
            encoder.
    """

    out_dir: str = "runs/depth"
    max_steps: int = 600
    log_every: int = 20
    ckpt_every: int = 200
    net: DepthNetConfig = field(default_factory=DepthNetConfig)
    batch_size: int = 8
    lr: float = 1e-3
    lr_min: float = 1e-5
    warmup_steps: int = 20
    encoder_lr_scale: float = 0.1
    weight_decay: float = 0.0
    grad_clip_norm: float | None = 1.0
    silog_weight: float = 1.0
    silog_lambda: float = 0.85
    log_l1_weight: float = 0.0
    color_jitter: bool = True
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05
    hflip: bool = True
    freeze_encoder_bn: bool = False

    SECTIONS: ClassVar[Mapping[str, Any]] = {"net": lambda d: DepthNetConfig.from_dict(d, source="net")}
    WHAT: ClassVar[str] = "YAML depth-training config"

    def check(self) -> None:
        super().check()
        if not 0 < self.lr_min <= self.lr:
            raise ValueError(f"expected 0 < lr_min <= lr, got lr_min={self.lr_min}, lr={self.lr}")
        if self.warmup_steps < 0 or self.encoder_lr_scale < 0 or self.weight_decay < 0:
            raise ValueError("warmup_steps, encoder_lr_scale and weight_decay must be >= 0")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ValueError(f"grad_clip_norm: expected a positive number or null, got {self.grad_clip_norm}")
        if self.silog_weight < 0 or self.log_l1_weight < 0 or self.silog_weight + self.log_l1_weight <= 0:
            raise ValueError("silog_weight and log_l1_weight: expected non-negative weights with a positive sum")
        if not 0 <= self.silog_lambda <= 1:
            raise ValueError(f"silog_lambda: expected a value in [0, 1], got {self.silog_lambda}")
        self.augment_config()  # the same checks as the pose pipeline's colour jitter
        if self.freeze_encoder_bn and not (self.net.pretrained and self.net.encoder == "efficientnet_lite0"):
            raise ValueError(
                "freeze_encoder_bn: the encoder's BatchNorm statistics are worth keeping only when they are the "
                "ImageNet ones (net.encoder efficientnet_lite0 with net.pretrained true)"
            )

    def augment_config(self) -> AugmentConfig:
        return AugmentConfig(
            brightness=self.brightness, contrast=self.contrast, saturation=self.saturation, hue=self.hue
        )


# --------------------------------------------------------------------------------------------------------------
# Data


def nearest_resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` -> ``(h, w)`` by nearest neighbour of the pixel centres (no value is blended across an edge)."""
    H, W = depth.shape
    h, w = size
    rows = np.minimum(((np.arange(h) + 0.5) * (H / h)).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * (W / w)).astype(np.int64), W - 1)
    return np.ascontiguousarray(depth[rows[:, None], cols[None, :]])


class DepthFrameSet(torch.utils.data.Dataset):
    """Frames at the network size, in memory: ``rgb (N, h, w, 3) uint8`` and ``depth (N, h, w) float32``, the
    target in metres for the network's canonical focal length (0 = no target).

    Item ``(i, seed)``: frame ``i`` augmented with its own ``seed`` (the config's flips and colour jitter; none
    without an ``augment`` config), as ``(3, h, w)`` RGB in [0, 1] and ``(1, h, w)`` target depth.

    Args:
        frames: frames with a colour image and a depth (the exact one where present: ``read_clean_depth``).
        net: the network config (size, focal length, depth range).
        on_progress: called with 1 per frame read.
        augment: the run's config (its flips and colour jitter); None: items are not augmented.
    """

    def __init__(
        self,
        frames: Sequence[FrameRef],
        net: DepthNetConfig,
        on_progress: Callable[[int], Any] | None = None,
        augment: DepthTrainConfig | None = None,
    ) -> None:
        if not frames:
            raise ValueError("DepthFrameSet: no frames")
        size = net.input_size
        n = len(frames)
        self.rgb = np.empty((n, *size, 3), np.uint8)
        self.depth = np.empty((n, *size), np.float32)
        self.keys = [f.key for f in frames]
        self.augment = augment
        self._jitter = augment.augment_config() if augment is not None and augment.color_jitter else None
        cams = []
        for i, ref in enumerate(frames):
            rgb = ref.read_color()
            depth = ref.read_clean_depth()  # the exact depth where the data have one (not a sensor's noise)
            if depth.shape != rgb.shape[:2]:
                raise ValueError(f"{ref.key}: depth is {depth.shape[::-1]} but the image is {rgb.shape[1::-1]}")
            intr = ref.read_intrinsics()
            cams.append(intr)
            scale = net.focal_px / focal_in_net_pixels(intr, rgb.shape[:2], size)
            d = nearest_resize_depth(depth, size) * np.float32(scale)
            d[~np.isfinite(d) | (d < net.min_depth) | (d > net.max_depth)] = 0.0
            self.rgb[i] = net_input_rgb(rgb, size)
            self.depth[i] = d
            if on_progress is not None:
                on_progress(1)
        self.cameras = cams

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, key: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        i, seed = key
        rgb, depth = self.rgb[i], self.depth[i]
        cfg = self.augment
        if cfg is not None:
            flip_rng, color_rng = (np.random.default_rng(c) for c in np.random.SeedSequence(int(seed)).spawn(2))
            if cfg.hflip and flip_rng.random() < 0.5:
                rgb, depth = rgb[:, ::-1], depth[:, ::-1]
            if self._jitter is not None:
                rgb = color_jitter(np.ascontiguousarray(rgb), color_rng, self._jitter)
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
        return x.contiguous(), torch.from_numpy(np.ascontiguousarray(depth))[None]


def stack_pairs(items: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """A list of ``(x, d)`` items -> ``(stack of x, stack of d)``."""
    return torch.stack([x for x, _ in items]), torch.stack([d for _, d in items])


def batch_plan(n: int, batch_size: int, step: int, seed: int) -> tuple[list[int], list[int]]:
    """The frames of batch ``step`` (0-based; the global batch index under DDP) and their augmentation seeds: a pure
    function of the arguments.

    The frames are consecutive positions ``step * batch_size ...`` of an endless sequence of seeded
    permutations of ``range(n)`` (one per epoch), so every frame is seen once per epoch."""
    idx, seeds = [], []
    for pos in range(step * batch_size, (step + 1) * batch_size):
        epoch, k = divmod(pos, n)
        perm = np.random.default_rng(np.random.SeedSequence([seed, epoch], spawn_key=(11,))).permutation(n)
        idx.append(int(perm[k]))
        seeds.append(int(np.random.SeedSequence([seed, pos], spawn_key=(12,)).generate_state(1)[0]))
    return idx, seeds


# --------------------------------------------------------------------------------------------------------------
# Loss


def silog_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    lam: float = 0.85,
    silog_weight: float = 1.0,
    log_l1_weight: float = 0.0,
) -> torch.Tensor:
    """SILog ``sqrt(mean(g^2) - lam mean(g)^2)`` per image (``g = log pred - log target`` over its valid pixels),
    averaged over the images with a valid pixel, times ``silog_weight``, plus ``log_l1_weight`` times the mean
    ``|g|`` over all valid pixels. ``pred`` and ``target`` are ``(B, 1, h, w)`` metres; ``valid`` defaults to
    ``target > 0``. Images without a valid pixel add nothing (a batch with none gives 0 with a gradient)."""
    if valid is None:
        valid = target > 0
    valid = valid & (target > 0)
    g = torch.where(valid, torch.log(pred.clamp_min(1e-6)) - torch.log(target.clamp_min(1e-6)), 0.0)
    n = valid.flatten(1).sum(1).float()
    has = n > 0
    total = pred.sum() * 0.0
    if silog_weight > 0:
        mean = g.flatten(1).sum(1) / n.clamp_min(1)
        mean_sq = (g**2).flatten(1).sum(1) / n.clamp_min(1)
        per_image = torch.sqrt((mean_sq - lam * mean**2).clamp_min(0) + 1e-8)
        if has.any():
            total = total + silog_weight * per_image[has].mean()
    if log_l1_weight > 0 and has.any():
        total = total + log_l1_weight * g.abs().sum() / n.sum()
    return total


# --------------------------------------------------------------------------------------------------------------
# The task


class DepthTraining(FrameSetTraining):
    """The depth network's part of a run (see the module docstring): ``Trainer(DepthTraining(cfg)).fit()``.

    Args:
        config: the run.
        frames: the training frames (default: the config's split, an evenly spaced ``max_frames`` of it);
            val_frames likewise for validation (default: ``val_frames`` of the validation split, when the run
            validates).
    """

    checkpoint_format: ClassVar[str] = DEPTH_TRAIN_FORMAT
    resume_sections: ClassVar[tuple[str, ...]] = ("net",)
    weights_name: ClassVar[str] = WEIGHTS_NAME
    old_formats: ClassVar[Mapping[str, str]] = {
        DEPTH_TRAIN_FORMAT_V1: "a checkpoint of an earlier version of train-depth: its weights still load (the "
        "synthetic-trained depth backend reads it), but a run cannot resume from it; start over (--force)"
    }

    config: DepthTrainConfig

    def __init__(
        self,
        config: DepthTrainConfig,
        frames: Sequence[FrameRef] | None = None,
        val_frames: Sequence[FrameRef] | None = None,
    ) -> None:
        super().__init__(config, frames, val_frames)
        self.imagenet: str | None = None
        self._data: DepthFrameSet | None = None

    def build_network(self, pretrained: bool) -> nn.Module:
        net = DepthNet(self.config.net)
        if pretrained and self.config.net.pretrained:
            path = net.load_imagenet()
            self.imagenet = str(path) if path is not None else None
        return net

    def make_optimizer(self, net: nn.Module) -> torch.optim.Optimizer:
        cfg = self.config
        # The decoder is the first group: its rate is the one the logs show.
        return torch.optim.Adam(
            [
                {"params": net.decoder_parameters(), "lr": cfg.lr},
                {"params": net.encoder_parameters(), "lr": cfg.lr * cfg.encoder_lr_scale},
            ],
            lr=cfg.lr,
            weight_decay=cfg.weight_decay,
        )

    def make_lr_scheduler(self, optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
        cfg = self.config
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer,
            lambda step: warmup_cosine(
                step, warmup_steps=cfg.warmup_steps, max_steps=cfg.max_steps, min_factor=cfg.lr_min / cfg.lr
            ),
        )

    # --- data ----------------------------------------------------------------------------------------------
    def frame_set(self, on_progress: Callable[[int], Any] | None = None) -> DepthFrameSet:
        """The training frames at the network size (read on first use)."""
        if self._data is None:
            self._data = DepthFrameSet(self.frames, self.config.net, on_progress, augment=self.config)
        return self._data

    def prepare(self, progress: ProgressFactory | None = None) -> None:
        if self._data is not None or progress is None:
            self.frame_set()
            return
        bar = progress(len(self.frames), 0, desc="reading frames", unit="frame")
        try:
            self.frame_set(bar.update)
        finally:
            bar.close()

    def batches(self, start_step: int, generator: torch.Generator) -> torch.utils.data.DataLoader:
        cfg, data = self.config, self.frame_set()

        def keys(g: int) -> list[tuple[int, int]]:
            return list(zip(*batch_plan(len(data), cfg.batch_size, g, cfg.seed), strict=True))

        sampler = StepBatchSampler(keys, start_step, cfg.max_steps, self.info.rank, self.info.world_size)
        # The frames are in memory and a step's augmentation is cheap: no workers.
        return step_loader(data, sampler, collate_fn=stack_pairs, num_workers=0, generator=generator)

    def batch_size(self, batch: tuple[torch.Tensor, torch.Tensor]) -> int:
        return len(batch[0])

    # --- one step ------------------------------------------------------------------------------------------
    def train_mode(self, net: nn.Module) -> None:
        net.train()
        if self.config.freeze_encoder_bn:
            for m in net.encoder.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()

    def loss(self, module: nn.Module, batch: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """SILog (+ log-L1) of ``x (B, 3, h, w)`` in [0, 1] against ``target (B, 1, h, w)`` metres."""
        cfg = self.config
        x, target = (t.to(self.device) for t in batch)
        pred = module(x)
        loss = silog_loss(
            pred, target, lam=cfg.silog_lambda, silog_weight=cfg.silog_weight, log_l1_weight=cfg.log_l1_weight
        )
        return loss, {}

    # --- evaluation and output ------------------------------------------------------------------------------
    def estimator(self, net: nn.Module) -> SyntheticTrainedDepth:
        """``net`` as a depth estimator (what the validation scores)."""
        return SyntheticTrainedDepth.from_network(net, training=self.provenance())

    def evaluate(self, net: nn.Module) -> dict[str, float | None] | None:
        """AbsRel, RMSE, the object pixels' error and the scale (:class:`DepthMetrics`) on the validation frames."""
        if not self.val_frames:
            return None
        m: DepthMetrics = evaluate_depth(self.estimator(net), self.val_frames)
        return {k: getattr(m, k) for k in ("abs_rel", "rmse_m", "object_mae_cm", "scale")}

    def provenance(self) -> dict[str, Any]:
        # The split's camera (a generated split's base camera, which its frames may each jitter: NocsFrameRef's
        # ``intrinsics``) and the range of the training frames' own focal lengths.
        first = self.frames[0]
        camera = dataclasses.asdict(getattr(first, "intrinsics", None) or first.read_intrinsics())
        fx = [f.read_intrinsics().fx for f in self.frames]
        return {
            **super().provenance(),
            "camera": camera,
            "frame_fx_px": [min(fx), max(fx)],
            "imagenet_init": self.imagenet,
        }

    def extra_state(self) -> dict[str, Any]:
        return {"imagenet_init": self.imagenet}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.imagenet = state.get("imagenet_init")

    def export(self, net: nn.Module, path: Path, provenance: Mapping[str, Any]) -> Path:
        """``depth_net.pt``: the weights, the network config and the provenance (what the estimator loads)."""
        return save_depth_weights(path, net, provenance)
