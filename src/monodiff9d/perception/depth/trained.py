"""A small monocular metric-depth network trained on the project's own synthetic scenes (``synthetic-trained``).

The embedded default needs no downloaded weights: :class:`DepthNet` is trained by
:mod:`monodiff9d.training.depth` (``monodiff9d train-depth --config configs/depth.yaml``) on frames
made by ``monodiff9d synth`` (colour + rendered depth), and :class:`SyntheticTrainedDepth` runs it on an RGB image.

The network (:class:`DepthNetConfig` holds every width):

* encoder: EfficientNet-Lite0 (timm's ``tf_efficientnet_lite0``, the project's
  :class:`~monodiff9d.model.backbones.EfficientNetLite0`, started from the packaged ImageNet weights when
  ``pretrained``), its stem and seven block stages cut into five levels at strides 2, 4, 8, 16, 32 (16, 24, 40,
  112, 320 channels; the 1280-channel head is dropped); or a tiny CNN of five stride-2 stages (``tiny_cnn``);
* decoder: a light U-Net: from the deepest level, conv-BN-ReLU to ``decoder_widths[0]``, then per level a 2x
  bilinear upsampling, the concatenated skip feature and a 3x3 conv-BN-ReLU to the next width; a 3x3 conv to one
  channel at stride 2, upsampled to the input size;
* output: log-depth bounded by a sigmoid, ``depth = exp(log min_depth + sigmoid(z) (log max_depth - log
  min_depth))``, metres, always in ``[min_depth, max_depth]``.

The image is resized to the network size (``input_width x input_height``, 4:3 like the NOCS cameras; other aspect
ratios are stretched) with an antialiased bilinear resize and rounded to uint8 (the training frames go through the
same function), and the prediction is resized back to the image with a bilinear resize.

**The camera** (the standard metric-depth focal correction): a monocular network reads metric depth from the
apparent size of things, ``size_px = f size_m / z``, so its depth is only right for the focal length it was
trained with. The network predicts the depth a camera of focal length ``focal_px`` *in network-input pixels* would
see (:attr:`DepthNetConfig.focal_px`; the default 231 px is CAMERA25's 577.5 px at 640 px wide, the generator's
camera, resized to 256 px). Training scales each frame's target by ``focal_px / f`` and inference scales the
prediction by ``f / focal_px``, with ``f = sqrt(fx sx * fy sy)`` the image's focal length after the resize to the
network (``sx = input_width / W``, ``sy = input_height / H``). Same image, twice the focal length: twice the depth.
For the synthetic camera the factor is 1; for REAL275 (fx 591 px) it is 1.023.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import monodiff9d
from monodiff9d.config_check import check_types
from monodiff9d.data.codecs import MAX_DEPTH_M
from monodiff9d.devices import resolve_device
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.io import atomic_torch_save, float32_state_dict, safe_torch_load
from monodiff9d.model.weights import FORMAT as POSE_FORMAT
from monodiff9d.model.weights import TRAIN_FORMAT as POSE_TRAIN_FORMAT
from monodiff9d.perception.base import check_depth_output

__all__ = [
    "DEPTH_FORMAT",
    "DEPTH_TRAIN_FORMAT",
    "ENCODERS",
    "DepthNet",
    "DepthNetConfig",
    "SyntheticTrainedDepth",
    "focal_in_net_pixels",
    "load_depth_net",
    "net_input_rgb",
    "read_depth_checkpoint",
    "save_depth_weights",
]

#: A weights file: ``{'format', 'version', 'model': state_dict, 'config': DepthNetConfig dict, 'training': {...}}``.
DEPTH_FORMAT = "monodiff9d-depth-weights-v1"
#: A training checkpoint of :mod:`~monodiff9d.training.depth`: the training harness's layout
#: (:mod:`monodiff9d.training.checkpoint`), the whole training config under ``config`` (the network's in its
#: ``net``), the provenance under ``provenance``.
DEPTH_TRAIN_FORMAT = "monodiff9d-depth-train-v2"
#: The training checkpoints of earlier versions: ``config`` was the network's config, the provenance ``training``.
#: Their weights still load; a run cannot resume from them.
DEPTH_TRAIN_FORMAT_V1 = "monodiff9d-depth-train-v1"
ENCODERS: tuple[str, ...] = ("efficientnet_lite0", "tiny_cnn")
#: Channels of the five EfficientNet-Lite0 levels (strides 2, 4, 8, 16, 32).
LITE0_LEVEL_WIDTHS = (16, 24, 40, 112, 320)
#: Block stages of EfficientNet-Lite0 (``net.blocks[i]``) that end at each level.
_LITE0_LEVEL_STAGES = ((0,), (1,), (2,), (3, 4), (5, 6))
#: CAMERA25's focal length (577.5 px at 640 px wide) at the default network width (256 px).
DEFAULT_FOCAL_PX = 577.5 * 256 / 640


@dataclass(frozen=True)
class DepthNetConfig:
    """The depth network; saved in every checkpoint.

    Attributes:
        encoder: ``efficientnet_lite0`` or ``tiny_cnn``.
        pretrained: start the Lite0 encoder from the packaged ImageNet weights when training starts (read by the
            trainer only; building a network never reads a file).
        tiny_cnn_widths: the five stage widths of the ``tiny_cnn`` encoder.
        decoder_widths: the decoder's five widths, deepest level (stride 32) first.
        input_width, input_height: the network input, pixels (>= 32; multiples of 32 waste nothing).
        min_depth, max_depth: the output range, metres.
        focal_px: the focal length, in network-input pixels, of the camera the network predicts depth for (see
            the module docstring).
    """

    encoder: str = "efficientnet_lite0"
    pretrained: bool = True
    tiny_cnn_widths: tuple[int, ...] = (16, 32, 64, 96, 128)
    decoder_widths: tuple[int, ...] = (128, 96, 64, 32, 16)
    input_width: int = 256
    input_height: int = 192
    min_depth: float = 0.1
    max_depth: float = 10.0
    focal_px: float = DEFAULT_FOCAL_PX

    def __post_init__(self) -> None:
        check_types(self, "net.")  # every field against its annotation, the config key named
        if self.encoder not in ENCODERS:
            raise ValueError(f"net.encoder: expected one of {ENCODERS}, got {self.encoder!r}")
        for name in ("tiny_cnn_widths", "decoder_widths"):
            widths = tuple(getattr(self, name))
            if len(widths) != 5 or not all(isinstance(w, int) and w > 0 for w in widths):
                raise ValueError(f"net.{name}: expected five positive integers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, widths)
        for name in ("input_width", "input_height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 32):
                raise ValueError(f"net.{name}: expected an integer >= 32 (five stride-2 levels), got {v!r}")
        # MAX_DEPTH_M: every depth map is refused beyond it, so a network trained to predict farther could not be used
        if not 0 < self.min_depth < self.max_depth <= MAX_DEPTH_M:
            raise ValueError(
                f"net: expected 0 < min_depth < max_depth <= {MAX_DEPTH_M:g} (metres), got {self.min_depth}, "
                f"{self.max_depth}"
            )
        if not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"net.focal_px: expected a positive focal length in pixels, got {self.focal_px}")

    @property
    def input_size(self) -> tuple[int, int]:
        """``(height, width)`` of the network input."""
        return self.input_height, self.input_width

    def encoder_widths(self) -> tuple[int, ...]:
        return LITE0_LEVEL_WIDTHS if self.encoder == "efficientnet_lite0" else self.tiny_cnn_widths

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "net") -> DepthNetConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; expected some of {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# --------------------------------------------------------------------------------------------------------------
# The network


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class _TinyEncoder(nn.Module):
    """Five stages of (3x3 stride-2 conv-BN-ReLU, 3x3 conv-BN-ReLU); features at strides 2..32. Input in [0, 1]."""

    def __init__(self, widths: tuple[int, ...]) -> None:
        super().__init__()
        dims = (3, *widths)
        self.stages = nn.ModuleList(
            nn.Sequential(_conv_bn_relu(a, b, 2), _conv_bn_relu(b, b)) for a, b in itertools.pairwise(dims)
        )
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = (x - self.mean) / self.std
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class _Lite0Encoder(nn.Module):
    """EfficientNet-Lite0 without its head, cut into five levels. Input in [0, 1]: converted to TensorFlow's
    ``(255 x - 127) / 128``, the range of the ImageNet weights.

    ``backbone`` is a :class:`~monodiff9d.model.backbones.EfficientNetLite0` (timm's ``tf_efficientnet_lite0``)
    with the 1280-channel head replaced by identities; its own ImageNet-normalised-input conversion is bypassed (the
    input here is in [0, 1]). :meth:`load_imagenet` loads the packaged weights into a full EfficientNetLite0 through
    :func:`~monodiff9d.model.backbones.load_pretrained_backbone` (every key and shape checked) and copies every
    tensor this encoder has.
    """

    def __init__(self) -> None:
        super().__init__()
        from monodiff9d.model.backbones import EfficientNetLite0

        self.backbone = EfficientNetLite0()
        self.drop_head()

    def drop_head(self) -> None:
        net = self.backbone.net
        net.conv_head, net.bn2 = nn.Identity(), nn.Identity()

    def load_imagenet(self) -> Path:
        """The packaged ImageNet weights (checked key for key); returns the file read."""
        from monodiff9d.model.backbones import EfficientNetLite0, load_pretrained_backbone

        full = EfficientNetLite0()
        path = load_pretrained_backbone(full, "efficientnet_lite0")
        own = self.backbone.net.state_dict()
        self.backbone.net.load_state_dict({k: v for k, v in full.net.state_dict().items() if k in own}, strict=True)
        return path

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        net = self.backbone.net
        x = (x * 255.0 - 127.0) / 128.0
        x = net.bn1(net.conv_stem(x))
        feats = []
        for stages in _LITE0_LEVEL_STAGES:
            for i in stages:
                x = net.blocks[i](x)
            feats.append(x)
        return feats


class DepthNet(nn.Module):
    """``(B, 3, h, w)`` RGB in [0, 1] at the network size -> ``(B, 1, h, w)`` depth in metres for the camera of
    focal length :attr:`DepthNetConfig.focal_px` (see the module docstring). Randomly initialised: nothing is
    read (see :meth:`load_imagenet`)."""

    def __init__(self, config: DepthNetConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder: nn.Module = (
            _Lite0Encoder() if config.encoder == "efficientnet_lite0" else _TinyEncoder(config.tiny_cnn_widths)
        )
        enc = config.encoder_widths()
        dec = config.decoder_widths
        self.bottleneck = _conv_bn_relu(enc[4], dec[0])
        self.up = nn.ModuleList(_conv_bn_relu(dec[i - 1] + enc[4 - i], dec[i]) for i in range(1, 5))
        self.head = nn.Conv2d(dec[4], 1, 3, padding=1)
        self.log_min = math.log(config.min_depth)
        self.log_range = math.log(config.max_depth) - self.log_min

    def load_imagenet(self) -> Path | None:
        """Start the Lite0 encoder from the packaged ImageNet weights (None for ``tiny_cnn``, which has none)."""
        return self.encoder.load_imagenet() if isinstance(self.encoder, _Lite0Encoder) else None

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.encoder.parameters())

    def decoder_parameters(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if not n.startswith("encoder.")]

    def log_depth(self, x: torch.Tensor) -> torch.Tensor:
        """Natural-log depth ``(B, 1, h, w)``."""
        h, w = x.shape[-2:]
        feats = self.encoder(x)
        y = self.bottleneck(feats[4])
        for i, conv in enumerate(self.up, start=1):
            skip = feats[4 - i]
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = conv(torch.cat([y, skip], dim=1))
        z = self.head(y)
        z = F.interpolate(z, size=(h, w), mode="bilinear", align_corners=False)
        return self.log_min + self.log_range * torch.sigmoid(z)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.exp(self.log_depth(x))


# --------------------------------------------------------------------------------------------------------------
# Pre- and post-processing (shared by training and inference)


def net_input_rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W, 3) uint8`` RGB -> ``(h, w, 3) uint8`` at ``size = (h, w)``: antialiased bilinear resize, rounded.

    The one resize of both the training frames and the estimator's input."""
    h, w = size
    if image.shape[:2] == (h, w):
        return np.ascontiguousarray(image)
    image = np.ascontiguousarray(image)
    if not image.flags.writeable:  # e.g. a PIL image's buffer; torch.from_numpy wants a writable array
        image = image.copy()
    t = torch.from_numpy(image).permute(2, 0, 1)[None].float()
    t = F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
    return t[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def focal_in_net_pixels(intrinsics: Intrinsics, image_hw: tuple[int, int], size: tuple[int, int]) -> float:
    """The image's focal length after the resize to the network, ``sqrt(fx sx * fy sy)`` pixels.

    ``image_hw`` is the image's ``(H, W)``; the intrinsics must be those of that image (an image resized without
    its intrinsics would get the wrong metric scale, so a mismatch is an error)."""
    H, W = image_hw
    if (intrinsics.width, intrinsics.height) != (W, H):
        raise ValueError(
            f"intrinsics are for a {intrinsics.width}x{intrinsics.height} image but the image is {W}x{H}; "
            "pass the camera of this image (Intrinsics.scaled after a resize)"
        )
    h, w = size
    return math.sqrt(intrinsics.fx * (w / W) * intrinsics.fy * (h / H))


# --------------------------------------------------------------------------------------------------------------
# Files


def save_depth_weights(path: str | os.PathLike[str], net: DepthNet, training: Mapping[str, Any] | None = None) -> Path:
    """Write a weights file (atomically): the state dict, the :class:`DepthNetConfig` and the provenance."""
    return atomic_torch_save(
        {
            "format": DEPTH_FORMAT,
            "version": monodiff9d.__version__,
            "model": net.state_dict(),
            "config": net.config.to_dict(),
            "training": dict(training or {}),
        },
        path,
    )


def read_depth_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read (safely) and check a weights file or a training checkpoint of the depth network.

    Returns the stored dict with ``config`` as a :class:`DepthNetConfig`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a loadable torch file (e.g. truncated), or not a depth-network checkpoint (the message
            names the file and what it is instead).
    """
    path = Path(path)
    if path.is_dir():
        raise FileNotFoundError(
            f"{path}: is a folder; expected a depth checkpoint file (e.g. <out_dir>/depth_net.pt written by "
            "`monodiff9d train-depth`)"
        )
    obj = safe_torch_load(path)
    fmt = obj.get("format") if isinstance(obj, Mapping) else None
    if fmt not in (DEPTH_FORMAT, DEPTH_TRAIN_FORMAT, DEPTH_TRAIN_FORMAT_V1):
        if fmt in (POSE_FORMAT, POSE_TRAIN_FORMAT):
            what = "a MonoDiff9D pose-network checkpoint"
        elif isinstance(obj, Mapping) and fmt is None:
            what = "a file with no 'format' field (a bare state dict?)"
        else:
            what = f"format {fmt!r}" if fmt is not None else f"a {type(obj).__name__}"
        raise ValueError(
            f"{path}: not a depth-network checkpoint ({what}); expected format {DEPTH_FORMAT!r} or "
            f"{DEPTH_TRAIN_FORMAT!r}, written by `monodiff9d train-depth`"
        )
    for key in ("model", "config"):
        if not isinstance(obj.get(key), Mapping):
            raise ValueError(f"{path}: field {key!r} is missing or not a dict")
    net, training = obj["config"], obj.get("training")
    if fmt == DEPTH_TRAIN_FORMAT:  # the whole training config; the network's is its 'net' section
        net, training = net.get("net"), obj.get("provenance")
        if not isinstance(net, Mapping):
            raise ValueError(f"{path}: the training config has no 'net' section")
    try:
        config = DepthNetConfig.from_dict(net, source=f"{path}: config")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad network config ({e})") from e
    return {**obj, "config": config, "training": dict(training or {})}


def load_depth_net(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> tuple[DepthNet, dict]:
    """The network a checkpoint describes with its weights (strict), in eval mode, and the checkpoint dict."""
    ck = read_depth_checkpoint(path)
    # built for real (not on the meta device): the non-persistent buffers (input normalisation) must exist
    net = DepthNet(ck["config"])
    try:
        net.load_state_dict(float32_state_dict(ck["model"], path), strict=True)
    except RuntimeError as e:  # missing / unexpected keys, shapes: torch lists them
        raise ValueError(f"{path}: the weights do not match the network config stored with them ({e})") from e
    return net.to(device).eval(), ck


# --------------------------------------------------------------------------------------------------------------
# The estimator


class SyntheticTrainedDepth:
    """The ``synthetic-trained`` depth estimator: :class:`DepthNet` loaded from a checkpoint of
    ``monodiff9d train-depth``; ``(H, W, 3) uint8`` RGB + the camera -> ``(H, W) float32`` metres.

    Args:
        checkpoint: the weights file (``<out_dir>/depth_net.pt``) or a training checkpoint
            (``<out_dir>/checkpoints/last.pt``).
        device: ``cpu`` (default) or ``cuda[:i]``.
        flip_average: average with the prediction on the mirrored image (twice the compute).
        batch_size: images per forward pass in :meth:`estimate_batch` (any sizes share a batch: every image is
            resized to the network size).

    The camera is used (module docstring): the prediction is scaled by ``f / focal_px``, ``f`` the image's focal
    length after the resize to the network.
    """

    name = "synthetic-trained-depth"

    def __init__(
        self,
        checkpoint: str | os.PathLike[str] | None = None,
        *,
        device: str | torch.device = "cpu",
        flip_average: bool = False,
        batch_size: int = 4,
    ) -> None:
        if checkpoint is None:
            raise ValueError(
                "synthetic-trained: checkpoint= is required: a file written by "
                "`monodiff9d train-depth --config configs/depth.yaml` (<out_dir>/depth_net.pt)"
            )
        device = resolve_device(device, f"{self.name}: device")  # before the weights are read
        net, ck = load_depth_net(checkpoint, device)
        self._setup(net, ck, str(checkpoint), device, flip_average, batch_size)

    @classmethod
    def from_network(
        cls,
        net: DepthNet,
        *,
        training: Mapping[str, Any] | None = None,
        device: str | torch.device | None = None,
        flip_average: bool = False,
        batch_size: int = 4,
    ) -> SyntheticTrainedDepth:
        """An estimator on a network in memory (e.g. during training; switched to eval mode by each call)."""
        self = cls.__new__(cls)
        device = device if device is not None else next(net.parameters()).device
        ck = {"format": None, "version": monodiff9d.__version__, "config": net.config, "training": training}
        self._setup(net, ck, None, device, flip_average, batch_size)
        return self

    def _setup(self, net, ck, checkpoint, device, flip_average, batch_size) -> None:
        if not (isinstance(batch_size, int) and batch_size >= 1):
            raise ValueError(f"{self.name}: batch_size: expected a positive integer, got {batch_size!r}")
        self.net = net
        self.checkpoint = Path(checkpoint) if checkpoint is not None else None
        self.device = resolve_device(device, f"{self.name}: device")
        self.flip_average = bool(flip_average)
        self.batch_size = batch_size
        self.config: DepthNetConfig = ck["config"]
        self.metadata: Mapping[str, Any] = MappingProxyType(
            {
                "backend": "synthetic-trained",
                "checkpoint": checkpoint,
                "format": ck["format"],
                "version": ck.get("version"),
                "config": self.config.to_dict(),
                "training": dict(ck.get("training") or {}),
                "input_size": (self.config.input_height, self.config.input_width),
                "focal_px": self.config.focal_px,
                "focal_correction": "depth x f / focal_px, f = sqrt(fx sx * fy sy): the focal length in network pixels",
                "flip_average": self.flip_average,
                "device": str(self.device),
            }
        )

    def _check_image(self, image: Any, i: int | None = None) -> None:
        if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8):
            got = f"{image.dtype} shape {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
            which = "" if i is None else f" {i}"
            raise ValueError(f"{self.name}: image{which}: expected an (H, W, 3) uint8 RGB array, got {got}")

    def preprocess(self, image: np.ndarray) -> torch.Tensor:
        """``(H, W, 3) uint8`` -> the network input ``(3, h, w)`` in [0, 1] on the device."""
        self._check_image(image)
        x = net_input_rgb(image, self.config.input_size)
        return torch.from_numpy(x).to(self.device).permute(2, 0, 1).float() / 255.0

    def __call__(self, image: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """Depth of one image, ``(H, W) float32`` metres along the optical axis."""
        self._check_image(image)
        return self.estimate_batch([image], intrinsics)[0]

    @torch.inference_mode()
    def estimate_batch(
        self, images: Sequence[np.ndarray], intrinsics: Intrinsics | Sequence[Intrinsics]
    ) -> list[np.ndarray]:
        """Depth of several images (any sizes), ``batch_size`` per forward pass; ``intrinsics``: one camera for
        all or one per image."""
        images = list(images)
        cams = [intrinsics] * len(images) if isinstance(intrinsics, Intrinsics) else list(intrinsics)
        if len(cams) != len(images):
            raise ValueError(f"{self.name}: got {len(images)} images but {len(cams)} intrinsics")
        for i, im in enumerate(images):
            self._check_image(im, i)
        size = self.config.input_size
        scales = [
            focal_in_net_pixels(c, im.shape[:2], size) / self.config.focal_px
            for im, c in zip(images, cams, strict=True)
        ]
        self.net.eval()
        out: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            chunk = images[start : start + self.batch_size]
            x = torch.stack([self.preprocess(im) for im in chunk])
            pred = self.net(x)
            if self.flip_average:
                pred = (pred + torch.flip(self.net(torch.flip(x, dims=[-1])), dims=[-1])) / 2
            for j, im in enumerate(chunk):
                d = F.interpolate(pred[j : j + 1], size=im.shape[:2], mode="bilinear", align_corners=False)[0, 0]
                d = d.float().cpu().numpy() * np.float32(scales[start + j])
                out.append(check_depth_output(d, im.shape, self.name))
        return out
