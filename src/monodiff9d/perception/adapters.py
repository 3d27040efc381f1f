"""Mask and depth sources that run a perception model on the image (the data pipeline's protocols,
:class:`monodiff9d.data.sources.MaskSource` and :class:`~monodiff9d.data.sources.DepthSource`).

* :class:`SegmenterMasks`: a :class:`~monodiff9d.perception.Segmenter` run on the image.
* :class:`EstimatorDepth`: a :class:`~monodiff9d.perception.DepthEstimator` run on the image.

They live here, not in :mod:`monodiff9d.data.sources`, so that the dependency is one-way:
``perception`` imports ``data`` (categories, frames, detections), ``data`` never imports ``perception``.
"""

from __future__ import annotations

import numpy as np

from monodiff9d.data.frames import FrameRef
from monodiff9d.data.sources import Detection, check_mask_shape
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.perception.base import DepthEstimator, Segmenter, check_depth_output

__all__ = ["EstimatorDepth", "SegmenterMasks"]


class SegmenterMasks:
    """Run a :class:`~monodiff9d.perception.Segmenter` on the image."""

    def __init__(self, segmenter: Segmenter, min_score: float = 0.0) -> None:
        if not isinstance(segmenter, Segmenter):
            raise TypeError(f"segmenter: expected a callable image -> list[Instance], got {type(segmenter).__name__}")
        self.segmenter = segmenter
        self.min_score = float(min_score)
        self.name = f"segmenter:{getattr(segmenter, 'name', type(segmenter).__name__)}"

    def __call__(self, ref: FrameRef, rgb: np.ndarray) -> list[Detection]:
        out = []
        for inst in self.segmenter(rgb):
            check_mask_shape(inst.mask.shape, rgb, f"{self.name} on {ref.key}")
            if inst.score >= self.min_score:
                out.append(Detection(int(inst.category), float(inst.score), tuple(inst.box), inst.mask))
        return out


class EstimatorDepth:
    """Run a :class:`~monodiff9d.perception.DepthEstimator` on the image."""

    def __init__(self, estimator: DepthEstimator) -> None:
        if not isinstance(estimator, DepthEstimator):
            raise TypeError("estimator: expected a DepthEstimator (name, metadata, __call__(image, intrinsics))")
        self.estimator = estimator
        self.name = f"estimator:{estimator.name}"

    def __call__(self, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        return check_depth_output(self.estimator(rgb, intrinsics), rgb.shape, f"{self.name} on {ref.key}")
