"""The network's configuration: one frozen dataclass, presets as data, derived widths as properties.

The ``paper`` preset is the architecture of the official code (``model/rgb_diffusion_pose.py``), so
that the authors' checkpoint maps onto it key for key (:mod:`monodiff9d.model.official`). The
``compact`` preset is a narrow, shallow version for CPUs and quick experiments. Every other model
(the ablations of the paper's Tables 3 and 4) is a preset plus field overrides::

    ModelConfig.preset("paper", fusion=False)          # Table 4, w/o G_f
    ModelConfig.preset("compact", skip="residual")     # Table 4, S_c -> residual
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

from monodiff9d.config_check import check_types

BlockType = Literal["transformer", "mlp"]
SkipType = Literal["concat", "residual", "none"]
RgbBackbone = Literal["resnet18", "efficientnet_lite0", "tiny_cnn"]

BLOCK_TYPES: tuple[str, ...] = ("transformer", "mlp")
SKIP_TYPES: tuple[str, ...] = ("concat", "residual", "none")
RGB_BACKBONES: tuple[str, ...] = ("resnet18", "efficientnet_lite0", "tiny_cnn")

#: Feature width of the pretrained-architecture RGB backbones' pooled output (ResNet18 without ``fc``:
#: 512; EfficientNet-Lite0 without its classifier: 1280). ``tiny_cnn``'s is its last width
#: (:attr:`ModelConfig.tiny_cnn_widths`). The backbones are in :mod:`monodiff9d.model.backbones`.
BACKBONE_WIDTH: Mapping[str, int] = MappingProxyType({"resnet18": 512, "efficientnet_lite0": 1280})
#: Stages of the pretrained-architecture RGB backbones, in input order (what a training run's
#: ``freeze_rgb_stages`` counts): ResNet18's stem (conv1, bn1) and layer1..4; EfficientNet-Lite0's stem
#: (conv_stem, bn1), its seven block stages and its head (conv_head, bn2). ``tiny_cnn`` has one per width.
BACKBONE_STAGES: Mapping[str, int] = MappingProxyType({"resnet18": 5, "efficientnet_lite0": 9})
#: The smallest RGB crop side: every backbone halves it five times.
MIN_CROP_SIZE = 32


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of :class:`monodiff9d.model.network.MonoDiff9DNet`.

    Widths are channel counts; the denoiser width is derived (:attr:`denoiser_width`), never set.
    Defaults are the ``paper`` preset.
    """

    # --- condition encoder ---------------------------------------------------------------------
    #: Side of the square RGB crop the network is trained on and fed, pixels (192 in the paper). The
    #: backbones pool globally, so any side runs, but a network sees the crops of its training: the
    #: training and validation samples and the pipeline's (:class:`monodiff9d.pipeline.MonoDiff9DPipeline`)
    #: are cut at this size. At least 32 (every backbone halves the side five times).
    crop_size: int = 192
    #: RGB backbone on the masked ``crop_size`` crop; ``resnet18`` is torchvision's, without ``fc``;
    #: ``efficientnet_lite0`` is timm's ``tf_efficientnet_lite0`` without its classifier, whose
    #: ImageNet weights ship as a package (:mod:`monodiff9d.model.backbones`).
    rgb_backbone: RgbBackbone = "resnet18"
    #: ``tiny_cnn`` only: the channels of its conv-BN-ReLU stages (the last is its feature width) and
    #: the stride of the first one. Stride 2 is a 3x3 conv like the later stages; a larger stride ``p``
    #: is a ``p x p`` patch embedding, so every later stage sees ``(p/2)^2`` times fewer pixels.
    tiny_cnn_widths: tuple[int, ...] = (16, 32, 64, 128, 128)
    tiny_cnn_stem_stride: int = 2
    #: Width of each global feature (RGB and point cloud) after encoding and fusion.
    global_dim: int = 512
    #: Sinusoidal timestep embedding width (the Linear + SiLU that follows keeps the width).
    time_dim: int = 128
    #: Period scale of the sinusoidal embedding (frequencies ``max_period ** (-k / (time_dim/2))``).
    time_max_period: float = 10000.0
    #: PointNet shared-MLP widths before the last layer (whose width is ``global_dim``).
    pointnet_widths: tuple[int, ...] = (64, 128, 512)
    #: T-Net widths: shared MLP, then the fully connected layers before the ``k*k`` output.
    tnet_conv_widths: tuple[int, ...] = (64, 128, 1024)
    tnet_fc_widths: tuple[int, ...] = (512, 256)
    #: PointNet's learned feature transform (a ``k x k`` T-Net on the first feature, k = widths[0]).
    feature_transform: bool = True
    #: Heads and MLP ratio of the global-feature fusion blocks (self- then cross-attention).
    fusion_heads: int = 16
    fusion_mlp_ratio: float = 2.0

    # --- pose denoiser -------------------------------------------------------------------------
    #: Width of the pose-part embedding MLP (hidden and output).
    pose_embed_dim: int = 256
    #: Blocks per part denoiser; odd, so that blocks pair up around the middle one (U-Net skips).
    depth: int = 7
    num_heads: int = 16
    mlp_ratio: float = 2.0
    #: Hidden widths of the output head (one head per pose part, its output width = the part's).
    head_hidden: tuple[int, ...] = (512, 256)
    layer_norm_eps: float = 1e-5

    # --- ablation switches (paper Tables 3 and 4) -----------------------------------------------
    #: G_f: self-attention on each global feature, then cross-attention each way. Off: raw globals.
    fusion: bool = True
    #: T_s: condition the denoiser on the timestep embedding. Off: ``t`` is ignored.
    timestep_condition: bool = True
    #: T_b: ViT blocks (attention + MLP) or MLP-only residual blocks.
    block_type: BlockType = "transformer"
    #: S_c: skip connection between mirrored blocks: concat + linear, sum, or none.
    skip: SkipType = "concat"
    #: Table 3: ``False`` is the "w/o diffusion" twin, which regresses the pose in one pass.
    diffusion: bool = True

    def __post_init__(self) -> None:
        check_types(self, "model.")  # every field against its annotation, the YAML key named
        if self.crop_size < MIN_CROP_SIZE:
            raise ValueError(
                f"ModelConfig.crop_size: expected an integer >= {MIN_CROP_SIZE} (pixels), got {self.crop_size}"
            )
        if self.rgb_backbone not in RGB_BACKBONES:
            raise ValueError(f"ModelConfig.rgb_backbone: expected one of {RGB_BACKBONES}, got {self.rgb_backbone!r}")
        if self.block_type not in BLOCK_TYPES:
            raise ValueError(f"ModelConfig.block_type: expected one of {BLOCK_TYPES}, got {self.block_type!r}")
        if self.skip not in SKIP_TYPES:
            raise ValueError(f"ModelConfig.skip: expected one of {SKIP_TYPES}, got {self.skip!r}")
        for name in ("global_dim", "time_dim", "pose_embed_dim", "depth", "num_heads", "fusion_heads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ModelConfig.{name}: must be positive, got {getattr(self, name)}")
        if self.time_dim % 2:
            raise ValueError(f"ModelConfig.time_dim: must be even (cos and sin halves), got {self.time_dim}")
        if self.depth % 2 == 0:
            raise ValueError(
                f"ModelConfig.depth: must be odd (blocks pair up around the middle block), got {self.depth}"
            )
        if not self.tiny_cnn_widths or min(self.tiny_cnn_widths) < 1 or int(self.tiny_cnn_stem_stride) < 2:
            raise ValueError(
                "ModelConfig.tiny_cnn_widths / tiny_cnn_stem_stride: need positive widths and a stride of at "
                f"least 2, got {self.tiny_cnn_widths} / {self.tiny_cnn_stem_stride}"
            )
        if not self.pointnet_widths or not self.tnet_conv_widths:
            raise ValueError("ModelConfig.pointnet_widths / tnet_conv_widths: must not be empty")
        if self.mlp_ratio <= 0 or self.fusion_mlp_ratio <= 0:
            raise ValueError("ModelConfig.mlp_ratio / fusion_mlp_ratio: must be positive")
        if self.block_type == "transformer" and self.denoiser_width % self.num_heads:
            raise ValueError(
                f"ModelConfig: denoiser width {self.denoiser_width} is not divisible by num_heads={self.num_heads}"
            )
        if self.fusion and self.global_dim % self.fusion_heads:
            raise ValueError(
                f"ModelConfig: global_dim {self.global_dim} is not divisible by fusion_heads={self.fusion_heads}"
            )

    # --- derived widths ------------------------------------------------------------------------
    @property
    def backbone_width(self) -> int:
        """Pooled feature width of the RGB backbone (projected to ``global_dim`` when different)."""
        if self.rgb_backbone == "tiny_cnn":
            return self.tiny_cnn_widths[-1]
        return BACKBONE_WIDTH[self.rgb_backbone]

    @property
    def rgb_stages(self) -> int:
        """Stages of the RGB backbone (:data:`BACKBONE_STAGES`; ``tiny_cnn``: one per width), in input order."""
        if self.rgb_backbone == "tiny_cnn":
            return len(self.tiny_cnn_widths)
        return BACKBONE_STAGES[self.rgb_backbone]

    @property
    def uses_time(self) -> bool:
        """Whether the network reads the timestep (only a diffusion model with T_s does)."""
        return self.diffusion and self.timestep_condition

    @property
    def time_cond_dim(self) -> int:
        """Width of c_timestep inside c_d (0 when the timestep is not a condition)."""
        return self.time_dim if self.uses_time else 0

    @property
    def condition_dim(self) -> int:
        """Width of c_d = [c_timestep, c_rgb, c_point] (paper: 128 + 512 + 512 = 1152)."""
        return self.time_cond_dim + 2 * self.global_dim

    @property
    def pose_input_dim(self) -> int:
        """Width of the embedded noisy pose part (0 for the regression twin, which has no input pose)."""
        return self.pose_embed_dim if self.diffusion else 0

    @property
    def denoiser_width(self) -> int:
        """Token width of every denoiser block: c_d plus the pose embedding (paper: 1152 + 256 = 1408)."""
        return self.condition_dim + self.pose_input_dim

    @property
    def mlp_hidden(self) -> int:
        """Hidden width of each denoiser block's MLP (paper: 2 * 1408 = 2816)."""
        return int(self.denoiser_width * self.mlp_ratio)

    @property
    def fusion_mlp_hidden(self) -> int:
        return int(self.global_dim * self.fusion_mlp_ratio)

    @property
    def num_skips(self) -> int:
        """Skip connections per denoiser: block ``depth//2 + k`` takes block ``depth//2 - k``, k = 1..depth//2."""
        return self.depth // 2

    # --- presets -------------------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> ModelConfig:
        """The named preset (``paper`` or ``compact``), with optional field overrides."""
        if name not in PRESETS:
            raise ValueError(f"unknown model preset {name!r}; expected one of {sorted(PRESETS)}")
        return cls.from_dict({**PRESETS[name], **overrides})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ModelConfig:
        """Inverse of ``dataclasses.asdict`` (lists become tuples); unknown keys are an error."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"ModelConfig: unknown field(s) {unknown}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: Presets as data: field overrides of the defaults (which are the paper's values).
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        # Exactly the official network: 394,560,664 parameters (+ the 60 BatchNorm buffers).
        "paper": MappingProxyType({}),
        # Narrow and shallow: width 32 + 2*128 + 64 = 352, 3 blocks per part, a small CNN on the crop.
        # A cheaper CNN (a 4x4 patch stem) without PointNet's feature transform takes a CPU model step from 0.29 s to
        # 0.19-0.25 s (float32; bfloat16 0.19 -> 0.16 s) but learns rotation more slowly
        # (docs/benchmarks.md, "Learning curves": x0-patch-stem).
        "compact": MappingProxyType(
            {
                "rgb_backbone": "tiny_cnn",
                "global_dim": 128,
                "time_dim": 32,
                "pointnet_widths": (32, 64, 128),
                "tnet_conv_widths": (32, 64, 128),
                "tnet_fc_widths": (64, 32),
                "fusion_heads": 8,
                "pose_embed_dim": 64,
                "depth": 3,
                "num_heads": 8,
                "head_hidden": (128, 64),
            }
        ),
    }
)
