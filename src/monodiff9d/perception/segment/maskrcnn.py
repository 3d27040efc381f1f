"""A torchvision Mask R-CNN (ResNet-50 FPN) as a :class:`~monodiff9d.perception.Segmenter`: backend ``maskrcnn``.

::

    seg = perception.segmenter("maskrcnn", weights="nocs_maskrcnn.pth")              # NOCS classes
    seg = perception.segmenter("maskrcnn", weights="maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth")  # COCO
    instances = seg(rgb)                       # (H, W, 3) uint8 RGB -> list[Instance]
    per_image = seg.segment_batch([rgb0, rgb1])

The weights are a local ``torch.save``'d state_dict (``.pth`` / ``.pt``), read with
``torch.load(weights_only=True)``: no code in the file runs. Nothing is downloaded. Two kinds are known:

* **NOCS classes** (``classes="nocs"``): 7 outputs, background + the NOCS ids 1..6 (bottle, bowl, camera,
  can, laptop, mug, the order of the NOCS results files); a model you trained, e.g. with torchvision's
  detection reference scripts (their ``{"model": ..., "optimizer": ..., "args": ...}`` checkpoints load
  too: the ``model`` or ``state_dict`` entry is used).
* **COCO classes** (``classes="coco"``): torchvision's own COCO weights, ``maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth``
  (v1) or ``maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth`` (v2; usually found in ``~/.cache/torch/hub/checkpoints``
  once torchvision has downloaded them). 91 outputs, mapped to NOCS: COCO ``bottle`` (44) -> bottle,
  ``bowl`` (51) -> bowl, ``cup`` (47) -> mug, ``laptop`` (73) -> laptop (:data:`COCO_TO_NOCS`); every other
  COCO class is dropped. **camera and can have no COCO class: a COCO model never detects them**
  (:data:`COCO_UNDETECTABLE`; the segmenter's ``metadata["undetectable"]`` says so).

``classes`` defaults to what the file holds (7 outputs: NOCS, 91: COCO); a mapping ``{model label: NOCS
category}`` serves any other label set. The architecture (``arch``: ``"v1"``, ``maskrcnn_resnet50_fpn``, or
``"v2"``, ``maskrcnn_resnet50_fpn_v2``) is read from the keys. Every key and shape of the file must match the
architecture: a file that does not is refused with an error naming it.

Post-processing, after torchvision's own (per-class NMS at IoU 0.5, scores above ``score_threshold``):
labels mapped to NOCS categories (others dropped), an optional extra NMS (``nms_iou``; class-agnostic by
default, so one object found as two classes is kept once), masks thresholded at ``mask_threshold`` (detections
whose mask is then empty are dropped), the ``max_detections`` best kept. Masks are ``(H, W)`` bool at the
image's size; boxes the detector's, in the project's ``(y1, x1, y2, x2)`` int convention with exclusive ends
(torchvision's float ``(x1, y1, x2, y2)`` rounded outwards and clipped to the image).

The paper's numbers use the NOCS Mask R-CNN's precomputed masks (backend ``nocs-results``), not this model.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
import torch
from torch import nn
from torchvision.models.detection import maskrcnn_resnet50_fpn, maskrcnn_resnet50_fpn_v2
from torchvision.ops import batched_nms, nms

from monodiff9d.data.categories import CATEGORIES, category
from monodiff9d.devices import resolve_device
from monodiff9d.io import safe_torch_load
from monodiff9d.perception.base import Instance

__all__ = [
    "COCO_TO_NOCS",
    "COCO_UNDETECTABLE",
    "NOCS_LABELS",
    "MaskRCNNSegmenter",
    "detect_arch",
    "postprocess",
    "read_weights",
]

#: torchvision COCO label (index into ``torchvision.models._meta._COCO_CATEGORIES``) -> NOCS class id.
COCO_TO_NOCS: Mapping[int, int] = MappingProxyType({44: 1, 51: 2, 47: 6, 73: 5})  # bottle, bowl, cup->mug, laptop
#: NOCS categories no COCO class stands for: a COCO-trained model never detects them.
COCO_UNDETECTABLE: tuple[str, ...] = ("camera", "can")
#: NOCS-class model label -> NOCS class id (label 0 is the background).
NOCS_LABELS: Mapping[int, int] = MappingProxyType({c.id: c.id for c in CATEGORIES})

NUM_CLASSES = {"nocs": 7, "coco": 91}
_ARCH_KEYS = {"v1": "roi_heads.box_head.fc6.weight", "v2": "roi_heads.box_head.0.0.weight"}
_BUILDERS = {"v1": maskrcnn_resnet50_fpn, "v2": maskrcnn_resnet50_fpn_v2}
_CLS_KEY = "roi_heads.box_predictor.cls_score.weight"


def read_weights(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The state_dict in a weights file: a bare state_dict, or a checkpoint dict with a ``model`` or
    ``state_dict`` entry (torchvision's reference scripts save ``{"model", "optimizer", "args", ...}``;
    their ``argparse.Namespace`` is the one non-tensor object admitted). A ``module.`` prefix (DDP) is removed.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unreadable (truncated, not a torch file, unsafe objects) or not a state_dict; names the file.
    """
    path = Path(path)
    with torch.serialization.safe_globals([argparse.Namespace]):
        obj = safe_torch_load(path, map_location="cpu", mmap=True)
    if isinstance(obj, Mapping):
        for key in ("model", "state_dict"):
            if isinstance(obj.get(key), Mapping):
                obj = obj[key]
                break
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        what = f"a dict with keys {sorted(map(str, obj))[:8]}" if isinstance(obj, Mapping) else type(obj).__name__
        raise ValueError(
            f"{path}: expected a Mask R-CNN state_dict (parameter name -> tensor) or a checkpoint with a "
            f"'model' or 'state_dict' entry, got {what}"
        )
    sd = {str(k): v for k, v in obj.items()}
    if all(k.startswith("module.") for k in sd):
        sd = {k[len("module.") :]: v for k, v in sd.items()}
    return sd


