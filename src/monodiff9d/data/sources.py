"""Where the per-object samples get their masks and their depth.

Mask sources (``source(ref, rgb) -> list[Detection]``):

* :class:`GroundTruthMasks`: the labelled instances (instance-id mask + ``_label.pkl``, or the
  Wild6D mask + annotation); each detection knows its ground-truth index.
* :class:`MrcnnMasks`: the NOCS Mask R-CNN results (``mrcnn_results/*/results_*.pkl``).
* :class:`SegmentationMasks`: DPDN-style ``segmentation_results`` pickles.

Depth sources (``source(ref, rgb, intrinsics) -> (H, W) float32 metres``):

* :class:`SensorDepth`: the dataset's depth PNG (CAMERA: the composed depth where present).
* :class:`DepthFile`: a precomputed monocular depth map next to the image,
  ``<stem>_dinov2_depth.npy`` by default (:data:`DINOV2_LARGE_DEPTH` for the ViT-L maps that give
  the paper's numbers).

Sources that run a model on the image (a segmenter, a depth estimator) are in
:mod:`monodiff9d.perception.adapters`: ``perception`` builds on ``data``, never the reverse.

All sources are picklable when their contents are (they are sent to DataLoader workers).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from monodiff9d.data.codecs import check_depth, read_depth_array
from monodiff9d.data.frames import FrameRef
from monodiff9d.data.nocs import Detections, NocsFrameRef, mrcnn_dir, read_mrcnn, read_segmentation, results_path
from monodiff9d.geometry.camera import Intrinsics

DINOV2_DEPTH = "dinov2_depth.npy"  # the official pipeline's per-image monocular depth
DINOV2_LARGE_DEPTH = "dinov2_large_depth.npy"  # the ViT-L maps behind the paper's numbers


@dataclass(frozen=True, eq=False)
class Detection:
    """One object to build a sample from.

    Attributes:
        class_id: NOCS class id 1..6.
        score: confidence (1.0 for ground truth).
        box: ``(y1, x1, y2, x2)`` pixels, exclusive ends; the square crop is computed from it.
        mask: (H, W) bool.
        gt_index: index into the frame's :class:`~monodiff9d.data.frames.GroundTruth` (ground-truth
            masks only), else -1.
    """

    class_id: int
    score: float
    box: tuple[int, int, int, int]
    mask: np.ndarray
    gt_index: int = -1


@runtime_checkable
class MaskSource(Protocol):
    name: str

    def __call__(self, ref: FrameRef, rgb: np.ndarray) -> list[Detection]: ...


@runtime_checkable
class DepthSource(Protocol):
    name: str

    def __call__(self, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray: ...


def frame_depth(source: DepthSource, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """``source``'s depth of frame ``ref`` through :func:`~monodiff9d.data.codecs.check_depth`: any source (one
    of the Python API's too) gives float32 metres of the image's size in a plausible range, or an error naming it
    and the frame."""
    name = getattr(source, "name", type(source).__name__)
    return check_depth(source(ref, rgb, intrinsics), f"depth {name} on {ref.key}", rgb.shape[:2])


def check_mask_shape(mask_shape: tuple[int, ...], rgb: np.ndarray, what: str) -> None:
    """Raise ``ValueError`` naming ``what`` unless masks ``(..., H, W)`` match the image ``(H, W, 3)``."""
    if tuple(mask_shape[-2:]) != tuple(rgb.shape[:2]):
        w, h = mask_shape[-1], mask_shape[-2]
        raise ValueError(f"{what}: masks are {w}x{h} but the image is {rgb.shape[1]}x{rgb.shape[0]}")


def match_masks(gt_masks: np.ndarray, masks: np.ndarray, min_iou: float = 0.5) -> np.ndarray:
    """Each ground-truth mask's detection: ``(K,)`` indices into ``masks`` (-1: unmatched).

    Greedy one-to-one in decreasing mask IoU over the pairs with IoU >= ``min_iou``, whatever the classes (the
    training labels keep the ground truth's class; only the mask is the detection's).

    Args:
        gt_masks: (K, H, W) bool; masks: (M, H, W) bool.
    """
    K, M = len(gt_masks), len(masks)
    out = np.full(K, -1, dtype=np.int64)
    if K == 0 or M == 0:
        return out
    a = np.asarray(gt_masks, bool).reshape(K, -1).astype(np.float32)
    b = np.asarray(masks, bool).reshape(M, -1).astype(np.float32)
    inter = a @ b.T
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    taken = np.zeros(M, dtype=bool)
    for flat in np.argsort(-iou, axis=None, kind="stable"):
        k, j = divmod(int(flat), M)
        if iou[k, j] < min_iou:
            break
        if out[k] < 0 and not taken[j]:
            out[k], taken[j] = j, True
    return out


class GroundTruthMasks:
    """The labelled instances of a frame, in label order.

    Args:
        model_extents: model name -> normalised extents, for labels without sizes (see
            :func:`monodiff9d.data.nocs.read_label`).
    """

    name = "gt"

    def __init__(self, model_extents: Mapping[str, np.ndarray] | None = None) -> None:
        self.model_extents = model_extents

    def __call__(self, ref: FrameRef, rgb: np.ndarray) -> list[Detection]:
        gt = ref.read_ground_truth(self.model_extents)
        imap = ref.read_instance_map()
        check_mask_shape(imap.shape, rgb, str(ref.files().get("mask", ref.key)))
        out = []
        for k in range(len(gt)):
            box = tuple(int(v) for v in gt.bboxes[k])
            out.append(Detection(int(gt.class_ids[k]), 1.0, box, imap == gt.instance_ids[k], k))  # type: ignore[arg-type]
        return out


class _ResultFileMasks:
    name = "results"

    def __init__(self, directory: str | os.PathLike[str] | None = None, min_score: float = 0.0) -> None:
        self.directory = None if directory is None else Path(directory)
        self.min_score = float(min_score)

    def path(self, ref: FrameRef) -> Path:
        if not isinstance(ref, NocsFrameRef):
            raise TypeError(f"{self.name} masks need a NOCS-layout frame, got {type(ref).__name__} ({ref.key})")
        base = self.directory if self.directory is not None else self.default_dir(ref)
        return results_path(base, ref)

    def default_dir(self, ref: NocsFrameRef) -> Path:
        raise ValueError(f"{self.name}: no results folder given")

    def read(self, path: Path) -> Detections:  # pragma: no cover - overridden
        raise NotImplementedError

    def __call__(self, ref: FrameRef, rgb: np.ndarray) -> list[Detection]:
        path = self.path(ref)
        det = self.read(path)
        check_mask_shape(det.masks.shape, rgb, str(path))
        return [
            Detection(int(det.class_ids[j]), float(det.scores[j]), tuple(int(v) for v in det.boxes[j]), det.masks[j])
            for j in range(len(det))
            if det.scores[j] >= self.min_score
        ]


class MrcnnMasks(_ResultFileMasks):
    """NOCS Mask R-CNN detections; folder default ``<root>/mrcnn_results/{val,real_test}``."""

    name = "mrcnn"

    def default_dir(self, ref: NocsFrameRef) -> Path:
        return mrcnn_dir(ref.root, ref.dataset, ref.split)

    def read(self, path: Path) -> Detections:
        return read_mrcnn(path)


class SegmentationMasks(_ResultFileMasks):
    """DPDN-style ``segmentation_results/<name>/results_<split>_<scene>_<frame>.pkl`` detections
    (the folder is required: the releases ship several, e.g. ``test_trainedwithMask``)."""

    name = "segmentation"

    def __init__(self, directory: str | os.PathLike[str], min_score: float = 0.0) -> None:
        super().__init__(directory, min_score)

    def read(self, path: Path) -> Detections:
        return read_segmentation(path)


class SensorDepth:
    """The dataset's own depth image (RealSense for REAL275 and Wild6D, rendered for CAMERA)."""

    name = "sensor"

    def __call__(self, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        d = ref.read_sensor_depth()
        if d.shape != rgb.shape[:2]:
            raise ValueError(
                f"{ref.key}: sensor depth is {d.shape[1]}x{d.shape[0]} but the image is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        return d


class DepthFile:
    """A precomputed depth map ``<stem>_<suffix>`` (``.npy``, metres) next to each image.

    ``suffix`` is the file name after the frame's stem, with or without the joining underscore:
    ``'dinov2_depth.npy'`` and ``'_dinov2_depth.npy'`` both read ``0000_dinov2_depth.npy``.
    """

    def __init__(self, suffix: str = DINOV2_DEPTH) -> None:
        if not suffix.endswith(".npy"):
            raise ValueError(f"DepthFile: expected a .npy suffix such as {DINOV2_DEPTH!r}, got {suffix!r}")
        # FrameRef.side_file joins with '_': strip the one a user may have written ('_dinov2_depth.npy').
        suffix = suffix[1:] if suffix.startswith("_") else suffix
        if suffix in ("", ".npy") or "/" in suffix:
            raise ValueError(f"DepthFile: expected a file-name suffix such as {DINOV2_DEPTH!r}, got {suffix!r}")
        self.suffix = suffix
        self.name = f"file:{suffix}"

    def __call__(self, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        return read_depth_array(ref.side_file(self.suffix), shape=rgb.shape[:2])
