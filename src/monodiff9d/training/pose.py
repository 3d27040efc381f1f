"""Training the pose network (the DDPM epsilon objective, paper Sec. III-D) through the harness.

:class:`PoseTraining` is what the pose network brings to :class:`~monodiff9d.training.loop.Trainer` (the loop, logs,
checkpoints, exact resume, signals and DDP are the harness's). One step: a mixed batch (synthetic + real objects)
whose draws are a pure function of (seed, step, rank); the conditions encoded; the pose labels noised with the DDPM
forward process ``x_t = sqrt(a_t) x_0 + sqrt(1 - a_t) eps`` (``t`` uniform in [0, T)), with noise and timesteps from
the run's own ``torch.Generator`` (checkpointed per rank); ``eps`` predicted and the configured noise loss
minimised; Adam with the cyclic learning rate. The "w/o diffusion" twin regresses ``x_0`` directly with the same
loss form. Validation samples poses for held-out frames through the inference pipeline
(:mod:`~monodiff9d.training.validate`) and scores them with the NOCS evaluator. The finished run writes
``out_dir/model.pt``, what :meth:`monodiff9d.pipeline.MonoDiff9DPipeline.from_pretrained` and ``predict`` load.

The config, :class:`PoseTrainConfig`, names the network and diffusion presets with field overrides, the data, the
optimiser and the schedule::

    model: {preset: compact}
    diffusion: {preset: paper}
    data: {synthetic_root: data/synth, real_root: null, batch_sizes: [24, 24]}
    optim: {lr_min: 1.0e-6, lr_max: 1.0e-4, step_size: 20000}
    max_steps: 300000

``configs/paper.yaml`` is the paper's recipe; ``configs/compact.yaml`` trains the compact model on a CPU;
``configs/release_pose.yaml`` the ImageNet EfficientNet-Lite0 network with the step levers below.

Step levers (:class:`PoseTrainConfig`; measured by ``benchmarks/pose_step.py``, docs/benchmarks.md "Pose training
step"): ``cpu_amp`` (bfloat16 autocast on the CPU), ``float32_depthwise`` (its depthwise convolutions in float32),
``channels_last`` (the RGB backbone's memory layout), ``freeze_bn`` (the backbone's BatchNorm statistics fixed),
``freeze_rgb_stages`` (its first stages not trained) and ``model.crop_size`` (the RGB crop side).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn

from monodiff9d.config_check import check_types, show
from monodiff9d.data.augment import AUGMENT_MODES, MASK_NOISE_FIELDS, AugmentConfig
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.frames import DATA_ENV
from monodiff9d.data.loaders import (
    DEFAULT_SAMPLE,
    UNMATCHED_CHOICES,
    MixedBatchSampler,
    MixedDataset,
    TestDataset,
    TrainingDataset,
    collate_objects,
    make_test_loader,
)
from monodiff9d.data.nocs import nocs_frames, split_model_extents
from monodiff9d.data.samples import SampleConfig
from monodiff9d.data.subsets import spread_subset
from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.diffusion.loss import noise_loss, training_targets
from monodiff9d.diffusion.schedule import make_train_scheduler
from monodiff9d.model.backbones import float32_depthwise, freeze_rgb_stages, load_pretrained_backbone, rgb_train_mode
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.model.pose import pack_pose
from monodiff9d.model.weights import TRAIN_FORMAT, save_checkpoint
from monodiff9d.perception.registry import MASK_BACKENDS
from monodiff9d.perception.selection import (
    check_depth_name,
    check_mask_name,
    depth_for_frames,
    masks_for_frames,
    resolve_masks,
)
from monodiff9d.training.config import RunConfig, section
from monodiff9d.training.loop import StepBatchSampler, TrainingTask, step_loader
from monodiff9d.training.lr import make_lr_scheduler
from monodiff9d.training.validate import validate

__all__ = [
    "DataConfig",
    "OptimConfig",
    "PoseTrainConfig",
    "PoseTraining",
    "TrainingForward",
    "build_training_datasets",
    "build_validation_loader",
]

# --------------------------------------------------------------------------------------------------------------
# The config
# --------------------------------------------------------------------------------------------------------------

#: The training mask choices that are not backends (see :class:`DataConfig`).
TRAIN_MASKS: tuple[str, ...] = ("gt", "gt_noisy")


@dataclass(frozen=True)
class OptimConfig:
    """Adam with a triangular cyclic learning rate (paper: 1e-6..1e-4, step size 20K iterations).

    The official code uses step size 10K and restarts the cycle every 200K iterations with both
    bounds scaled by 0.8 per 100 epochs (``restart_every``/``restart_decay`` reproduce that).
    ``grad_clip_norm`` (None: off, as in the official code) clips the global gradient norm.
    """

    lr_min: float = 1e-6
    lr_max: float = 1e-4
    step_size: int = 20_000
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip_norm: float | None = None
    restart_every: int | None = None
    restart_decay: float = 0.8
    #: Adam's fused kernel (one pass over all parameters); False: torch's per-tensor loop.
    fused: bool = True

    def __post_init__(self) -> None:
        check_types(self, "optim.")
        if not 0 < self.lr_min <= self.lr_max:
            raise ValueError(f"optim: expected 0 < lr_min <= lr_max, got {self.lr_min}, {self.lr_max}")
        if self.step_size < 1:
            raise ValueError(f"optim.step_size: expected a positive integer, got {self.step_size}")
        if self.grad_clip_norm is not None and self.grad_clip_norm <= 0:
            raise ValueError(f"optim.grad_clip_norm: expected a positive number or null, got {self.grad_clip_norm}")


@dataclass(frozen=True)
class DataConfig:
    """Where the training and validation frames come from.

    Sources: synthetic (``synthetic_dataset``: ``'CAMERA'`` for CAMERA25 or ``'synthetic'`` for the
    project's generated scenes), real (``real_dataset``: ``'Real'``, REAL275) and validation
    (``val_dataset``). A source whose dataset is null is off. A root may be relative (to the working
    directory); a null root falls back to ``$MONODIFF9D_DATA`` (the NOCS root, which holds ``CAMERA/``
    and ``Real/`` side by side), and a source left without a root is off (see :meth:`resolved`).
    ``batch_sizes`` gives the objects per batch drawn from each source present, in the order
    (synthetic, real); the official recipe is 24 + 24.

    ``depth``: ``'sensor'``, the name of the precomputed depth files next to each image
    (``'dinov2_depth.npy'`` for ``<frame>_dinov2_depth.npy``; a leading underscore is accepted), or
    any depth backend of :mod:`monodiff9d.perception.registry` (``precomputed``, ``dinov2-dpt``,
    ``simulated-lvm``, ...) with its options in ``depth_options`` (e.g. ``{model: PATH, size: large}``).
    An estimator runs in every DataLoader worker process (each loads its own copy of the model).

    Validation scores ``val_frames`` frames of the split (None: all), a seeded, spread-out subset
    (one frame drawn from each of ``val_frames`` equal stretches of the list, so every part of the
    split is represented). ``val_masks``: ``'gt'`` (ground-truth masks), ``'mrcnn'`` (the NOCS Mask
    R-CNN results, ``<root>/mrcnn_results/...``), ``'segmentation'`` (results pickles in
    ``val_masks_dir``), ``'auto'``: Mask R-CNN for REAL275 test and CAMERA25 val (the published
    protocol), ground truth otherwise (the generated scenes have no detections); or any mask backend
    of :mod:`monodiff9d.perception.registry` (``maskrcnn``, ``mask-files``, ...) with its options in
    ``val_masks_options``.

    ``train_masks``: the masks the training crops and points are cut out with (the labels are always the ground
    truth's). ``'gt'``: the ground-truth masks (the paper's recipe, the default). ``'gt_noisy'``: ground truth with
    mask noise, the segmenter's error modes (eroded/dilated and jittered boundaries, dropped thin parts, holes,
    bleeding into the background and other objects, the box from the noisy mask; see
    :class:`~monodiff9d.data.augment.AugmentConfig`, whose defaults are calibrated against the NOCS Mask R-CNN on
    REAL275), with any of its ``mask_*`` fields set in ``train_masks_options`` (e.g. ``{mask_noise_p: 0.5}``).
    Or a mask backend (``synthetic-trained``, ``mask-files``, ``nocs-results`` where results exist for the
    training split, ...) with its options in ``train_masks_options``: each ground-truth object takes the detection
    it matches by mask IoU >= 0.5 (one-to-one, whatever the class), and an object without one keeps its
    ground-truth mask (``train_masks_unmatched: gt``) or is not drawn (``drop``). A noisy or detected mask with too
    few valid depth pixels (fewer than the test-time ``min_points``) gives way to the ground truth's. A segmenter
    runs in every DataLoader worker (decoded frames, detections included, are kept by the frame cache).
    """

    synthetic_root: str | None = None
    synthetic_dataset: str | None = "synthetic"  # 'synthetic' (our generator), 'CAMERA' (CAMERA25), None: off
    synthetic_split: str = "train"
    real_root: str | None = None
    real_dataset: str | None = "Real"  # None: no real source
    real_split: str = "train"
    batch_sizes: tuple[int, ...] = (24, 24)
    depth: str = "sensor"  # 'sensor', a precomputed file suffix ('dinov2_depth.npy') or a depth backend name
    depth_options: dict[str, Any] = field(default_factory=dict)
    augment: str = "official"  # 'official', 'consistent' (see monodiff9d.data.augment) or 'none'
    num_workers: int = 2
    val_root: str | None = None
    val_dataset: str | None = "synthetic"  # None: no validation
    val_split: str = "val"
    val_frames: int | None = 50  # None: every validation frame
    val_masks: str = "auto"
    val_masks_dir: str | None = None
    val_masks_options: dict[str, Any] = field(default_factory=dict)
    val_seed: int = 0
    batches_per_epoch: int | None = None
    #: Decoded training frames kept in memory per process (each DataLoader worker has its own), in
    #: MiB; 0: decode every draw. Samples are identical either way (see data.loaders.FrameCache).
    frame_cache_mb: int = 1024
    train_masks: str = "gt"  # 'gt', 'gt_noisy' (ground truth with mask noise) or a mask backend name
    train_masks_options: dict[str, Any] = field(default_factory=dict)
    train_masks_unmatched: str = "gt"  # a mask backend's unmatched objects: 'gt' (their own mask) or 'drop'

    def __post_init__(self) -> None:
        check_types(self, "data.", {"batch_sizes": "a list of non-negative integers with a positive sum"})
        if self.augment not in (*AUGMENT_MODES, "none"):
            raise ValueError(f"data.augment: expected one of {(*AUGMENT_MODES, 'none')}, got {self.augment!r}")
        if not self.batch_sizes or any(b < 0 for b in self.batch_sizes) or sum(self.batch_sizes) < 1:
            raise ValueError(
                "data.batch_sizes: expected a list of non-negative integers with a positive sum, "
                f"got {show(self.batch_sizes)}"
            )
        if self.num_workers < 0:
            raise ValueError(f"data.num_workers: expected >= 0, got {self.num_workers}")
        if not isinstance(self.frame_cache_mb, int) or isinstance(self.frame_cache_mb, bool) or self.frame_cache_mb < 0:
            raise ValueError(f"data.frame_cache_mb: expected a whole number of MiB >= 0, got {self.frame_cache_mb!r}")
        for name in ("depth_options", "val_masks_options", "train_masks_options"):
            value = getattr(self, name)
            if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
                raise ValueError(f"data.{name}: expected a mapping of option names to values, got {value!r}")
            object.__setattr__(self, name, dict(value))
        check_depth_name(str(self.depth), self.depth_options, "data.depth")
        check_mask_name(
            self.val_masks, self.val_masks_options, self.val_masks_dir, "data.val_masks", dir_key="data.val_masks_dir"
        )
        if self.val_frames is not None and self.val_frames < 1:
            raise ValueError(f"data.val_frames: expected a positive integer or null, got {self.val_frames}")
        self.train_augment()  # checks train_masks and its options
        if self.train_masks_unmatched not in UNMATCHED_CHOICES:
            raise ValueError(
                f"data.train_masks_unmatched: expected one of {list(UNMATCHED_CHOICES)}, "
                f"got {self.train_masks_unmatched!r}"
            )

    def train_augment(self) -> AugmentConfig:
        """The training augmentations: ``augment``'s, with the mask noise of ``train_masks: gt_noisy``.

        Raises:
            ValueError: ``train_masks`` is none of its choices, or ``train_masks_options`` does not fit it.
        """
        augment = AugmentConfig.disabled() if self.augment == "none" else AugmentConfig(mode=self.augment)
        name, options = self.train_masks, self.train_masks_options
        if name not in TRAIN_MASKS and name not in MASK_BACKENDS:
            raise ValueError(
                f"data.train_masks: expected one of {list(TRAIN_MASKS)} or a mask backend "
                f"({', '.join(sorted(MASK_BACKENDS))}), got {name!r}"
            )
        if name == "gt" and options:
            raise ValueError(f"data.train_masks_options: 'gt' takes no options, got {options}")
        if name != "gt_noisy":
            return augment
        unknown = sorted(set(options) - set(MASK_NOISE_FIELDS))
        if unknown:
            raise ValueError(
                f"data.train_masks_options: 'gt_noisy' takes the mask-noise fields {list(MASK_NOISE_FIELDS)}, "
                f"got {unknown}"
            )
        values = {}
        for k, v in options.items():
            pair = isinstance(getattr(augment, k), tuple)
            v = tuple(v) if pair and isinstance(v, list) else v
            items = v if pair and isinstance(v, tuple) and len(v) == 2 else (v,) if not pair else ()
            if not items or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in items):
                what = "a pair of numbers [min, max]" if pair else "a number"
                raise ValueError(f"data.train_masks_options.{k}: expected {what}, got {show(v)}")
            values[k] = tuple(float(x) for x in v) if pair else float(v)
        try:
            return dataclasses.replace(augment, mask_noise=True, **values)
        except ValueError as e:
            raise ValueError(str(e).replace("AugmentConfig.", "data.train_masks_options.", 1)) from None

    def train_mask_source(self):
        """The mask source of ``train_masks`` when it names a backend (None for ``gt`` and ``gt_noisy``)."""
        if self.train_masks in TRAIN_MASKS:
            return None
        return masks_for_frames(
            self.train_masks,
            self.train_masks_options,
            keys=("data.train_masks", "data.train_masks_options", "data.train_masks_dir"),
        )

    def resolved(self, environ: Mapping[str, str] | None = None) -> DataConfig:
        """A copy with every enabled source's null root taken from ``$MONODIFF9D_DATA`` (when set).

        A source whose dataset is null keeps a null root (it stays off); so does a source with a
        null root when the variable is unset.
        """
        env = (os.environ if environ is None else environ).get(DATA_ENV) or None
        changes = {}
        for src in ("synthetic", "real", "val"):
            if getattr(self, f"{src}_dataset") is None:
                changes[f"{src}_root"] = None
            elif getattr(self, f"{src}_root") is None and env is not None:
                changes[f"{src}_root"] = env
        return dataclasses.replace(self, **changes)

    def validation_masks(self) -> str:
        """The mask source validation uses: ``val_masks``, with ``'auto'`` decided per dataset."""
        return resolve_masks(self.val_masks, self.val_dataset, self.val_split)


@dataclass(frozen=True)
class PoseTrainConfig(RunConfig):
    """A pose-network run; saved into every checkpoint (as plain dicts).

    The defaults are the paper's (``model`` and ``diffusion`` the ``paper`` presets), the same as
    ``PoseTrainConfig.from_dict({})``. The fields every run has are :class:`~monodiff9d.training.config.RunConfig`'s.

    Attributes:
        model: the network (:class:`~monodiff9d.model.config.ModelConfig`; in a file, ``preset`` plus overrides).
        diffusion: the noise schedule, loss and sampler (:class:`~monodiff9d.diffusion.config.DiffusionConfig`).
        data: the frames, depth, masks and batches (:class:`DataConfig`).
        optim: Adam and the cyclic learning rate (:class:`OptimConfig`).
        rgb_backbone_init: the ImageNet start of the RGB backbone
            (:func:`monodiff9d.model.backbones.load_pretrained_backbone`); None: random initialisation.
            ``"imagenet"``: the weights that ship with the project's dependencies, which exist for
            ``efficientnet_lite0`` only. Otherwise a file: torchvision's ResNet18 weights (e.g.
            ``resnet18-f37072fd.pth`` from torchvision's cache, as the official code starts from) or
            EfficientNet-Lite0 weights, for the model's backbone.

    The step levers (how the RGB backbone trains; none changes the network or its weights file, and each is off by
    default, the earlier behaviour; ``benchmarks/pose_step.py`` measures them):

    Attributes:
        channels_last: the RGB backbone's weights and input in ``channels_last`` memory layout
            (:meth:`~monodiff9d.model.encoder.ConditionEncoder.use_channels_last`): the same function up to float
            rounding, faster with oneDNN's CPU kernels.
        float32_depthwise: under autocast (``cpu_amp`` on the CPU, ``amp`` on CUDA), the RGB backbone's depthwise
            convolutions compute in float32 (:func:`~monodiff9d.model.backbones.float32_depthwise`): on the CPU,
            their bfloat16 backward is several times slower than the float32 one. No effect without autocast, nor on
            a backbone without depthwise convolutions (only EfficientNet-Lite0 has them).
        freeze_bn: every BatchNorm of the RGB backbone in eval mode: it normalises with, and keeps, the running
            statistics of the pretrained start (its affine parameters still train). Needs ``rgb_backbone_init``.
            Pair it with ``cpu_amp``: CPU autocast runs train-mode BatchNorm in bfloat16, batch statistics and their
            backward included, which turns the backbone's gradient far from float32's (cosine ~0.72 on a batch);
            with frozen BatchNorm it stays within ~0.995 (docs/benchmarks.md, "bfloat16 and the gradient").
        freeze_rgb_stages: the first this many stages of the RGB backbone are not trained (no gradient, not in the
            optimiser, in eval mode), from 0 (none) to ``model.rgb_stages`` (all; see
            :data:`~monodiff9d.model.config.BACKBONE_STAGES`): Lite0's stem is stage 1, ``blocks.0`` stage 2, ...
            Needs ``rgb_backbone_init``. A run resumes only with the value it was checkpointed with (the
            optimiser holds the trained parameters).
    """

    out_dir: str = "runs/monodiff9d"
    max_steps: int = 300_000
    log_every: int = 50
    ckpt_every: int = 5_000
    val_every: int | None = 10_000
    amp: bool = True
    model: ModelConfig = field(default_factory=lambda: ModelConfig.preset("paper"))
    diffusion: DiffusionConfig = field(default_factory=lambda: diffusion_preset("paper"))
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    rgb_backbone_init: str | None = None
    channels_last: bool = False
    float32_depthwise: bool = False
    freeze_bn: bool = False
    freeze_rgb_stages: int = 0

    SECTIONS: ClassVar[Mapping[str, Any]] = {
        "model": lambda d: ModelConfig.preset(d.pop("preset", "paper"), **d),
        "diffusion": lambda d: diffusion_preset(d.pop("preset", "paper"), **d),
        "data": lambda d: section(DataConfig, d, "data"),
        "optim": lambda d: section(OptimConfig, d, "optim"),
    }
    WHAT: ClassVar[str] = "YAML training config"

    def check(self) -> None:
        if self.rgb_backbone_init == "imagenet" and self.model.rgb_backbone != "efficientnet_lite0":
            raise ValueError(
                f"rgb_backbone_init: 'imagenet' (the packaged weights) exists for rgb_backbone efficientnet_lite0 "
                f"only, not {self.model.rgb_backbone!r}; give a weights file instead"
            )
        stages = self.model.rgb_stages
        if not 0 <= self.freeze_rgb_stages <= stages:
            raise ValueError(
                f"freeze_rgb_stages: expected an integer in [0, {stages}] (the stages of rgb_backbone "
                f"{self.model.rgb_backbone}), got {self.freeze_rgb_stages}"
            )
        for name in ("freeze_bn", "freeze_rgb_stages"):
            if getattr(self, name) and self.rgb_backbone_init is None:
                raise ValueError(
                    f"{name}: freezing keeps what the RGB backbone starts from, worth it only for pretrained weights; "
                    "set rgb_backbone_init (e.g. imagenet for efficientnet_lite0)"
                )

    def sample_config(self) -> SampleConfig:
        """How the training and validation samples are cut: at the network's ``model.crop_size``."""
        return SampleConfig(crop_size=self.model.crop_size)

    def resolved(self, environ: Mapping[str, str] | None = None) -> PoseTrainConfig:
        """A copy with the data's null roots taken from ``$MONODIFF9D_DATA`` (:meth:`DataConfig.resolved`)."""
        return self.replace(data=self.data.resolved(environ))