def detect_arch(state_dict: Mapping[str, torch.Tensor], source: str = "state_dict") -> Literal["v1", "v2"]:
    """``"v1"`` (``maskrcnn_resnet50_fpn``: two-FC box head) or ``"v2"`` (``maskrcnn_resnet50_fpn_v2``: conv
    box head), from the box head's keys; ``ValueError`` naming ``source`` for anything else."""
    found = [a for a, k in _ARCH_KEYS.items() if k in state_dict]
    if len(found) != 1 or _CLS_KEY not in state_dict:
        keys = list(state_dict)
        raise ValueError(
            f"{source}: not a torchvision Mask R-CNN ResNet-50 FPN state_dict (expected {_ARCH_KEYS['v1']!r} (v1) "
            f"or {_ARCH_KEYS['v2']!r} (v2) and {_CLS_KEY!r}; its first keys are {keys[:5]}, {len(keys)} in all)"
        )
    return found[0]  # type: ignore[return-value]


def _class_map(classes: str | Mapping[Any, Any] | None, num_classes: int, source: str) -> tuple[str, dict[int, int]]:
    """(classes name, model label -> NOCS id) for a model with ``num_classes`` outputs (background included).

    ``classes`` None classifies the weights by that count: 7 are NOCS-class weights (``"nocs"``, labels 1..6 are
    the NOCS ids), 91 torchvision's COCO weights (``"coco"``, mapped by :data:`COCO_TO_NOCS`); a name must agree
    with the count; a mapping ``{model label: NOCS category name or id}`` is ``"custom"``. ``source`` names the
    file in errors.
    """
    if classes is None:
        classes = next((k for k, n in NUM_CLASSES.items() if n == num_classes), None)
        if classes is None:
            raise ValueError(
                f"{source}: the model has {num_classes} classes; expected 7 (background + the 6 NOCS classes) or "
                "91 (torchvision's COCO labels), or pass classes={model label: NOCS category}"
            )
    if isinstance(classes, str):
        if classes not in NUM_CLASSES:
            raise ValueError(f"classes: expected 'nocs', 'coco' or a mapping model label -> category, got {classes!r}")
        if NUM_CLASSES[classes] != num_classes:
            raise ValueError(
                f"{source}: classes={classes!r} needs a model with {NUM_CLASSES[classes]} classes, the file has "
                f"{num_classes}"
            )
        return classes, dict(NOCS_LABELS if classes == "nocs" else COCO_TO_NOCS)
    if not isinstance(classes, Mapping) or not classes:
        raise ValueError(f"classes: expected 'nocs', 'coco' or a mapping model label -> category, got {classes!r}")
    out = {}
    for label, cat in classes.items():
        lab = int(label)
        if not 1 <= lab < num_classes:
            raise ValueError(f"classes: model label {label!r} is not in 1..{num_classes - 1} ({source})")
        out[lab] = category(cat if isinstance(cat, str) else int(cat)).id
    return "custom", out


