"""The protocols of the perception front-ends.

* :class:`DepthEstimator`: ``estimator(image, intrinsics) -> depth``, with ``image`` an
  ``(H, W, 3) uint8`` RGB array and ``depth`` an ``(H, W)`` float array of metres along the optical
  axis (0 or non-finite = no estimate; :func:`check_depth_output` checks it). ``name`` identifies the model
  (e.g. ``"dinov2-vitl14-nyu"``, the depth behind the paper's numbers) and ``metadata`` describes it (weights,
  input size, ...).
* :class:`Segmenter`: ``segmenter(image) -> list[Instance]``, one :class:`Instance` per detected
  object with its NOCS category, score, ``(H, W)`` bool mask and ``(y1, x1, y2, x2)`` box.

They are :func:`typing.runtime_checkable` protocols: any object with these members qualifies.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from monodiff9d.data.categories import category
from monodiff9d.data.codecs import check_depth
from monodiff9d.data.samples import mask_box
from monodiff9d.geometry.camera import Intrinsics


@runtime_checkable
class DepthEstimator(Protocol):
    """Metric monocular depth: ``(H, W, 3) uint8`` RGB and the camera -> ``(H, W)`` metres."""

    name: str
    metadata: Mapping[str, Any]

    def __call__(self, image: np.ndarray, intrinsics: Intrinsics) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class Instance:
    """One detected object.

    Attributes:
        category: NOCS class id 1..6 (a category name is accepted and converted to its id).
        score: detection confidence in [0, 1], used to rank detections.
        mask: (H, W) bool, the object's pixels.
        box: (y1, x1, y2, x2) int pixels with exclusive ends (the NOCS ``rois``/``bboxes``
            convention); computed from the mask when omitted.
    """

    category: int
    score: float
    mask: np.ndarray
    box: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        cid = category(self.category).id  # raises KeyError naming the valid ids/names
        mask = np.asarray(self.mask)
        if mask.ndim != 2:
            raise ValueError(f"Instance.mask: expected an (H, W) array, got shape {mask.shape}")
        mask = mask.astype(bool, copy=False)
        score = float(self.score)
        if not np.isfinite(score):
            raise ValueError(f"Instance.score: expected a finite number, got {self.score!r}")
        box = self.box
        if box is None:
            box = mask_box(mask)
        else:
            if len(box) != 4:
                raise ValueError(f"Instance.box: expected (y1, x1, y2, x2), got {box!r}")
            box = tuple(int(v) for v in box)
            if not (box[0] <= box[2] and box[1] <= box[3]):
                raise ValueError(f"Instance.box: expected y1 <= y2 and x1 <= x2, got {box}")
        object.__setattr__(self, "category", cid)
        object.__setattr__(self, "score", score)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "box", box)


@runtime_checkable
class Segmenter(Protocol):
    """Instance segmentation: ``(H, W, 3) uint8`` RGB -> the detected :class:`Instance` list."""

    def __call__(self, image: np.ndarray) -> list[Instance]: ...


def check_depth_output(depth: Any, image_shape: tuple[int, ...], source: str) -> np.ndarray:
    """Validate a depth estimate against its image: an ``(H, W)`` real float array of metres -> float32 with
    non-finite and negative values set to 0 (no depth); integers, complex numbers and depths beyond
    :data:`~monodiff9d.data.codecs.MAX_DEPTH_M` are refused. ``source`` names the estimator (or argument) in
    errors. The check is :func:`monodiff9d.data.codecs.check_depth`, the one every depth map goes through."""
    return check_depth(depth, source, tuple(image_shape[:2]))