# --------------------------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------------------------


def training_splits(cfg: DataConfig) -> list[tuple[int, str, str, str]]:
    """``(offset, root, dataset, split)`` of the training sources that are on (synthetic 0, real 1); the null roots
    resolved from ``$MONODIFF9D_DATA`` (:meth:`DataConfig.resolved`).

    Raises:
        ValueError: no source is on.
    """
    cfg = cfg.resolved()
    splits = [
        (offset, root, dataset, split)
        for offset, (root, dataset, split) in enumerate(
            [
                (cfg.synthetic_root, cfg.synthetic_dataset, cfg.synthetic_split),
                (cfg.real_root, cfg.real_dataset, cfg.real_split),
            ]
        )
        if root is not None and dataset is not None
    ]
    if not splits:
        raise ValueError(f"data: no training source; set data.synthetic_root and/or data.real_root (or ${DATA_ENV})")
    return splits


def build_training_datasets(
    cfg: DataConfig, seed: int, sample: SampleConfig = DEFAULT_SAMPLE
) -> tuple[list[TrainingDataset], list[int]]:
    """The training sources present (synthetic, real) and their per-batch object counts.

    Null roots are resolved from ``$MONODIFF9D_DATA`` (:meth:`DataConfig.resolved`). Each source
    reads its split's ``obj_models`` pickle when present, so SPD-style labels without sizes work.
    ``sample``: how the objects are cut (the crop side: :meth:`PoseTrainConfig.sample_config`).
    """
    cfg = cfg.resolved()
    augment = cfg.train_augment()
    masks = cfg.train_mask_source()
    splits = training_splits(cfg)
    depth = depth_for_frames(cfg.depth, cfg.depth_options)
    sources = []
    for offset, root, dataset, split in splits:
        frames = nocs_frames(root, dataset, split)
        extents = split_model_extents(root, dataset, split, missing_ok=True)
        sources.append(
            TrainingDataset(
                frames,
                depth,
                augment=augment,
                seed=seed + offset,
                sample=sample,
                model_extents=extents,
                cache_bytes=cfg.frame_cache_mb * 2**20,
                masks=masks,
                unmatched=cfg.train_masks_unmatched,
            )
        )
    sizes = list(cfg.batch_sizes)
    if len(sizes) != len(sources):
        # One source given with the (synthetic, real) split: it takes the whole batch.
        sizes = [sum(sizes)] if len(sources) == 1 else sizes[: len(sources)]
    return sources, sizes


