"""Training and evaluation of the ``synthetic-trained`` depth network (:mod:`~monodiff9d.perception.depth.trained`).

``monodiff9d train-depth --config configs/depth.yaml`` runs :class:`DepthTrainer` on :class:`DepthTrainConfig`:

* data: the frames of a NOCS-layout split (the project's generated scenes by default: colour + rendered depth),
  resized once to the network size and kept in memory (:class:`DepthFrameSet`; the colour with the estimator's own
  resize, the depth by nearest neighbour so no value is invented across an edge), the target depth scaled to the
  network's canonical focal length (``focal_px / f``, 1 for the generator's camera). Pixels without a depth, or
  outside ``[min_depth, max_depth]``, are masked out of the loss;
* augmentation: colour jitter (torchvision ``ColorJitter`` semantics, :func:`monodiff9d.data.augment.color_jitter`)
  and horizontal flips (the image and its depth together; the focal length is unchanged);
* loss: the scale-invariant log loss (SILog; Eigen et al. 2014, as AdaBins, DPT and ZoeDepth use it),
  ``sqrt(mean(g^2) - lambda mean(g)^2)`` with ``g = log pred - log target`` over the valid pixels of each image,
  averaged over the batch, plus ``log_l1_weight`` times the mean ``|g|`` (L1 on log depth);
* optimiser: Adam, the encoder at ``encoder_lr_scale`` times the decoder's rate, a linear warm-up then a cosine
  decay to ``lr_min`` (a pure function of the step), optional gradient-norm clipping;
* reproducibility: every batch (its frames and their augmentations) is a pure function of ``(seed, step)``, and
  the network has no dropout, so a resumed run continues the uninterrupted run's loss curve exactly (up to the
  float rounding of a different thread count);
* output in ``out_dir``: ``checkpoints/step_XXXXXXXX.pt`` and ``checkpoints/last.pt`` (resumable, written
  atomically, with the config and the provenance), ``depth_net.pt`` (the weights, what the estimator loads) at the
  end, ``train_log.csv`` and ``val_log.csv``;
* interruption: :meth:`DepthTrainer.fit` polls a :class:`~monodiff9d.training.interrupt.StopRequest` (the CLI's
  SIGINT / SIGTERM handler) at the end of each step; once set, it checkpoints that step and raises
  :class:`~monodiff9d.training.interrupt.TrainingInterrupted`, and ``--resume`` continues the same run.

:func:`evaluate_depth` scores any :class:`~monodiff9d.perception.DepthEstimator` on frames with a sensor depth:
AbsRel and RMSE over the valid pixels, and the mean absolute error of the object pixels (under the ground-truth
masks), in centimetres.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import monodiff9d
from monodiff9d.config_check import check_types
from monodiff9d.data.augment import AugmentConfig, color_jitter
from monodiff9d.data.frames import BACKGROUND_ID, DATA_ENV, FrameRef
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.io import atomic_torch_save, read_yaml_config, safe_torch_load
from monodiff9d.perception.base import DepthEstimator
from monodiff9d.perception.depth.trained import (
    DEPTH_TRAIN_FORMAT,
    DepthNet,
    DepthNetConfig,
    SyntheticTrainedDepth,
    focal_in_net_pixels,
    net_input_rgb,
    save_depth_weights,
)
from monodiff9d.provenance import git_commit
from monodiff9d.training.interrupt import StopRequest, TrainingInterrupted

__all__ = [
    "DepthFrameSet",
    "DepthMetrics",
    "DepthTrainConfig",
    "DepthTrainer",
    "batch_plan",
    "evaluate_depth",
    "load_depth_config",
    "lr_at",
    "silog_loss",
]

WEIGHTS_NAME = "depth_net.pt"


@dataclass(frozen=True)
class DepthTrainConfig:
    """Everything a depth training run needs; saved into every checkpoint.

    Attributes:
        net: the network (:class:`~monodiff9d.perception.depth.trained.DepthNetConfig`).
        data_root: the dataset root (None: ``$MONODIFF9D_DATA``); ``dataset`` / ``split`` the training frames
            (``synthetic``: the project's generated scenes); ``max_frames`` a spread-out subset (None: all).
        val_root, val_dataset, val_split, val_frames: the validation frames scored every ``val_every`` steps (a
            null root is ``data_root``; a null ``val_split`` or ``val_every`` turns validation off).
        batch_size, max_steps: images per step, steps.
        lr, lr_min, warmup_steps: the decoder's peak rate, the end of the cosine decay, the linear warm-up.
        encoder_lr_scale: the encoder's rate relative to the decoder's (a pretrained encoder learns slower).
        weight_decay, grad_clip_norm: Adam's (L2) weight decay; the global gradient-norm clip (None: off).
        silog_weight, silog_lambda, log_l1_weight: the loss (module docstring).
        color_jitter, brightness, contrast, saturation, hue: the colour jitter.
        hflip: mirror half of the images.
        freeze_encoder_bn: keep the encoder's BatchNorm statistics (the ImageNet ones) fixed; needs a pretrained
            encoder.
        out_dir, log_every, ckpt_every: output folder, CSV log period, checkpoint period (steps).
        seed: the batches, the augmentations and the initialisation.
        device: None: CUDA when available, else the CPU.
        threads: torch's CPU threads (None: torch's default).
    """

    net: DepthNetConfig = field(default_factory=DepthNetConfig)
    data_root: str | None = None
    dataset: str = "synthetic"
    split: str = "train"
    max_frames: int | None = None
    val_root: str | None = None
    val_dataset: str = "synthetic"
    val_split: str | None = "val"
    val_frames: int | None = 20
    val_every: int | None = None
    batch_size: int = 8
    max_steps: int = 600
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
    out_dir: str = "runs/depth"
    log_every: int = 20
    ckpt_every: int = 200
    seed: int = 0
    device: str | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        check_types(self, "")  # every field against its annotation, the key named (seed: x, lr: '1e-3', ...)
        for name in ("batch_size", "max_steps", "log_every", "ckpt_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("max_frames", "val_frames", "val_every", "threads"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name}: expected a positive integer or null, got {v!r}")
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
        # the same checks as the pose pipeline's colour jitter
        AugmentConfig(brightness=self.brightness, contrast=self.contrast, saturation=self.saturation, hue=self.hue)
        if self.freeze_encoder_bn and not (self.net.pretrained and self.net.encoder == "efficientnet_lite0"):
            raise ValueError(
                "freeze_encoder_bn: the encoder's BatchNorm statistics are worth keeping only when they are the "
                "ImageNet ones (net.encoder efficientnet_lite0 with net.pretrained true)"
            )

    def augment_config(self) -> AugmentConfig:
        return AugmentConfig(
            brightness=self.brightness, contrast=self.contrast, saturation=self.saturation, hue=self.hue
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> DepthTrainConfig:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown top-level key(s) {unknown}; expected some of {sorted(known)}")
        try:
            net = DepthNetConfig.from_dict(dict(d.pop("net", {}) or {}), source="net")
            return cls(net=net, **d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from e

    def replace(self, **changes: Any) -> DepthTrainConfig:
        return dataclasses.replace(self, **changes)

    def resolved(self, environ: Mapping[str, str] | None = None) -> DepthTrainConfig:
        """A copy with a null ``data_root`` taken from ``$MONODIFF9D_DATA`` and a null ``val_root`` from
        ``data_root``."""
        env = (os.environ if environ is None else environ).get(DATA_ENV) or None
        root = self.data_root if self.data_root is not None else env
        return self.replace(data_root=root, val_root=self.val_root if self.val_root is not None else root)


def load_depth_config(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> DepthTrainConfig:
    """Read a YAML depth-training config; ``overrides`` (dotted keys, e.g. ``{'net.encoder': 'tiny_cnn'}``) win."""
    d = read_yaml_config(path, overrides, "YAML depth-training config")
    return DepthTrainConfig.from_dict(d, source=str(path))


# --------------------------------------------------------------------------------------------------------------
# Data


def spread_indices(n: int, k: int | None) -> list[int]:
    """``k`` indices of ``range(n)`` spread evenly over it (all when ``k`` is None or >= n)."""
    if k is None or k >= n:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, k).round()})


def nearest_resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` -> ``(h, w)`` by nearest neighbour of the pixel centres (no value is blended across an edge)."""
    H, W = depth.shape
    h, w = size
    rows = np.minimum(((np.arange(h) + 0.5) * (H / h)).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * (W / w)).astype(np.int64), W - 1)
    return np.ascontiguousarray(depth[rows[:, None], cols[None, :]])


