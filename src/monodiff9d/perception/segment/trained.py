"""An instance segmenter trained on the project's own synthetic scenes (``synthetic-trained``).

torchvision's :class:`~torchvision.models.detection.MaskRCNN` (RPN, RoIAlign, box and mask heads) on a
small backbone: EfficientNet-Lite0 (timm's ``tf_efficientnet_lite0``, the same blocks as
:class:`monodiff9d.model.backbones.EfficientNetLite0`, ImageNet weights from the package that ships
them) with torchvision's :class:`~torchvision.ops.FeaturePyramidNetwork` on three of its stages
(strides 8, 16, 32, plus a max-pooled stride-64 level). 7 classes: background and the six NOCS
categories (ids 1..6 are the NOCS ids). Sized for a CPU: the image is resized to ``min_size`` ..
``max_size`` (320 .. 427 for a 640 x 480 frame, half the pixels of the NOCS Mask R-CNN's input),
FPN and heads are narrow, the backbone's BatchNorm is frozen and its first stages are not trained.

Input normalisation: the Lite0 ImageNet weights expect TensorFlow's ``(pixel - 127) / 128``, so the
detector's transform normalises ``[0, 1]`` pixels with mean ``127/255`` and std ``128/255`` (exactly
that map) instead of ImageNet mean/std.

:class:`SyntheticTrainedSegmenter` loads a checkpoint written by ``monodiff9d train-segmenter``
(:mod:`monodiff9d.training.segmenter`) with ``torch.load(weights_only=True)`` and implements
the :class:`~monodiff9d.perception.Segmenter` protocol. Nothing is downloaded, ever.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import monodiff9d
from monodiff9d.config_check import check_types
from monodiff9d.data.categories import category
from monodiff9d.devices import resolve_device
from monodiff9d.io import atomic_torch_save, float32_state_dict, safe_torch_load
from monodiff9d.perception.base import Instance

__all__ = [
    "NUM_CLASSES",
    "SEGMENTER_NAME",
    "TRAIN_FORMAT",
    "WEIGHTS_FORMAT",
    "SegmenterNetConfig",
    "SyntheticTrainedSegmenter",
    "build_segmenter_net",
    "load_segmenter_net",
    "predict_instances",
    "read_segmenter_checkpoint",
    "save_segmenter_weights",
    "xyxy_to_box",
]

#: Background + the six NOCS categories (bottle, bowl, camera, can, laptop, mug): label k is NOCS id k.
NUM_CLASSES = 7
SEGMENTER_NAME = "synthetic-trained-maskrcnn"
#: A weights file: ``{'format', 'version', 'model', 'config' (the net), 'provenance', 'step'}``.
WEIGHTS_FORMAT = "monodiff9d-segmenter-v1"
#: A training checkpoint (:mod:`~monodiff9d.training.segmenter`): the same ``model``, the
#: whole training config under ``config`` (the net under ``config['net']``), optimiser, scheduler, RNG.
TRAIN_FORMAT = "monodiff9d-segmenter-train-v1"
#: Output channels of EfficientNet-Lite0's seven block stages (strides 2, 4, 8, 16, 16, 32, 32).
LITE0_STAGE_CHANNELS = (16, 24, 40, 80, 112, 192, 320)
LITE0_STAGE_STRIDES = (2, 4, 8, 16, 16, 32, 32)
#: TensorFlow's EfficientNet-Lite preprocessing ``(255 x - 127) / 128`` as a mean/std on [0, 1] pixels.
TF_MEAN, TF_STD = 127.0 / 255.0, 128.0 / 255.0
BACKBONES = ("efficientnet_lite0",)


def _tuple(v: Any) -> Any:
    return tuple(_tuple(x) for x in v) if isinstance(v, list | tuple) else v


@dataclass(frozen=True)
class SegmenterNetConfig:
    """The detector's architecture and its fixed inference settings (saved in every checkpoint).

    Attributes:
        backbone: ``efficientnet_lite0``.
        feature_stages: Lite0 block stages (0..6) whose outputs feed the FPN, in increasing stride;
            the default (2, 4, 6) are strides 8, 16, 32 (40, 112, 320 channels). The FPN adds one
            max-pooled level, so ``anchor_sizes`` has ``len(feature_stages) + 1`` entries.
        frozen_stages: the stem and the first ``frozen_stages`` block stages get no gradient
            (torchvision's ``trainable_layers`` idea); BatchNorm is frozen in the whole backbone.
        fpn_channels: width of the FPN and of the RoI heads' convolutions.
        anchor_sizes: anchor sizes (pixels of the resized image) per FPN level, the same count per level.
        aspect_ratios: anchor aspect ratios (height / width), shared by every level.
        min_size, max_size: torchvision's resize: the short side to ``min_size`` unless the long
            side would exceed ``max_size`` (320 / 427: a 640 x 480 frame becomes 427 x 320).
        box_head_dim: width of the two-layer box head (torchvision's default is 1024).
        mask_head_layers: 3x3 convolutions of the mask head (torchvision's default is 4 x 256 wide).
        rpn_*: proposals kept before / after NMS per image in training and at test time, and the
            anchors sampled per image for the RPN loss.
        box_batch_size_per_image: RoIs sampled per image for the box / mask losses.
        box_score_thresh, box_nms_thresh, detections_per_image: the box head's post-processing
            (the segmenter's ``score_threshold`` / ``max_detections`` replace the first and the last).
    """

    backbone: str = "efficientnet_lite0"
    feature_stages: tuple[int, ...] = (2, 4, 6)
    frozen_stages: int = 3
    fpn_channels: int = 96
    anchor_sizes: tuple[tuple[int, ...], ...] = ((16, 24), (32, 48), (64, 96), (128, 224))
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    min_size: int = 320
    max_size: int = 427
    box_head_dim: int = 256
    mask_head_layers: int = 4
    rpn_pre_nms_top_n_train: int = 1000
    rpn_post_nms_top_n_train: int = 500
    rpn_pre_nms_top_n_test: int = 500
    rpn_post_nms_top_n_test: int = 300
    rpn_batch_size_per_image: int = 128
    box_batch_size_per_image: int = 128
    box_score_thresh: float = 0.05
    box_nms_thresh: float = 0.5
    detections_per_image: int = 30

    def __post_init__(self) -> None:
        for name in ("feature_stages", "anchor_sizes", "aspect_ratios"):
            object.__setattr__(self, name, _tuple(getattr(self, name)))
        check_types(self, "net.")  # every field against its annotation, the config key named
        if self.backbone not in BACKBONES:
            raise ValueError(f"net.backbone: expected one of {BACKBONES}, got {self.backbone!r}")
        st = self.feature_stages
        if not st or any(not 0 <= s <= 6 for s in st) or list(st) != sorted(set(st)):
            raise ValueError(f"net.feature_stages: expected increasing Lite0 stages in 0..6, got {st}")
        strides = [LITE0_STAGE_STRIDES[s] for s in st]
        if len(set(strides)) != len(strides):
            raise ValueError(f"net.feature_stages: stages {st} share a stride ({strides}); pick one per stride")
        if not 0 <= self.frozen_stages <= st[-1] + 1:
            raise ValueError(f"net.frozen_stages: expected 0..{st[-1] + 1}, got {self.frozen_stages}")
        if len(self.anchor_sizes) != len(st) + 1:
            raise ValueError(
                f"net.anchor_sizes: expected {len(st) + 1} levels (the FPN's {len(st)} stages and its pooled "
                f"level), got {len(self.anchor_sizes)}"
            )
        if len({len(a) for a in self.anchor_sizes}) != 1 or any(v <= 0 for a in self.anchor_sizes for v in a):
            raise ValueError(
                f"net.anchor_sizes: expected positive sizes, the same count per level, got {self.anchor_sizes}"
            )
        if not self.aspect_ratios or any(r <= 0 for r in self.aspect_ratios):
            raise ValueError(f"net.aspect_ratios: expected positive ratios, got {self.aspect_ratios}")
        if not 16 <= self.min_size <= self.max_size:
            raise ValueError(f"net: expected 16 <= min_size <= max_size, got {self.min_size}, {self.max_size}")
        for name in (
            "fpn_channels",
            "box_head_dim",
            "mask_head_layers",
            "rpn_pre_nms_top_n_train",
            "rpn_post_nms_top_n_train",
            "rpn_pre_nms_top_n_test",
            "rpn_post_nms_top_n_test",
            "rpn_batch_size_per_image",
            "box_batch_size_per_image",
            "detections_per_image",
        ):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"net.{name}: expected a positive integer, got {v!r}")
        if not 0.0 <= self.box_score_thresh < 1.0 or not 0.0 < self.box_nms_thresh <= 1.0:
            raise ValueError("net: expected 0 <= box_score_thresh < 1 and 0 < box_nms_thresh <= 1")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "net") -> SegmenterNetConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; expected some of {sorted(known)}")
        return cls(**{k: _tuple(v) for k, v in d.items()})


class Lite0FPN(nn.Module):
    """EfficientNet-Lite0's stem and block stages, then an FPN: ``(B, 3, H, W)`` (TF-normalised) ->
    ``OrderedDict('0', '1', ..., 'pool')`` of ``fpn_channels`` maps (what torchvision's detectors take).

    Args:
        config: the net.
        weights: ``None`` (random), ``"imagenet"`` (the packaged ImageNet weights) or a Lite0 weights
            file, read by :func:`monodiff9d.model.backbones.load_pretrained_backbone` (every key checked).
    """

    def __init__(self, config: SegmenterNetConfig, weights: str | os.PathLike[str] | None = None) -> None:
        super().__init__()
        from timm.layers import freeze_batch_norm_2d
        from torchvision.ops import FeaturePyramidNetwork
        from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

        from monodiff9d.model.backbones import EfficientNetLite0, load_pretrained_backbone

        lite = EfficientNetLite0()
        if weights is not None:
            load_pretrained_backbone(lite, "efficientnet_lite0", None if str(weights) == "imagenet" else weights)
        net = lite.net
        self.stages = tuple(config.feature_stages)
        # BatchNorm frozen (running statistics and affine as loaded): detection batches of 2-4 images
        # are too small to estimate them. timm's frozen BatchNormAct2d keeps the ReLU6.
        self.stem = freeze_batch_norm_2d(nn.Sequential(net.conv_stem, net.bn1))
        self.blocks = freeze_batch_norm_2d(nn.Sequential(*list(net.blocks)[: self.stages[-1] + 1]))
        for m in [self.stem, *list(self.blocks)[: config.frozen_stages]]:
            for p in m.parameters():
                p.requires_grad_(False)
        self.fpn = FeaturePyramidNetwork(
            [LITE0_STAGE_CHANNELS[s] for s in self.stages], config.fpn_channels, extra_blocks=LastLevelMaxPool()
        )
        self.out_channels = config.fpn_channels
        # channels_last: oneDNN's kernels. In the default layout the backward of the 5x5 depthwise
        # convolutions takes a slow path on the CPU (measured: ~7 s each for a batch of two 427 x 320
        # images, against ~0.06 s channels_last); the outputs are the same up to float rounding.
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        x = self.stem(x.contiguous(memory_format=torch.channels_last))
        feats: OrderedDict[str, torch.Tensor] = OrderedDict()
        for i, stage in enumerate(self.blocks):
            x = stage(x)
            if i in self.stages:
                feats[str(len(feats))] = x
        return self.fpn(feats)


def build_segmenter_net(
    config: SegmenterNetConfig, backbone_weights: str | os.PathLike[str] | None = None
) -> nn.Module:
    """The Mask R-CNN of ``config`` (randomly initialised heads; backbone from ``backbone_weights``,
    see :class:`Lite0FPN`). Nothing is downloaded."""
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
    from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
    from torchvision.models.detection.rpn import RPNHead
    from torchvision.ops import MultiScaleRoIAlign

    c = config
    backbone = Lite0FPN(c, backbone_weights)
    C = c.fpn_channels
    anchors = AnchorGenerator(sizes=c.anchor_sizes, aspect_ratios=(c.aspect_ratios,) * len(c.anchor_sizes))
    names = [str(i) for i in range(len(c.feature_stages))]
    box_predictor = FastRCNNPredictor(c.box_head_dim, NUM_CLASSES)
    mask_predictor = MaskRCNNPredictor(C, C, NUM_CLASSES)
    # Detectron2's start for the output layers (small logits and box deltas): torchvision's default
    # (Kaiming) starts the mask logits at |x| ~ 10, a first mask loss of ~5 instead of ln 2.
    for layer, std in ((box_predictor.cls_score, 0.01), (box_predictor.bbox_pred, 0.001)):
        nn.init.normal_(layer.weight, std=std)
        nn.init.zeros_(layer.bias)
    nn.init.normal_(mask_predictor.mask_fcn_logits.weight, std=0.001)
    nn.init.zeros_(mask_predictor.mask_fcn_logits.bias)
    return MaskRCNN(
        backbone,
        num_classes=None,
        min_size=c.min_size,
        max_size=c.max_size,
        image_mean=[TF_MEAN] * 3,
        image_std=[TF_STD] * 3,
        rpn_anchor_generator=anchors,
        rpn_head=RPNHead(C, anchors.num_anchors_per_location()[0]),
        rpn_pre_nms_top_n_train=c.rpn_pre_nms_top_n_train,
        rpn_post_nms_top_n_train=c.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=c.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_test=c.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=c.rpn_batch_size_per_image,
        box_roi_pool=MultiScaleRoIAlign(names, output_size=7, sampling_ratio=2),
        box_head=TwoMLPHead(C * 7 * 7, c.box_head_dim),
        box_predictor=box_predictor,
        box_score_thresh=c.box_score_thresh,
        box_nms_thresh=c.box_nms_thresh,
        box_detections_per_img=c.detections_per_image,
        box_batch_size_per_image=c.box_batch_size_per_image,
        mask_roi_pool=MultiScaleRoIAlign(names, output_size=14, sampling_ratio=2),
        mask_head=MaskRCNNHeads(C, [C] * c.mask_head_layers, 1),
        mask_predictor=mask_predictor,
    )


# ---------------------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------------------


def save_segmenter_weights(
    path: str | os.PathLike[str],
    model: nn.Module,
    config: SegmenterNetConfig,
    provenance: Mapping[str, Any] | None = None,
    step: int | None = None,
) -> Path:
    """Write a weights file (:data:`WEIGHTS_FORMAT`) atomically; returns ``path``."""
    obj = {
        "format": WEIGHTS_FORMAT,
        "version": monodiff9d.__version__,
        "model": model.state_dict(),
        "config": config.to_dict(),
        "provenance": dict(provenance or {}),
        "step": None if step is None else int(step),
    }
    return atomic_torch_save(obj, path)


def read_segmenter_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a segmenter weights file or training checkpoint safely (``weights_only=True``).

    Returns ``{'model': state_dict, 'config': SegmenterNetConfig, 'provenance': dict, 'step', 'format', ...}``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a torch file (truncated, corrupt), not a segmenter checkpoint (another
            format, e.g. MonoDiff9D pose weights), or a malformed one; the message names the file.
    """
    obj = safe_torch_load(path)
    fmt = obj.get("format") if isinstance(obj, Mapping) else None
    if fmt not in (WEIGHTS_FORMAT, TRAIN_FORMAT):
        got = fmt if isinstance(obj, Mapping) else type(obj).__name__
        raise ValueError(
            f"{path}: not a synthetic-trained segmenter checkpoint (expected format {WEIGHTS_FORMAT!r} or "
            f"{TRAIN_FORMAT!r}, got {got!r}); make one with `monodiff9d train-segmenter`"
        )
    for key in ("model", "config"):
        if not isinstance(obj.get(key), Mapping):
            raise ValueError(f"{path}: field {key!r} is missing or not a dict")
    cfg = obj["config"]
    if fmt == TRAIN_FORMAT:
        cfg = cfg.get("net")
        if not isinstance(cfg, Mapping):
            raise ValueError(f"{path}: the training config has no 'net' section")
    try:
        net_config = SegmenterNetConfig.from_dict(cfg, source=f"{path}: net config")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: invalid net config ({e})") from None
    provenance = obj.get("provenance") or obj.get("extra", {}).get("provenance") or {}
    return {**obj, "config": net_config, "provenance": dict(provenance)}


def load_segmenter_net(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """The detector of a checkpoint, weights loaded (strict), in eval mode; and the checkpoint dict."""
    ck = read_segmenter_checkpoint(path)
    model = build_segmenter_net(ck["config"])
    try:
        model.load_state_dict(float32_state_dict(ck["model"], path), strict=True)
    except RuntimeError as e:  # missing / unexpected keys, shape mismatches
        raise ValueError(f"{path}: the weights do not fit the net config it records ({e})") from None
    return model.to(device).eval(), ck


# ---------------------------------------------------------------------------------------------------
# Inference
# ---------------------------------------------------------------------------------------------------


def xyxy_to_box(xyxy: Sequence[float], height: int, width: int) -> tuple[int, int, int, int]:
    """torchvision's float ``(x1, y1, x2, y2)`` (continuous pixel edges) -> the project's int
    ``(y1, x1, y2, x2)`` with exclusive ends: the pixels the box touches, clipped to the image."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    iy1 = min(max(math.floor(y1), 0), height)
    ix1 = min(max(math.floor(x1), 0), width)
    iy2 = min(max(math.ceil(y2), iy1), height)
    ix2 = min(max(math.ceil(x2), ix1), width)
    return iy1, ix1, iy2, ix2


def image_tensor(image: np.ndarray, source: str = "image") -> torch.Tensor:
    """``(H, W, 3) uint8`` RGB -> ``(3, H, W)`` float32 in [0, 1]; ``ValueError`` for anything else."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"{source}: expected an (H, W, 3) uint8 RGB image, got {a.dtype} shape {a.shape}")
    return torch.tensor(a).permute(2, 0, 1).float().div_(255.0)


@torch.inference_mode()
def predict_instances(
    model: nn.Module, images: Sequence[np.ndarray], mask_threshold: float = 0.5, device: str | torch.device = "cpu"
) -> list[list[Instance]]:
    """Run the detector (in eval mode) on ``(H, W, 3) uint8`` images -> :class:`Instance` lists,
    highest score first. Masks are thresholded at image size (torchvision pastes them there); a
    detection whose mask comes out empty is dropped (nothing to estimate a pose from)."""
    model.eval()
    tensors = [image_tensor(im).to(device) for im in images]
    outputs = model(tensors)
    result = []
    for im, out in zip(images, outputs, strict=True):
        H, W = im.shape[:2]
        masks = (out["masks"][:, 0] > mask_threshold).cpu().numpy()
        boxes, labels, scores = (out[k].cpu().numpy() for k in ("boxes", "labels", "scores"))
        insts = []
        for k in np.argsort(-scores, kind="stable"):
            if not masks[k].any() or not 1 <= labels[k] < NUM_CLASSES:
                continue
            insts.append(Instance(int(labels[k]), float(scores[k]), masks[k], xyxy_to_box(boxes[k], H, W)))
        result.append(insts)
    return result


def _device(device: str | torch.device | None) -> torch.device:
    return resolve_device(device, f"{SEGMENTER_NAME}: device")


class SyntheticTrainedSegmenter:
    """The Mask R-CNN trained by ``monodiff9d train-segmenter`` as a :class:`~monodiff9d.perception.Segmenter`.

    Args:
        checkpoint: a weights file (``<out_dir>/segmenter.pt``) or a training checkpoint
            (``<out_dir>/checkpoints/last.pt``) of ``monodiff9d train-segmenter``.
        score_threshold: detections below this score are dropped (inside the box head, before NMS).
        mask_threshold: the mask probability above which a pixel is the object's.
        max_detections: at most this many instances per image (the highest scores).
        device: ``"cpu"``, ``"cuda"``, ...; None: CUDA when available, else the CPU.

    Calling it on an ``(H, W, 3) uint8`` RGB image gives the :class:`Instance` list (NOCS category
    ids 1..6, ``(H, W)`` masks, ``(y1, x1, y2, x2)`` exclusive int boxes from the detector's boxes),
    highest score first. Inference is deterministic on a given device and thread count.
    """

    name = SEGMENTER_NAME

    def __init__(
        self,
        checkpoint: str | os.PathLike[str],
        score_threshold: float = 0.5,
        mask_threshold: float = 0.5,
        max_detections: int = 20,
        device: str | torch.device | None = None,
    ) -> None:
        if not 0.0 <= float(score_threshold) <= 1.0:
            raise ValueError(f"score_threshold: expected a value in [0, 1], got {score_threshold}")
        if not 0.0 < float(mask_threshold) < 1.0:
            raise ValueError(f"mask_threshold: expected a value in (0, 1), got {mask_threshold}")
        if not isinstance(max_detections, int) or max_detections < 1:
            raise ValueError(f"max_detections: expected a positive integer, got {max_detections!r}")
        self.checkpoint = Path(checkpoint)
        self.device = _device(device)
        self.model, ck = load_segmenter_net(self.checkpoint, self.device)
        self.config: SegmenterNetConfig = ck["config"]
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.max_detections = max_detections
        heads = self.model.roi_heads
        heads.score_thresh = self.score_threshold
        heads.detections_per_img = max_detections
        self.metadata: dict[str, Any] = {
            "checkpoint": str(self.checkpoint),
            "format": ck["format"],
            "step": ck.get("step"),
            "version": ck.get("version"),
            "config": self.config.to_dict(),
            "provenance": ck["provenance"],
            "score_threshold": self.score_threshold,
            "mask_threshold": self.mask_threshold,
            "max_detections": max_detections,
            "device": str(self.device),
            "classes": {k: category(k).name for k in range(1, NUM_CLASSES)},
        }

    def __call__(self, image: np.ndarray) -> list[Instance]:
        image_tensor(image, self.name)  # validates before the model sees it
        return predict_instances(self.model, [image], self.mask_threshold, self.device)[0]

    def __repr__(self) -> str:
        return f"SyntheticTrainedSegmenter({str(self.checkpoint)!r}, device={str(self.device)!r})"