def build_validation_loader(cfg: DataConfig, num_workers: int = 0, sample: SampleConfig = DEFAULT_SAMPLE):
    """The validation frames (:attr:`DataConfig.val_frames`, spread out, seeded) with the configured
    mask source, cut as ``sample`` says; None when no validation source is configured."""
    cfg = cfg.resolved()
    if cfg.val_root is None or cfg.val_dataset is None:
        return None
    frames = nocs_frames(cfg.val_root, cfg.val_dataset, cfg.val_split)
    frames = [frames[i] for i in spread_subset(len(frames), cfg.val_frames, cfg.val_seed)]
    extents = split_model_extents(cfg.val_root, cfg.val_dataset, cfg.val_split, missing_ok=True)
    masks = masks_for_frames(
        cfg.val_masks,
        cfg.val_masks_options,
        dataset=cfg.val_dataset,
        split=cfg.val_split,
        masks_dir=cfg.val_masks_dir,
        model_extents=extents,
    )
    depth = depth_for_frames(cfg.depth, cfg.depth_options)
    ds = TestDataset(frames, masks, depth, sample=sample, seed=cfg.val_seed, model_extents=extents)
    return make_test_loader(ds, frames_per_batch=4, num_workers=num_workers)


class TrainingForward(nn.Module):
    """One forward pass of the training objective, so DDP sees a single ``forward`` call.

    ``forward(rgb, points, x_t, t) -> eps`` (diffusion) or ``forward(rgb, points) -> x_0``
    (the regression twin); shapes as in :class:`~monodiff9d.model.network.MonoDiff9DNet`.
    """

    def __init__(self, net: MonoDiff9DNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, rgb: torch.Tensor, points: torch.Tensor, x_t: torch.Tensor | None = None, t: torch.Tensor | None = None
    ) -> torch.Tensor:
        cond = self.net.encode(rgb, points)
        if x_t is None:
            return self.net.regress(cond)
        return self.net(x_t, t, cond)