class DepthFrameSet:
    """Frames at the network size, in memory: ``rgb (N, h, w, 3) uint8`` and ``depth (N, h, w) float32``, the
    target in metres for the network's canonical focal length (0 = no target).

    Args:
        frames: frames with a colour image and a sensor depth.
        net: the network config (size, focal length, depth range).
        on_progress: called with 1 per frame read.
    """

    def __init__(
        self, frames: Sequence[FrameRef], net: DepthNetConfig, on_progress: Callable[[int], Any] | None = None
    ) -> None:
        if not frames:
            raise ValueError("DepthFrameSet: no frames")
        size = net.input_size
        n = len(frames)
        self.rgb = np.empty((n, *size, 3), np.uint8)
        self.depth = np.empty((n, *size), np.float32)
        self.keys = [f.key for f in frames]
        cams = []
        for i, ref in enumerate(frames):
            rgb = ref.read_color()
            depth = ref.read_sensor_depth()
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

    def batch(
        self, indices: Sequence[int], seeds: Sequence[int], cfg: DepthTrainConfig | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, h, w)`` RGB in [0, 1] and ``(B, 1, h, w)`` target depth of the frames ``indices``, each
        augmented with its own seed (``cfg`` None: no augmentation)."""
        rgbs, depths = [], []
        aug = cfg.augment_config() if cfg is not None and cfg.color_jitter else None
        for i, s in zip(indices, seeds, strict=True):
            rgb, depth = self.rgb[i], self.depth[i]
            if cfg is not None:
                flip_rng, color_rng = (np.random.default_rng(c) for c in np.random.SeedSequence(int(s)).spawn(2))
                if cfg.hflip and flip_rng.random() < 0.5:
                    rgb, depth = rgb[:, ::-1], depth[:, ::-1]
                if aug is not None:
                    rgb = color_jitter(np.ascontiguousarray(rgb), color_rng, aug)
            rgbs.append(np.ascontiguousarray(rgb))
            depths.append(np.ascontiguousarray(depth))
        x = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float().div_(255.0)
        d = torch.from_numpy(np.stack(depths))[:, None]
        return x.contiguous(), d


def batch_plan(n: int, batch_size: int, step: int, seed: int) -> tuple[list[int], list[int]]:
    """The frames of step ``step`` (0-based) and their augmentation seeds: a pure function of the arguments.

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
# Loss and schedule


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