def _check_keys(state_dict: Mapping[str, torch.Tensor], expected: Mapping[str, torch.Tensor], source: str) -> None:
    def skip(k: str) -> bool:  # BatchNorm step counters: unused in eval, absent from FrozenBatchNorm files
        return k.endswith("num_batches_tracked")

    missing = [k for k in expected if not skip(k) and k not in state_dict]
    unexpected = [k for k in state_dict if not skip(k) and k not in expected]
    shapes = [
        f"{k}: {tuple(state_dict[k].shape)} in the file, {tuple(v.shape)} expected"
        for k, v in expected.items()
        if not skip(k) and k in state_dict and tuple(state_dict[k].shape) != tuple(v.shape)
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})")
        if shapes:
            parts.append(f"{len(shapes)} shape mismatches (e.g. {shapes[:3]})")
        raise ValueError(f"{source}: does not match the architecture it was read as: {'; '.join(parts)}")


def _to_box(xyxy: np.ndarray, h: int, w: int) -> tuple[int, int, int, int]:
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    y1i = min(max(math.floor(y1), 0), h)
    x1i = min(max(math.floor(x1), 0), w)
    y2i = min(max(math.ceil(y2), y1i), h)
    x2i = min(max(math.ceil(x2), x1i), w)
    return y1i, x1i, y2i, x2i


def postprocess(
    output: Mapping[str, torch.Tensor],
    image_shape: tuple[int, int],
    class_map: Mapping[int, int],
    *,
    score_threshold: float = 0.5,
    nms_iou: float | None = None,
    nms_per_class: bool = False,
    mask_threshold: float = 0.5,
    max_detections: int = 100,
) -> list[Instance]:
    """A torchvision detection output (``boxes`` (N, 4) float ``x1, y1, x2, y2``, ``labels`` (N,), ``scores``
    (N,), ``masks`` (N, 1, H, W) probabilities at image size) -> :class:`Instance` list, best first.

    Labels outside ``class_map`` are dropped, then scores below ``score_threshold``; ``nms_iou``: box NMS
    at that IoU (across classes, or within each NOCS class with ``nms_per_class``); masks are
    ``probability > mask_threshold`` and detections with an empty mask are dropped; at most
    ``max_detections`` are kept.
    """
    h, w = (int(v) for v in image_shape[:2])
    labels = output["labels"].detach().cpu().long()
    scores = output["scores"].detach().cpu().float()
    boxes = output["boxes"].detach().cpu().float().reshape(-1, 4)
    masks = output["masks"]
    if masks.ndim == 4:
        masks = masks[:, 0]
    if tuple(masks.shape[-2:]) != (h, w):
        raise ValueError(f"postprocess: masks are {tuple(masks.shape[-2:])}, the image is {(h, w)}")
    lut = torch.zeros(max([*class_map, int(labels.max()) if labels.numel() else 0]) + 1, dtype=torch.long)
    for lab, cid in class_map.items():
        lut[int(lab)] = int(cid)
    cats = lut[labels] if labels.numel() else labels
    keep = torch.nonzero((cats > 0) & (scores >= score_threshold)).flatten()
    if nms_iou is not None and keep.numel():
        if nms_per_class:
            sub = batched_nms(boxes[keep], scores[keep], cats[keep], float(nms_iou))
        else:
            sub = nms(boxes[keep], scores[keep], float(nms_iou))
        keep = keep[sub]
    # best first; ties keep torchvision's order
    keep = keep[torch.sort(scores[keep], descending=True, stable=True).indices]
    out: list[Instance] = []
    for j in keep.tolist():
        if len(out) >= max_detections:
            break
        mask = (masks[j] > mask_threshold).cpu().numpy()
        if not mask.any():
            continue
        out.append(Instance(int(cats[j]), float(scores[j]), mask, _to_box(boxes[j].numpy(), h, w)))
    return out


