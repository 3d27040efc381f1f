"""Training the ``synthetic-trained`` Mask R-CNN (:mod:`~monodiff9d.perception.segment.trained`) on
generated scenes: ``monodiff9d train-segmenter --config configs/segmenter.yaml``.

* :class:`SegmenterTrainConfig`: the run (a frozen dataclass, read from YAML by :func:`load_segmenter_config`
  with dotted ``--set`` overrides, like :mod:`monodiff9d.training.config`).
* :func:`instance_targets` / :func:`frame_targets`: a NOCS-layout frame (colour PNG, instance-id mask
  PNG, ``_label.pkl`` class ids) -> torchvision detection targets (``boxes`` float ``(x1, y1, x2, y2)``
  with the mask's pixel extent, ``labels`` = NOCS ids, ``masks`` ``(N, H, W)`` uint8); instances with
  fewer than ``min_mask_pixels`` visible pixels are skipped.
* :class:`SegmentationDataset`: sample ``i`` of the run (a pure function of the seed and ``i``: the
  frame from a seeded per-epoch permutation, then a seeded horizontal flip and colour jitter).
* :class:`SegmenterTrainer`: SGD (or AdamW), linear warmup then cosine / step decay, gradient
  clipping; atomic checkpoints ``out_dir/checkpoints/{step_XXXXXXXX,last}.pt`` (model, optimiser,
  scheduler, RNG, config, provenance) and ``out_dir/segmenter.pt`` (the weights the segmenter
  loads); an exact ``resume``; ``train_log.csv`` and, with a validation split, ``val_log.csv``
  (mask AP50 / recall50, :mod:`~monodiff9d.perception.segment.evaluate`).

Reproducibility: the data draws depend on (seed, sample index) only, the global torch RNG (the RPN
and RoI samplers draw from it) is checkpointed, so a resumed run continues the same loss curve.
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
from monodiff9d.data.frames import DATA_ENV, FrameRef
from monodiff9d.data.nocs import NocsFrameRef, nocs_frames, split_model_extents
from monodiff9d.io import atomic_torch_save, read_yaml_config, safe_torch_load
from monodiff9d.perception.segment.evaluate import MaskEvaluation, evaluate_segmenter
from monodiff9d.perception.segment.trained import (
    NUM_CLASSES,
    TRAIN_FORMAT,
    SegmenterNetConfig,
    build_segmenter_net,
    predict_instances,
    save_segmenter_weights,
)
from monodiff9d.provenance import git_commit
from monodiff9d.training.interrupt import StopRequest, TrainingInterrupted, ignore_sigint_in_worker

__all__ = [
    "SegmentationDataset",
    "SegmenterTrainConfig",
    "SegmenterTrainer",
    "augment_sample",
    "collate_detection",
    "frame_targets",
    "instance_targets",
    "load_segmenter_config",
]

OPTIMIZERS = ("sgd", "adamw")
LR_SCHEDULES = ("cosine", "step", "constant")


@dataclass(frozen=True)
class SegmenterTrainConfig:
    """A segmenter training run; saved in every checkpoint (as plain dicts).

    Data: ``dataset`` / ``split`` under ``data_root`` (None: ``$MONODIFF9D_DATA``), the project's
    generated scenes by default (``monodiff9d synth``). Validation (mask AP50 / recall50 against the
    ground-truth masks) on ``val_frames`` frames of ``val_split`` every ``val_every`` steps and at
    the end; ``val_dataset`` None: none.

    Augmentation: horizontal flip with probability ``flip_probability`` (masks and boxes flipped
    with the image); colour jitter: brightness, contrast and saturation factors drawn uniformly in
    ``[1 - color_jitter, 1 + color_jitter]``; ``train_min_sizes``: the detector's short side drawn
    per batch from these sizes (torchvision's multi-scale training; None: ``net.min_size``).

    Optimisation: ``optimizer`` ``sgd`` (momentum) or ``adamw``, peak ``lr``, linear warmup from
    ``warmup_factor * lr`` over ``warmup_steps``, then ``cosine`` decay to ``min_lr_factor * lr`` at
    ``max_steps``, ``step`` decay by ``lr_gamma`` at each of ``lr_milestones``, or ``constant``;
    global gradient-norm clipping at ``grad_clip_norm`` (None: off). ``threads``: the process's
    torch threads (``torch.set_num_threads``; on a CPU shared with other jobs one thread per core
    left free avoids the OpenMP barrier stalls of oversubscription). The backbone starts from
    ``backbone_init``: ``"imagenet"`` (the packaged EfficientNet-Lite0 weights), a Lite0 weights
    file, or None (random).
    """

    net: SegmenterNetConfig = field(default_factory=SegmenterNetConfig)
    data_root: str | None = None
    dataset: str = "synthetic"
    split: str = "train"
    val_root: str | None = None  # None: data_root
    val_dataset: str | None = "synthetic"  # None: no validation
    val_split: str = "val"
    val_frames: int | None = 40  # None: every frame of the split
    val_every: int | None = None  # None: at the end only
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
    max_steps: int = 800
    log_every: int = 10
    ckpt_every: int = 200
    seed: int = 0
    device: str | None = None  # None: CUDA when available, else the CPU
    threads: int | None = None  # torch.set_num_threads for the run; None: torch's default
    out_dir: str = "runs/segmenter"

    def __post_init__(self) -> None:
        for name in ("train_min_sizes", "lr_milestones"):
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
        check_types(self, "")  # every field against its annotation, the key named (2.5 is not an integer)
        for name in ("batch_size", "max_steps", "log_every", "ckpt_every", "min_mask_pixels"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            raise ValueError(f"threads: expected a positive integer or null, got {self.threads!r}")
        if self.num_workers < 0 or self.warmup_steps < 0 or self.seed < 0:
            raise ValueError("num_workers, warmup_steps and seed: expected non-negative integers")
        for name in ("val_frames", "val_every"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"{name}: expected a positive integer or null, got {v!r}")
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

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> SegmenterTrainConfig:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; expected some of {sorted(known)}")
        try:
            net = SegmenterNetConfig.from_dict(d.pop("net", None) or {})
            return cls(net=net, **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from e

    def replace(self, **changes: Any) -> SegmenterTrainConfig:
        return dataclasses.replace(self, **changes)

    def resolved(self, environ: Mapping[str, str] | None = None) -> SegmenterTrainConfig:
        """A copy with a null ``data_root`` taken from ``$MONODIFF9D_DATA`` and a null ``val_root``
        from ``data_root``; roots made absolute (so checkpoints record the folders used)."""
        env = (os.environ if environ is None else environ).get(DATA_ENV) or None
        root = self.data_root if self.data_root is not None else env
        val = self.val_root if self.val_root is not None else root
        absolute = lambda p: None if p is None else str(Path(p).expanduser().resolve())  # noqa: E731
        return self.replace(data_root=absolute(root), val_root=absolute(val))


def load_segmenter_config(
    path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None
) -> SegmenterTrainConfig:
    """Read a YAML segmenter config; ``overrides`` (dotted keys, e.g. ``{'net.min_size': 256}``) win."""
    d = read_yaml_config(path, overrides, "YAML segmenter training config")
    return SegmenterTrainConfig.from_dict(d, source=str(path))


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


class _SampleRange(torch.utils.data.Sampler[int]):
    def __init__(self, start: int, stop: int) -> None:
        self.start, self.stop = start, stop

    def __iter__(self):
        return iter(range(self.start, self.stop))

    def __len__(self) -> int:
        return self.stop - self.start


# ---------------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SegmenterStepLog:
    step: int
    loss: float
    losses: dict[str, float]
    lr: float
    seconds: float


LOSS_KEYS = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")


class SegmenterTrainer:
    """Runs a :class:`SegmenterTrainConfig`; call :meth:`fit`.

    Args:
        config: the run.
        resume: a training checkpoint of this run to continue from (its net config must match).
        progress: a factory ``(total, initial) -> progress bar`` (the CLI passes tqdm); None: silent.
    """

    def __init__(
        self,
        config: SegmenterTrainConfig,
        resume: str | os.PathLike[str] | None = None,
        progress: Callable[[int, int], Any] | None = None,
    ) -> None:
        self.cfg = config.resolved()
        cfg = self.cfg
        if cfg.data_root is None:
            raise ValueError(f"data_root: no training data; set data_root (or ${DATA_ENV})")
        if cfg.device is None:
            self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        else:
            self.device = torch.device(cfg.device)
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.out_dir = Path(cfg.out_dir)
        self.progress = progress
        self.frames = nocs_frames(cfg.data_root, cfg.dataset, cfg.split)
        self.model_extents = split_model_extents(cfg.data_root, cfg.dataset, cfg.split, missing_ok=True)
        torch.manual_seed(cfg.seed)
        self.model = build_segmenter_net(cfg.net, None if resume is not None else cfg.backbone_init).to(self.device)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        if cfg.optimizer == "sgd":
            self.optimizer: torch.optim.Optimizer = torch.optim.SGD(
                self.params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay
            )
        else:
            self.optimizer = torch.optim.AdamW(self.params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self.lr_factor)
        self.step = 0
        if resume is not None:
            self._resume(resume)

    # --- schedule and provenance -------------------------------------------------------------------
    def lr_factor(self, step: int) -> float:
        """The LR multiplier at ``step`` (warmup, then the configured decay)."""
        c = self.cfg
        if step < c.warmup_steps:
            a = step / c.warmup_steps
            return c.warmup_factor * (1.0 - a) + a
        if c.lr_schedule == "step":
            return c.lr_gamma ** sum(step >= m for m in c.lr_milestones)
        if c.lr_schedule == "cosine":
            span = max(c.max_steps - c.warmup_steps, 1)
            t = min((step - c.warmup_steps) / span, 1.0)
            return c.min_lr_factor + (1.0 - c.min_lr_factor) * 0.5 * (1.0 + math.cos(math.pi * t))
        return 1.0

    def provenance(self) -> dict[str, Any]:
        """Where the weights come from: code, data, seed, steps."""
        import torchvision

        return {
            "git_commit": git_commit(),
            "monodiff9d_version": monodiff9d.__version__,
            "torch": str(torch.__version__),
            "torchvision": str(torchvision.__version__),
            "data_root": self.cfg.data_root,
            "dataset": self.cfg.dataset,
            "split": self.cfg.split,
            "frames": len(self.frames),
            "seed": self.cfg.seed,
            "steps": self.step,
            "max_steps": self.cfg.max_steps,
            "batch_size": self.cfg.batch_size,
            "backbone_init": self.cfg.backbone_init,
            "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }

    # --- state ------------------------------------------------------------------------------------
    def _resume(self, path: str | os.PathLike[str]) -> None:
        ck = safe_torch_load(path)
        if not isinstance(ck, Mapping) or ck.get("format") != TRAIN_FORMAT:
            raise ValueError(f"{path}: not a segmenter training checkpoint (expected format {TRAIN_FORMAT!r})")
        saved = ck.get("config", {}).get("net")
        if saved != self.cfg.net.to_dict():
            raise ValueError(f"{path}: the checkpoint's net config differs from this run's")
        try:
            self.model.load_state_dict(ck["model"])
            self.optimizer.load_state_dict(ck["optimizer"])
            self.scheduler.load_state_dict(ck["scheduler"])
        except (KeyError, RuntimeError, ValueError) as e:
            raise ValueError(f"{path}: cannot resume from it ({type(e).__name__}: {e})") from None
        self.step = int(ck["step"])
        torch.set_rng_state(ck["rng"]["torch"].to(device="cpu", dtype=torch.uint8))
        if "cuda" in ck["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.to(device="cpu", dtype=torch.uint8) for s in ck["rng"]["cuda"]])

    def save(self) -> Path:
        """Write ``checkpoints/step_XXXXXXXX.pt``, ``checkpoints/last.pt`` and ``segmenter.pt``."""
        rng: dict[str, Any] = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        prov = self.provenance()
        obj = {
            "format": TRAIN_FORMAT,
            "version": monodiff9d.__version__,
            "step": self.step,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "config": self.cfg.to_dict(),
            "rng": rng,
            "provenance": prov,
        }
        ck_dir = self.out_dir / "checkpoints"
        path = atomic_torch_save(obj, ck_dir / f"step_{self.step:08d}.pt")
        atomic_torch_save(obj, ck_dir / "last.pt")
        save_segmenter_weights(self.out_dir / "segmenter.pt", self.model, self.cfg.net, prov, self.step)
        return path

    # --- one step ---------------------------------------------------------------------------------
    def train_step(self, images: Sequence[torch.Tensor], targets: Sequence[Mapping[str, torch.Tensor]]) -> dict:
        """One optimisation step on uint8 ``(3, H, W)`` images and their targets; returns the losses."""
        self.model.train()
        if self.cfg.train_min_sizes is not None:
            self.model.transform.min_size = self.cfg.train_min_sizes
        ims = [im.to(self.device).float().div_(255.0) for im in images]
        tgs = [{k: v.to(self.device) for k, v in t.items()} for t in targets]
        try:
            losses = self.model(ims, tgs)
        finally:
            self.model.transform.min_size = (self.cfg.net.min_size,)
        loss = sum(losses.values())
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip_norm)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        out = {k: float(v.detach()) for k, v in losses.items()}
        out["loss"] = float(loss.detach())
        return out

    # --- data and evaluation ----------------------------------------------------------------------
    def dataset(self) -> SegmentationDataset:
        c = self.cfg
        return SegmentationDataset(
            self.frames,
            seed=c.seed,
            min_mask_pixels=c.min_mask_pixels,
            flip_probability=c.flip_probability,
            color_jitter=c.color_jitter,
            model_extents=self.model_extents,
        )

    def _loader(self) -> torch.utils.data.DataLoader:
        B, nw = self.cfg.batch_size, self.cfg.num_workers
        return torch.utils.data.DataLoader(
            self.dataset(),
            batch_size=B,
            sampler=_SampleRange(self.step * B, self.cfg.max_steps * B),
            collate_fn=collate_detection,
            num_workers=nw,
            # its own generator: a loader drawing its worker seed from the global RNG would shift the
            # RPN / RoI samplers' draws between a resumed run and an uninterrupted one
            generator=torch.Generator().manual_seed(self.cfg.seed),
            # a Ctrl-C reaches the workers too; the main process stops at a step boundary and shuts them down
            **(
                {"prefetch_factor": 2, "persistent_workers": False, "worker_init_fn": ignore_sigint_in_worker}
                if nw > 0
                else {}
            ),
        )

    def val_frames(self) -> list[FrameRef]:
        """The validation frames: ``val_frames`` evenly spaced over the split (all if null), or none."""
        c = self.cfg
        if c.val_dataset is None or c.val_root is None:
            return []
        frames = nocs_frames(c.val_root, c.val_dataset, c.val_split)
        if c.val_frames is None or c.val_frames >= len(frames):
            return frames
        return [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, c.val_frames).round().astype(int))]

    def evaluate(self, frames: Sequence[FrameRef] | None = None, recall_score_threshold: float = 0.5) -> MaskEvaluation:
        """Mask AP50 (every detection above ``net.box_score_thresh``) and recall50 (detections with
        score >= ``recall_score_threshold``) of the current weights on ``frames`` (default: the
        validation frames)."""
        frames = self.val_frames() if frames is None else list(frames)
        extents = None
        if frames and isinstance(frames[0], NocsFrameRef):
            f0 = frames[0]
            extents = split_model_extents(f0.root, f0.dataset, f0.split, missing_ok=True)

        def segment(rgb: np.ndarray):
            return predict_instances(self.model, [rgb], 0.5, self.device)[0]

        return evaluate_segmenter(segment, frames, model_extents=extents, recall_score_threshold=recall_score_threshold)

    # --- loop -------------------------------------------------------------------------------------
    def fit(self, stop: StopRequest | None = None) -> list[SegmenterStepLog]:
        """Train until ``max_steps``; ``train_log.csv`` (and ``val_log.csv``) in ``out_dir``; returns the step logs.

        ``stop`` (the CLI's SIGINT / SIGTERM handler, :func:`~monodiff9d.training.interrupt.stop_on_signals`) is
        polled at the end of each step: once set, the step is checkpointed and
        :class:`~monodiff9d.training.interrupt.TrainingInterrupted` raised; ``--resume`` continues the same run."""
        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log = _CsvLog(self.out_dir / "train_log.csv", ["step", "loss", *LOSS_KEYS, "lr", "seconds"], self.step)
        val_log = None
        has_val = cfg.val_dataset is not None
        bar = self.progress(cfg.max_steps, self.step) if self.progress else None
        logs: list[SegmenterStepLog] = []
        try:
            t0 = time.perf_counter()
            for images, targets in self._loader():
                lr = self.scheduler.get_last_lr()[0]
                losses = self.train_step(images, targets)
                loss = losses.pop("loss")
                if not math.isfinite(loss):
                    raise FloatingPointError(f"loss is {loss} at step {self.step}; stopping (lower lr?)")
                now = time.perf_counter()
                logs.append(SegmenterStepLog(self.step, loss, losses, lr, now - t0))
                t0 = now
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.3f}", mask=f"{losses.get('loss_mask', 0):.3f}", lr=f"{lr:.2e}")
                if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                    row = [self.step, f"{loss:.6f}", *(f"{losses.get(k, 0.0):.6f}" for k in LOSS_KEYS)]
                    log.write([*row, f"{lr:.6e}", f"{logs[-1].seconds:.3f}"])
                saved = self.step % cfg.ckpt_every == 0 or self.step == cfg.max_steps
                if saved:
                    self.save()
                at_val = cfg.val_every is not None and self.step % cfg.val_every == 0
                if has_val and (at_val or self.step == cfg.max_steps):
                    result = self.evaluate()
                    if val_log is None:
                        val_log = _CsvLog(
                            self.out_dir / "val_log.csv", ["step", "mask_ap50", "recall50", "frames"], self.step
                        )
                    val_log.write([self.step, f"{result.ap50:.6f}", f"{result.recall50:.6f}", result.images])
                    t0 = time.perf_counter()
                if stop is not None and stop.signum is not None and self.step < cfg.max_steps:
                    path = self.out_dir / "checkpoints" / f"step_{self.step:08d}.pt"
                    if not saved:
                        path = self.save()
                    raise TrainingInterrupted(self.step, path, stop.signum)
        finally:
            if bar is not None:
                bar.close()
        return logs


class _CsvLog:
    """Append-only CSV (header written once); on resume, rows past the checkpoint are dropped."""

    def __init__(self, path: Path, header: list[str], keep_until: int) -> None:
        if path.exists():
            rows = list(csv.reader(path.open(newline="")))
            kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= keep_until]
            with path.open("w", newline="") as f:
                csv.writer(f).writerows(kept)
        new = not path.exists() or path.stat().st_size == 0
        self.path = path
        if new:
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(header)

    def write(self, row: list[Any]) -> None:
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow(row)
