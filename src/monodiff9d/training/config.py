"""Training configuration: frozen dataclasses, read from a YAML file, presets as data.

A config file names the network and diffusion presets with field overrides, the data, the optimiser
and the schedule::

    model: {preset: compact}
    diffusion: {preset: paper}
    data: {synthetic_root: data/synth, real_root: null, batch_sizes: [24, 24]}
    optim: {lr_min: 1.0e-6, lr_max: 1.0e-4, step_size: 20000}
    max_steps: 300000

``configs/paper.yaml`` is the paper's recipe; ``configs/compact.yaml`` trains the compact model on a CPU
(600 steps, 4-7 minutes measured on 2 cores).
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from monodiff9d.config_check import check_types, show
from monodiff9d.data.augment import AUGMENT_MODES
from monodiff9d.data.frames import DATA_ENV
from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.io import read_yaml_config
from monodiff9d.model.config import ModelConfig
from monodiff9d.perception.selection import check_depth_name, check_mask_name, resolve_masks

# --------------------------------------------------------------------------------------------------
# Type checks: every field against its annotation, the error naming the dotted key.
# --------------------------------------------------------------------------------------------------

#: Devices a run may name (``None``: CUDA when available, else the CPU).
DEVICE_PATTERN = re.compile(r"(cpu|cuda|mps)(:\d+)?")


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
    ``val_masks_options``. Training always uses the ground-truth masks (the targets need them).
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
        for name in ("depth_options", "val_masks_options"):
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
class TrainConfig:
    """Everything a run needs; saved into every checkpoint (as plain dicts).

    The defaults are the paper's (``model`` and ``diffusion`` the ``paper`` presets), the same as
    ``TrainConfig.from_dict({})``.
    """

    model: ModelConfig = field(default_factory=lambda: ModelConfig.preset("paper"))
    diffusion: DiffusionConfig = field(default_factory=lambda: diffusion_preset("paper"))
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    out_dir: str = "runs/monodiff9d"
    max_steps: int = 300_000
    log_every: int = 50
    val_every: int | None = 10_000
    ckpt_every: int = 5_000
    seed: int = 0
    device: str | None = None  # None: CUDA when available, else CPU
    amp: bool = True  # bfloat16/float16 autocast on CUDA
    cpu_amp: bool = False  # bfloat16 autocast on the CPU (fast with AMX / AVX512-BF16)
    tensorboard: bool = True
    #: ImageNet start of the RGB backbone (:func:`monodiff9d.model.backbones.load_pretrained_backbone`);
    #: None: random initialisation. ``"imagenet"``: the weights that ship with the project's
    #: dependencies, which exist for ``efficientnet_lite0`` only. Otherwise a file: torchvision's
    #: ResNet18 weights (e.g. ``resnet18-f37072fd.pth`` from torchvision's cache, as the official
    #: code starts from) or EfficientNet-Lite0 weights, for the model's backbone.
    rgb_backbone_init: str | None = None

    def __post_init__(self) -> None:
        check_types(self, "")
        if self.device is not None and not DEVICE_PATTERN.fullmatch(self.device):
            raise ValueError(
                f"device: expected null (CUDA when available), 'cpu', 'cuda', 'cuda:N' or 'mps', got {self.device!r}"
            )
        for name in ("max_steps", "log_every", "ckpt_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if self.val_every is not None and self.val_every < 1:
            raise ValueError(f"val_every: expected a positive integer or null, got {self.val_every}")
        if self.rgb_backbone_init == "imagenet" and self.model.rgb_backbone != "efficientnet_lite0":
            raise ValueError(
                f"rgb_backbone_init: 'imagenet' (the packaged weights) exists for rgb_backbone efficientnet_lite0 "
                f"only, not {self.model.rgb_backbone!r}; give a weights file instead"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<config>") -> TrainConfig:
        """Build from plain dicts: ``model``/``diffusion`` may name a ``preset`` plus overrides."""
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown top-level key(s) {unknown}; expected some of {sorted(known)}")
        try:
            model = dict(d.pop("model", {}) or {})
            model_cfg = ModelConfig.preset(model.pop("preset", "paper"), **model)
            diff = dict(d.pop("diffusion", {}) or {})
            diff_cfg = diffusion_preset(diff.pop("preset", "paper"), **diff)
            data_cfg = _build(DataConfig, d.pop("data", {}) or {}, "data")
            optim_cfg = _build(OptimConfig, d.pop("optim", {}) or {}, "optim")
            return cls(model=model_cfg, diffusion=diff_cfg, data=data_cfg, optim=optim_cfg, **d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from e

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)


def _build(cls: type, d: Mapping[str, Any], name: str) -> Any:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"unknown {name} key(s) {unknown}; expected some of {sorted(known)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_config(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """Read a YAML training config; ``overrides`` (dotted keys, e.g. ``{'optim.lr_max': 1e-3}``) win."""
    d = read_yaml_config(path, overrides, "YAML training config", defaults=TrainConfig().to_dict())
    # Relative roots in a config file are relative to the working directory, as on the command line.
    return TrainConfig.from_dict(d, source=str(path))