def _check_options(
    *,
    arch: str | None,
    score_threshold: float,
    mask_threshold: float,
    nms_iou: float | None,
    max_detections: int,
    rpn_proposals: int,
    batch_size: int,
    min_size: int,
    max_size: int,
) -> None:
    """Refuse an unknown ``arch``, thresholds outside [0, 1], an ``nms_iou`` outside (0, 1], a count that is not
    a positive whole number, and ``max_size < min_size`` (the options of :class:`MaskRCNNSegmenter`)."""
    if arch is not None and arch not in _ARCH_KEYS:
        raise ValueError(f"arch: expected 'v1' (maskrcnn_resnet50_fpn) or 'v2' (_v2) or None, got {arch!r}")
    for name, v in (("score_threshold", score_threshold), ("mask_threshold", mask_threshold)):
        if not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"{name}: expected a value in [0, 1], got {v!r}")
    if nms_iou is not None and not 0.0 < float(nms_iou) <= 1.0:
        raise ValueError(f"nms_iou: expected a value in (0, 1] or None, got {nms_iou!r}")
    counts = {
        "max_detections": max_detections,
        "rpn_proposals": rpn_proposals,
        "batch_size": batch_size,
        "min_size": min_size,
        "max_size": max_size,
    }
    for name, n in counts.items():
        if int(n) != n or n < 1:
            raise ValueError(f"{name}: expected a positive whole number, got {n!r}")
    if max_size < min_size:
        raise ValueError(f"max_size ({max_size}) must be at least min_size ({min_size})")


@dataclass(frozen=True)
class _WeightsFile:
    """A weights file read and classified: ``source`` (its path, for errors and the metadata), the
    ``state_dict``, the architecture ``arch`` and ``num_classes``, the box predictor's outputs with the background
    (7: NOCS classes, 91: torchvision's COCO labels)."""

    source: str
    state_dict: dict[str, torch.Tensor]
    arch: Literal["v1", "v2"]
    num_classes: int


def _read_weights_file(weights: str | os.PathLike[str], arch: str | None) -> _WeightsFile:
    """:func:`read_weights` and :func:`detect_arch` on ``weights``; a given ``arch`` must be the file's."""
    src = str(Path(weights))
    sd = read_weights(src)
    found = detect_arch(sd, src)
    if arch is not None and arch != found:
        raise ValueError(f"{src}: arch={arch!r} was asked for, but the file holds a {found} Mask R-CNN")
    return _WeightsFile(src, sd, found, int(sd[_CLS_KEY].shape[0]))


def _default_bn_eps(classes: str, arch: str) -> float:
    """The backbone BatchNorm epsilon the weights were trained with: 0.0 for torchvision's COCO v1 weights (what
    torchvision sets when it loads them), else PyTorch's 1e-5."""
    return 0.0 if (classes == "coco" and arch == "v1") else 1e-5


