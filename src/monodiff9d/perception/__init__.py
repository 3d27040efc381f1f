"""Perception front-ends: monocular depth estimators and instance segmenters, chosen by name.

The protocols are in :mod:`~monodiff9d.perception.base`, the sources that feed the data pipeline from them in
:mod:`~monodiff9d.perception.sources`, the names in :mod:`~monodiff9d.perception.registry`. ``perception``
builds on :mod:`monodiff9d.data`; ``data`` never imports ``perception``.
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
