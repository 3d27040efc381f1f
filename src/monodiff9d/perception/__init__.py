"""Perception front-ends: monocular depth estimators and instance segmenters, chosen by name.

Grouped by what they estimate:

* :mod:`~monodiff9d.perception.depth`: the depth backends (``transformers``: DINOv2-DPT, Depth Anything, ZoeDepth;
  ``trained``: the project's own network; ``simulated``: a benchmark tool), their evaluation (``evaluate``) and the
  batch job that writes depth files (``precompute``);
* :mod:`~monodiff9d.perception.segment`: the segmenters (``maskrcnn``, ``trained``, ``files``) and their
  evaluation (``evaluate``).

At the root: the protocols (:mod:`~monodiff9d.perception.base`), the names (:mod:`~monodiff9d.perception.registry`),
the wrappers that feed an image-only model to the data pipeline (:mod:`~monodiff9d.perception.adapters`) and the
choice of a dataset frame's depth and masks from plain names (:mod:`~monodiff9d.perception.selection`).
``perception`` builds on :mod:`monodiff9d.data` and :mod:`monodiff9d.model`; it never imports ``training``,
``pipeline`` or ``cli`` (``tests/test_layout.py``). The networks' training loops are in :mod:`monodiff9d.training`.
"""

from monodiff9d.perception.base import DepthEstimator, Instance, Segmenter, check_depth_output
from monodiff9d.perception.registry import (
    DEPTH_BACKENDS,
    MASK_BACKENDS,
    Backend,
    backend,
    depth_estimator,
    depth_source,
    mask_source,
    segmenter,
)

__all__ = [
    "DEPTH_BACKENDS",
    "MASK_BACKENDS",
    "Backend",
    "DepthEstimator",
    "Instance",
    "Segmenter",
    "backend",
    "check_depth_output",
    "depth_estimator",
    "depth_source",
    "mask_source",
    "segmenter",
]