# --------------------------------------------------------------------------------------------------------------
# The task
# --------------------------------------------------------------------------------------------------------------


class PoseTraining(TrainingTask):
    """The pose network's part of a run (see the module docstring): ``Trainer(PoseTraining(cfg)).fit()``."""

    checkpoint_format: ClassVar[str] = TRAIN_FORMAT
    resume_sections: ClassVar[tuple[str, ...]] = ("model",)
    weights_name: ClassVar[str] = "model.pt"

    config: PoseTrainConfig

    def __init__(self, config: PoseTrainConfig) -> None:
        super().__init__(config)
        self.noise_scheduler = make_train_scheduler(self.config.diffusion)
        self.generator: torch.Generator | None = None
        self._val_loader: Any = None
        self._val_built = False

    def setup(self, info) -> None:
        super().setup(info)
        # The diffusion noise and timesteps: this rank's own stream, checkpointed with everything else.
        self.generator = torch.Generator(device=info.device).manual_seed(self.config.seed * 1000 + info.rank)

    def generators(self) -> Mapping[str, torch.Generator]:
        return {"noise": self.generator} if self.generator is not None else {}

    def build_network(self, pretrained: bool) -> nn.Module:
        cfg = self.config
        net = MonoDiff9DNet(cfg.model)
        if pretrained and cfg.rgb_backbone_init is not None:
            load_pretrained_backbone(net, cfg.model.rgb_backbone, cfg.rgb_backbone_init)
        # The levers: set on the network itself, so that a resumed run (which loads its checkpoint into this
        # network) has them too.
        backbone = net.encoder.rgb_backbone
        freeze_rgb_stages(backbone, cfg.freeze_rgb_stages)
        if cfg.float32_depthwise:
            float32_depthwise(backbone)
        if cfg.channels_last:
            net.encoder.use_channels_last()
        return net

    def check_inputs(self) -> None:
        """The training sources' frame lists, and the validation split's when the run validates (the frames are
        decoded later, in the loaders)."""
        cfg = self.config
        for _, root, dataset, split in training_splits(cfg.data):
            nocs_frames(root, dataset, split)
        data = cfg.data  # resolved with the config (TrainingTask.__init__)
        if cfg.val_every is not None and data.val_root is not None and data.val_dataset is not None:
            nocs_frames(data.val_root, data.val_dataset, data.val_split)

    def training_module(self, net: nn.Module) -> nn.Module:
        return TrainingForward(net)

    def make_optimizer(self, net: nn.Module) -> torch.optim.Optimizer:
        o = self.config.optim
        # The fused kernel updates every parameter in one pass (CPU and CUDA); the default per-tensor loop costs a
        # quarter of a compact step on a CPU. Same Adam, to float rounding. The frozen stages are left out.
        params = [p for p in net.parameters() if p.requires_grad]
        return torch.optim.Adam(params, lr=o.lr_max, betas=o.betas, weight_decay=o.weight_decay, fused=o.fused)

    def make_lr_scheduler(self, optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
        return make_lr_scheduler(optimizer, self.config.optim)

    @property
    def grad_clip_norm(self) -> float | None:
        return self.config.optim.grad_clip_norm

    def batches(self, start_step: int, generator: torch.Generator) -> torch.utils.data.DataLoader:
        cfg, info = self.config, self.info
        sources, sizes = build_training_datasets(cfg.data, cfg.seed, cfg.sample_config())
        base = MixedBatchSampler([len(s) for s in sources], sizes, cfg.data.batches_per_epoch, cfg.seed)
        sampler = StepBatchSampler(base.global_batch, start_step, cfg.max_steps, info.rank, info.world_size)
        return step_loader(
            MixedDataset(sources),
            sampler,
            collate_fn=collate_objects,
            num_workers=cfg.data.num_workers,
            generator=generator,
            pin_memory=self.device.type == "cuda",
            prefetch_factor=4,
        )

    def train_mode(self, net: nn.Module) -> None:
        """Training mode, with the frozen stages (and, under ``freeze_bn``, every BatchNorm of the RGB backbone) in
        eval mode."""
        net.train()
        rgb_train_mode(net.encoder.rgb_backbone, self.config.freeze_rgb_stages, self.config.freeze_bn)

    def loss(self, module: nn.Module, batch: ObjectBatch) -> tuple[torch.Tensor, Mapping[str, float]]:
        cfg = self.config
        batch = batch.to(self.device)
        centroid = batch.points.mean(dim=1)  # the official code centres the points by their mean
        scale = cfg.diffusion.pose_scale(self.device)  # the diffused units (metres in the paper)
        if cfg.model.diffusion:
            tg = training_targets(
                self.noise_scheduler,
                batch.size,
                batch.translation,
                batch.rotation,
                centroid,
                self.generator,
                scale=scale,
            )
            pred = module(batch.rgb, batch.points, tg.x_t, tg.timesteps)
            target = tg.target
        else:
            # The regression twin regresses x0 in the same units as the diffusion model diffuses it.
            pred = module(batch.rgb, batch.points)
            target = pack_pose(batch.size, batch.translation - centroid, batch.rotation) / scale
        return noise_loss(pred.float(), target.float(), cfg.diffusion.loss), {}

    def validation_loader(self):
        """The validation frames' loader (built once; None when no validation source is configured)."""
        if not self._val_built:
            self._val_loader = build_validation_loader(self.config.data, sample=self.config.sample_config())
            self._val_built = True
        return self._val_loader

    def evaluate(self, net: nn.Module) -> Mapping[str, float] | None:
        """The NOCS headline metrics (class mean) of poses sampled for the validation frames through the pipeline."""
        loader = self.validation_loader()
        if loader is None:
            return None
        gen = torch.Generator(device=self.device).manual_seed(self.config.seed)
        result, _ = validate(net, self.config.diffusion, loader, gen, self.device)
        return result.headline()["mean"]

    def provenance(self) -> dict[str, Any]:
        return {"batch_size": sum(self.config.data.batch_sizes)}

    def export(self, net: nn.Module, path: Path, provenance: Mapping[str, Any]) -> Path:
        """``model.pt``: the network, the diffusion config it samples with and the provenance, without the optimiser
        state; what :meth:`monodiff9d.pipeline.MonoDiff9DPipeline.from_pretrained` and ``predict`` load."""
        save_checkpoint(path, net, diffusion=self.config.diffusion.to_dict(), provenance=provenance)
        return path