def _build_detector(
    w: _WeightsFile,
    *,
    score_threshold: float,
    detections_per_img: int,
    min_size: int,
    max_size: int,
    rpn_proposals: int,
    bn_eps: float,
) -> nn.Module:
    """The torchvision Mask R-CNN of ``w.arch`` with ``w``'s weights (every key and shape checked first), on the
    CPU, in train mode; ``detections_per_img`` is torchvision's ``box_detections_per_img``."""
    model = _BUILDERS[w.arch](
        weights=None,
        weights_backbone=None,
        num_classes=w.num_classes,
        min_size=int(min_size),
        max_size=int(max_size),
        # torchvision keeps float32 scores > box_score_thresh; ours are >= score_threshold
        box_score_thresh=float(np.nextafter(np.float32(score_threshold), np.float32(-np.inf))),
        box_detections_per_img=detections_per_img,
        rpn_pre_nms_top_n_test=int(rpn_proposals),
        rpn_post_nms_top_n_test=int(rpn_proposals),
    )
    _check_keys(w.state_dict, model.state_dict(), w.source)
    # the keys were checked; only BatchNorm step counters may be absent
    model.load_state_dict(w.state_dict, strict=False)
    for m in model.backbone.body.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eps = float(bn_eps)
    return model


def _check_image(image: Any) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"maskrcnn: expected an (H, W, 3) uint8 RGB image, got {a.dtype} shape {a.shape}")
    return a