def lr_at(step: int, cfg: DepthTrainConfig) -> float:
    """The decoder's learning rate at ``step`` (0-based): linear warm-up to ``lr`` over ``warmup_steps``, then a
    cosine decay to ``lr_min`` at ``max_steps``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(1, cfg.max_steps - cfg.warmup_steps)
    t = min(1.0, (step - cfg.warmup_steps) / span)
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1 + math.cos(math.pi * t))


# --------------------------------------------------------------------------------------------------------------
# Evaluation


@dataclass(frozen=True)
class DepthMetrics:
    """The error of a depth estimate against the sensor depth.

    Attributes:
        frames: frames scored; pixels: valid pixels (sensor depth > 0 where the estimate is > 0 too);
            object_pixels: those under a ground-truth instance mask.
        abs_rel: mean over frames of each frame's mean ``|d - g| / g``.
        rmse_m: mean over frames of each frame's ``sqrt(mean (d - g)^2)``, metres.
        object_mae_cm: mean ``|d - g|`` over all object pixels, centimetres (None: no object pixel).
        scale: median over frames of each frame's ``median(d / g)`` (1: right on average; > 1: too far).
    """

    frames: int
    pixels: int
    object_pixels: int
    abs_rel: float
    rmse_m: float
    object_mae_cm: float | None
    scale: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def format(self) -> str:
        obj = f"{self.object_mae_cm:.1f} cm" if self.object_mae_cm is not None else "n/a"
        return (
            f"{self.frames} frames: AbsRel {self.abs_rel:.3f}, RMSE {self.rmse_m:.3f} m, object-pixel mean "
            f"|error| {obj}, scale {self.scale:.3f}"
        )


def evaluate_depth(
    estimator: DepthEstimator | Callable[[np.ndarray, Any], np.ndarray],
    frames: Sequence[FrameRef],
    *,
    on_progress: Callable[[int], Any] | None = None,
) -> DepthMetrics:
    """Score ``estimator`` (image, intrinsics -> metres) on ``frames`` against their sensor depth, at the images'
    own resolution (see :class:`DepthMetrics`). Object pixels are those of the frame's instance map (ids other
    than the background's 255).

    Raises:
        ValueError: no frame had a valid pixel.
    """
    rels, rmses, ratios, obj_err = [], [], [], []
    pixels = 0
    for ref in frames:
        rgb = ref.read_color()
        gt = ref.read_sensor_depth().astype(np.float64)
        est = np.asarray(estimator(rgb, ref.read_intrinsics()), dtype=np.float64)
        if est.shape != gt.shape:
            raise ValueError(f"{ref.key}: the estimate is {est.shape} but the sensor depth is {gt.shape}")
        valid = (gt > 0) & np.isfinite(gt) & (est > 0) & np.isfinite(est)
        if valid.any():
            d, g = est[valid], gt[valid]
            rels.append(float(np.mean(np.abs(d - g) / g)))
            rmses.append(float(np.sqrt(np.mean((d - g) ** 2))))
            ratios.append(float(np.median(d / g)))
            pixels += int(valid.sum())
            objects = valid & (ref.read_instance_map() != BACKGROUND_ID)
            if objects.any():
                obj_err.append(np.abs(est[objects] - gt[objects]))
        if on_progress is not None:
            on_progress(1)
    if not rels:
        raise ValueError(f"evaluate_depth: no pixel with both depths in {len(frames)} frames")
    e = np.concatenate(obj_err) if obj_err else np.zeros(0)
    return DepthMetrics(
        frames=len(rels),
        pixels=pixels,
        object_pixels=int(e.size),
        abs_rel=float(np.mean(rels)),
        rmse_m=float(np.mean(rmses)),
        object_mae_cm=float(e.mean() * 100) if e.size else None,
        scale=float(np.median(ratios)),
    )


# --------------------------------------------------------------------------------------------------------------
# The trainer


@dataclass
class DepthStepLog:
    step: int
    loss: float
    lr: float
    images_per_s: float


class DepthTrainer:
    """Runs :class:`DepthTrainConfig` (see the module docstring); call :meth:`fit`.

    Args:
        config: the run.
        resume: a training checkpoint to continue from (None: start fresh).
        progress: a factory ``(total, initial) -> progress bar`` (the CLI passes tqdm); None: silent.
        frames: the training frames (default: the config's split); val_frames likewise for validation.
    """

    def __init__(
        self,
        config: DepthTrainConfig,
        resume: str | os.PathLike[str] | None = None,
        progress: Callable[[int, int], Any] | None = None,
        frames: Sequence[FrameRef] | None = None,
        val_frames: Sequence[FrameRef] | None = None,
    ) -> None:
        self.cfg = cfg = config.resolved()
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.device = torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.out_dir = Path(cfg.out_dir)
        self.progress = progress
        if frames is None:
            frames = nocs_frames(cfg.data_root, cfg.dataset, cfg.split)
        self.frames = [frames[i] for i in spread_indices(len(frames), cfg.max_frames)]
        if val_frames is None and cfg.val_split is not None and cfg.val_every is not None:
            val_frames = nocs_frames(cfg.val_root, cfg.val_dataset, cfg.val_split)
        self.val_frames = (
            [val_frames[i] for i in spread_indices(len(val_frames), cfg.val_frames)] if val_frames else None
        )
        torch.manual_seed(cfg.seed)
        self.net = DepthNet(cfg.net).to(self.device)
        self.imagenet: str | None = None
        self.optimizer = torch.optim.Adam(
            [
                {"params": self.net.encoder_parameters(), "lr_scale": cfg.encoder_lr_scale},
                {"params": self.net.decoder_parameters(), "lr_scale": 1.0},
            ],
            lr=cfg.lr,
            weight_decay=cfg.weight_decay,
        )
        self.step = 0
        self.train_seconds = 0.0
        self.git_commit = git_commit()
        if resume is not None:
            self._resume(Path(resume))
        elif cfg.net.pretrained:
            path = self.net.load_imagenet()
            self.imagenet = str(path) if path is not None else None
        self._data: DepthFrameSet | None = None

    # --- state ---------------------------------------------------------------------------------
    def provenance(self) -> dict[str, Any]:
        """Where the weights come from (stored in every checkpoint and shown in the estimator's metadata)."""
        cam = self.frames[0].read_intrinsics()
        return {
            "git_commit": self.git_commit,
            "version": monodiff9d.__version__,
            "data_root": str(Path(self.cfg.data_root).resolve()) if self.cfg.data_root else None,
            "dataset": self.cfg.dataset,
            "split": self.cfg.split,
            "frames": len(self.frames),
            "camera": dataclasses.asdict(cam),
            "seed": self.cfg.seed,
            "steps": self.step,
            "max_steps": self.cfg.max_steps,
            "batch_size": self.cfg.batch_size,
            "imagenet_init": self.imagenet,
            "train_seconds": round(self.train_seconds, 1),
            "device": str(self.device),
            "train_config": self.cfg.to_dict(),
        }

    def _resume(self, path: Path) -> None:
        ck = safe_torch_load(path)
        if not isinstance(ck, Mapping) or ck.get("format") != DEPTH_TRAIN_FORMAT:
            raise ValueError(f"{path}: not a depth training checkpoint (expected format {DEPTH_TRAIN_FORMAT!r})")
        if ck.get("config") != self.cfg.net.to_dict():
            raise ValueError(f"{path}: the checkpoint's network config differs from this run's net config")
        try:
            self.net.load_state_dict(ck["model"], strict=True)
            self.optimizer.load_state_dict(ck["optimizer"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: could not restore the network / optimiser ({e})") from e
        self.step = int(ck["step"])
        training = ck.get("training") or {}
        self.imagenet = training.get("imagenet_init")
        self.train_seconds = float(training.get("train_seconds", 0.0))

    def save(self, name: str | None = None) -> Path:
        """Write ``checkpoints/step_XXXXXXXX.pt`` (or ``name``) and ``checkpoints/last.pt``."""
        obj = {
            "format": DEPTH_TRAIN_FORMAT,
            "version": monodiff9d.__version__,
            "step": self.step,
            "model": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "config": self.cfg.net.to_dict(),
            "training": self.provenance(),
        }
        ck_dir = self.out_dir / "checkpoints"
        ck_dir.mkdir(parents=True, exist_ok=True)
        path = atomic_torch_save(obj, ck_dir / (name or f"step_{self.step:08d}.pt"))
        atomic_torch_save(obj, ck_dir / "last.pt")
        return path

    def export(self, path: str | os.PathLike[str] | None = None) -> Path:
        """Write the weights file the estimator loads (default ``out_dir/depth_net.pt``)."""
        return save_depth_weights(path or self.out_dir / WEIGHTS_NAME, self.net, self.provenance())

    def estimator(self) -> SyntheticTrainedDepth:
        """The current network as a depth estimator."""
        return SyntheticTrainedDepth.from_network(self.net, training=self.provenance())

    # --- one step --------------------------------------------------------------------------------
    def data(self, on_progress: Callable[[int], Any] | None = None) -> DepthFrameSet:
        """The training frames at the network size (read on first use)."""
        if self._data is None:
            self._data = DepthFrameSet(self.frames, self.cfg.net, on_progress)
        return self._data

    def _set_lr(self, step: int) -> float:
        lr = lr_at(step, self.cfg)
        for g in self.optimizer.param_groups:
            g["lr"] = lr * g["lr_scale"]
        return lr

    def _train_mode(self) -> None:
        self.net.train()
        if self.cfg.freeze_encoder_bn:
            for m in self.net.encoder.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()

    def train_step(self, x: torch.Tensor, target: torch.Tensor) -> float:
        """One optimisation step on ``x (B, 3, h, w)`` in [0, 1] and ``target (B, 1, h, w)`` metres."""
        cfg = self.cfg
        self._train_mode()
        lr = self._set_lr(self.step)
        x, target = x.to(self.device), target.to(self.device)
        pred = self.net(x)
        loss = silog_loss(
            pred, target, lam=cfg.silog_lambda, silog_weight=cfg.silog_weight, log_l1_weight=cfg.log_l1_weight
        )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.grad_clip_norm)
        self.optimizer.step()
        self.step += 1
        self.last_lr = lr
        return float(loss.detach())

    def evaluate(self) -> DepthMetrics | None:
        """The current network on the validation frames (None when there are none)."""
        if not self.val_frames:
            return None
        return evaluate_depth(self.estimator(), self.val_frames)

    # --- loop ------------------------------------------------------------------------------------
    def fit(
        self, on_data_progress: Callable[[int], Any] | None = None, stop: StopRequest | None = None
    ) -> list[DepthStepLog]:
        """Train until ``max_steps``; checkpoints, logs and ``depth_net.pt`` in ``out_dir``; returns the step logs.

        ``on_data_progress(n)`` is called while the frames are read (the CLI's progress bar). ``stop`` is polled
        at the end of each step: once set, the step is checkpointed and
        :class:`~monodiff9d.training.interrupt.TrainingInterrupted` raised."""
        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        data = self.data(on_data_progress)
        log = _CsvLog(self.out_dir / "train_log.csv", ["step", "loss", "lr", "images_per_s"], self.step)
        val_log = None
        bar = self.progress(cfg.max_steps, self.step) if self.progress else None
        logs: list[DepthStepLog] = []
        try:
            while self.step < cfg.max_steps:
                t0 = time.perf_counter()
                idx, seeds = batch_plan(len(data), cfg.batch_size, self.step, cfg.seed)
                x, target = data.batch(idx, seeds, cfg)
                loss = self.train_step(x, target)
                if not math.isfinite(loss):
                    raise FloatingPointError(f"loss is {loss} at step {self.step}; stopping (lower lr?)")
                dt = time.perf_counter() - t0
                self.train_seconds += dt
                rate = len(idx) / max(dt, 1e-9)
                logs.append(DepthStepLog(self.step, loss, self.last_lr, rate))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4f}", lr=f"{self.last_lr:.2e}", img_s=f"{rate:.1f}")
                if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                    log.write([self.step, f"{loss:.6f}", f"{self.last_lr:.6e}", f"{rate:.2f}"])
                saved = self.step % cfg.ckpt_every == 0 or self.step == cfg.max_steps
                if saved:
                    self.save()
                if cfg.val_every and (self.step % cfg.val_every == 0 or self.step == cfg.max_steps):
                    m = self.evaluate()
                    if m is not None:
                        if val_log is None:
                            val_log = _CsvLog(self.out_dir / "val_log.csv", ["step", *_VAL_FIELDS], self.step)
                        val_log.write([self.step, *(_fmt(getattr(m, k)) for k in _VAL_FIELDS)])
                if stop is not None and stop.signum is not None and self.step < cfg.max_steps:
                    path = self.out_dir / "checkpoints" / f"step_{self.step:08d}.pt"
                    if not saved:
                        path = self.save()
                    raise TrainingInterrupted(self.step, path, stop.signum)
            self.export()
        finally:
            if bar is not None:
                bar.close()
            log.close()
            if val_log is not None:
                val_log.close()
        return logs


_VAL_FIELDS = ("abs_rel", "rmse_m", "object_mae_cm", "scale")


def _fmt(v: float | None) -> str:
    return "" if v is None else f"{v:.6f}"


class _CsvLog:
    """Append-only CSV (header written once, flushed per row); on resume the rows past the checkpoint are dropped."""

    def __init__(self, path: Path, header: list[str], keep_until: int) -> None:
        if path.exists():
            rows = list(csv.reader(path.open(newline="")))
            kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= keep_until]
            with path.open("w", newline="") as f:
                csv.writer(f).writerows(kept)
        new = not path.exists() or path.stat().st_size == 0
        self.f = path.open("a", newline="")
        self.w = csv.writer(self.f)
        if new:
            self.w.writerow(header)
            self.f.flush()

    def write(self, row: list[Any]) -> None:
        self.w.writerow(row)
        self.f.flush()

    def close(self) -> None:
        self.f.close()