class MaskRCNNSegmenter:
    """torchvision Mask R-CNN ResNet-50 FPN (v1 or v2) from a local state_dict, NOCS or COCO classes.

    Args:
        weights: the ``.pth`` / ``.pt`` file (required; nothing is downloaded).
        classes: ``"nocs"`` (7 outputs), ``"coco"`` (91, mapped by :data:`COCO_TO_NOCS`), a mapping
            ``{model label: NOCS category name or id}``, or None: from the number of classes in the file.
        arch: ``"v1"`` / ``"v2"``, or None: from the keys (a given value must agree with the file).
        score_threshold: detections below it are dropped (also torchvision's ``box_score_thresh``).
        nms_iou: an extra box NMS at this IoU after torchvision's per-class one (None: off).
        nms_per_class: the extra NMS within each NOCS class (default: across classes).
        mask_threshold: mask probability above which a pixel belongs to the object.
        max_detections: the most instances returned per image; also the detections the mask head runs on
            when every model label maps to a category (at least 100 when some are dropped, as COCO's are).
        min_size, max_size: torchvision's resize (shorter side to ``min_size``, longer at most ``max_size``);
            torchvision's defaults 800 / 1333, which its COCO weights were trained at. ``480, 640`` keeps a
            NOCS 640x480 image at its own size, as the NOCS Mask R-CNN ran.
        rpn_proposals: RPN proposals kept per image before and after its NMS (torchvision: 1000).
        bn_eps: BatchNorm epsilon of the backbone; None: 0.0 for the COCO v1 weights (what torchvision sets
            for them), else 1e-5.
        device: ``"cpu"``, ``"cuda"``, ...; None: CUDA when available.
        batch_size: images per forward pass in :meth:`segment_batch`.
    """

    def __init__(
        self,
        weights: str | os.PathLike[str],
        *,
        classes: str | Mapping[Any, Any] | None = None,
        arch: str | None = None,
        score_threshold: float = 0.5,
        nms_iou: float | None = None,
        nms_per_class: bool = False,
        mask_threshold: float = 0.5,
        max_detections: int = 100,
        min_size: int = 800,
        max_size: int = 1333,
        rpn_proposals: int = 1000,
        bn_eps: float | None = None,
        device: str | torch.device | None = None,
        batch_size: int = 4,
    ) -> None:
        _check_options(
            arch=arch,
            score_threshold=score_threshold,
            mask_threshold=mask_threshold,
            nms_iou=nms_iou,
            max_detections=max_detections,
            rpn_proposals=rpn_proposals,
            batch_size=batch_size,
            min_size=min_size,
            max_size=max_size,
        )
        w = _read_weights_file(weights, arch)
        self.classes, self.class_map = _class_map(classes, w.num_classes, w.source)
        self.arch = w.arch
        self.device = resolve_device(device, "maskrcnn: device")
        self.score_threshold = float(score_threshold)
        self.nms_iou = None if nms_iou is None else float(nms_iou)
        self.nms_per_class = bool(nms_per_class)
        self.mask_threshold = float(mask_threshold)
        self.max_detections = int(max_detections)
        self.batch_size = int(batch_size)
        bn_eps = _default_bn_eps(self.classes, w.arch) if bn_eps is None else bn_eps
        model = _build_detector(
            w,
            score_threshold=self.score_threshold,
            detections_per_img=self._detections_per_img(w.num_classes),
            min_size=min_size,
            max_size=max_size,
            rpn_proposals=rpn_proposals,
            bn_eps=bn_eps,
        )
        self.model = model.eval().to(self.device)
        self.name = f"maskrcnn-r50-fpn{'-v2' if w.arch == 'v2' else ''}-{self.classes}"
        self.metadata: Mapping[str, Any] = self._describe(w, min_size, max_size, rpn_proposals, bn_eps)

    def _detections_per_img(self, num_classes: int) -> int:
        """The candidates the mask head runs on: ``max_detections`` when every model label maps to a category;
        when labels are dropped (COCO's), at least 100, so that enough are left after dropping them."""
        all_mapped = set(self.class_map) == set(range(1, num_classes))
        return self.max_detections if all_mapped else max(100, self.max_detections)

    def _describe(
        self, w: _WeightsFile, min_size: int, max_size: int, rpn_proposals: int, bn_eps: float
    ) -> Mapping[str, Any]:
        """The metadata: the weights file and what it was read as, the class mapping (and the NOCS categories it
        can never detect), and every option."""
        undetectable = sorted(category(c).name for c in set(NOCS_LABELS) - set(self.class_map.values()))
        return MappingProxyType(
            {
                "weights": w.source,
                "arch": "maskrcnn_resnet50_fpn" + ("_v2" if w.arch == "v2" else ""),
                "classes": self.classes,
                "num_classes": w.num_classes,
                "class_map": {int(k): category(v).name for k, v in sorted(self.class_map.items())},
                "undetectable": undetectable,
                "note": ("COCO has no camera or can class: those are never detected" if self.classes == "coco" else ""),
                "score_threshold": self.score_threshold,
                "nms_iou": self.nms_iou,
                "nms_per_class": self.nms_per_class,
                "mask_threshold": self.mask_threshold,
                "max_detections": self.max_detections,
                "min_size": int(min_size),
                "max_size": int(max_size),
                "rpn_proposals": int(rpn_proposals),
                "bn_eps": float(bn_eps),
                "device": str(self.device),
            }
        )

    def _post(self, output: Mapping[str, torch.Tensor], shape: tuple[int, int]) -> list[Instance]:
        return postprocess(
            output,
            shape,
            self.class_map,
            score_threshold=self.score_threshold,
            nms_iou=self.nms_iou,
            nms_per_class=self.nms_per_class,
            mask_threshold=self.mask_threshold,
            max_detections=self.max_detections,
        )

    @torch.inference_mode()
    def _forward(self, images: Sequence[np.ndarray]) -> list[list[Instance]]:
        tensors = [torch.tensor(a).to(self.device).permute(2, 0, 1).float() / 255.0 for a in images]
        outputs = self.model(tensors)
        return [self._post(o, a.shape[:2]) for o, a in zip(outputs, images, strict=True)]

    def __call__(self, image: np.ndarray) -> list[Instance]:
        """One ``(H, W, 3) uint8`` RGB image -> its instances, best first."""
        return self._forward([_check_image(image)])[0]

    def segment_batch(self, images: Sequence[np.ndarray]) -> list[list[Instance]]:
        """Several images -> one instance list each, in order. Images of the same size go through the
        network ``batch_size`` at a time (so each is padded as it would be alone)."""
        arrays = [_check_image(a) for a in images]
        out: list[list[Instance] | None] = [None] * len(arrays)
        groups: dict[tuple[int, ...], list[int]] = {}
        for i, a in enumerate(arrays):
            groups.setdefault(a.shape, []).append(i)
        for idx in groups.values():
            for s in range(0, len(idx), self.batch_size):
                chunk = idx[s : s + self.batch_size]
                for i, res in zip(chunk, self._forward([arrays[i] for i in chunk]), strict=True):
                    out[i] = res
        return out  # type: ignore[return-value]

    def __repr__(self) -> str:
        return f"MaskRCNNSegmenter({self.metadata['weights']!r}, classes={self.classes!r}, arch={self.arch!r})"
