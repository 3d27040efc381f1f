"""The depth and mask sources of dataset frames, chosen from plain names and options.

What training (its ``data.depth`` / ``data.val_masks``), training validation and ``evaluate`` read, one rule for
all of them, so a name means the same everywhere:

* depth (:func:`depth_for_frames`): ``'sensor'``, the name of precomputed ``.npy`` depth files next to each image
  (``'dinov2_depth.npy'`` reads ``<frame>_dinov2_depth.npy``; a leading underscore is accepted), or any depth
  backend of :mod:`~monodiff9d.perception.registry` with its options;
* masks (:func:`masks_for_frames`): ``'gt'`` (the ground-truth instances), ``'mrcnn'`` (the NOCS Mask R-CNN
  results), ``'segmentation'`` (results pickles in a folder), ``'auto'`` (Mask R-CNN for REAL275 test and CAMERA25
  val, the published protocol; ground truth otherwise), or any mask backend with its options.

The functions take names, options and the split; they know nothing of the training configs (which import them).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from monodiff9d.data.sources import (
    DepthFile,
    DepthSource,
    GroundTruthMasks,
    MaskSource,
    MrcnnMasks,
    SegmentationMasks,
)
from monodiff9d.perception.registry import DEPTH_BACKENDS, MASK_BACKENDS, depth_source, mask_source

#: The mask names that are not backends (see the module docstring).
VAL_MASKS: tuple[str, ...] = ("auto", "gt", "mrcnn", "segmentation")
#: Splits evaluated with the NOCS Mask R-CNN detections in the published protocol.
MRCNN_PROTOCOL: frozenset[tuple[str, str]] = frozenset({("Real", "test"), ("CAMERA", "val")})


def check_depth_name(name: str, options: Mapping[str, Any], key: str = "depth", options_key: str | None = None) -> None:
    """Raise ``ValueError`` naming ``key`` (the argument that holds ``name``; ``options_key``, default
    ``{key}_options``, the one that holds ``options``) unless ``name`` is a depth choice that takes ``options``."""
    if name != "sensor" and not name.endswith(".npy") and name not in DEPTH_BACKENDS:
        raise ValueError(
            f"{key}: expected 'sensor', the name of precomputed .npy depth files such as "
            f"'dinov2_depth.npy', or a depth backend ({', '.join(sorted(DEPTH_BACKENDS))}), got {name!r}"
        )
    if options and (name == "sensor" or name.endswith(".npy")):
        raise ValueError(f"{options_key or key + '_options'}: {name!r} takes no options, got {dict(options)}")


def check_mask_name(
    name: str,
    options: Mapping[str, Any],
    masks_dir: str | None,
    key: str = "masks",
    options_key: str | None = None,
    dir_key: str | None = None,
) -> None:
    """Raise ``ValueError`` naming ``key`` (and ``options_key`` / ``dir_key``, default ``{key}_options`` /
    ``{key}_dir``) unless ``name`` is a mask choice that ``options`` and ``masks_dir`` fit."""
    if name not in VAL_MASKS and name not in MASK_BACKENDS:
        raise ValueError(
            f"{key}: expected one of {list(VAL_MASKS)} or a mask backend "
            f"({', '.join(sorted(MASK_BACKENDS))}), got {name!r}"
        )
    if options and name in VAL_MASKS:
        raise ValueError(
            f"{options_key or key + '_options'}: {name!r} takes no options (use a backend name), got {dict(options)}"
        )
    if name == "segmentation" and masks_dir is None:
        raise ValueError(f"{key}: 'segmentation' needs a results folder ({dir_key or key + '_dir'})")


def resolve_masks(name: str, dataset: str | None, split: str | None) -> str:
    """The mask choice ``name`` stands for on ``dataset``/``split``: ``'auto'`` decided by the published protocol."""
    if name != "auto":
        return name
    return "mrcnn" if (dataset, split) in MRCNN_PROTOCOL else "gt"


def depth_for_frames(
    name: str, options: Mapping[str, Any] | None = None, *, keys: tuple[str, str] = ("depth", "depth_options")
) -> DepthSource:
    """The depth source ``name`` (module docstring) with its ``options``; errors name ``keys`` (the arguments that
    hold the name and the options)."""
    options = dict(options or {})
    check_depth_name(name, options, *keys)
    if name.endswith(".npy"):
        return DepthFile(name)
    return depth_source(name, **options)


def masks_for_frames(
    name: str,
    options: Mapping[str, Any] | None = None,
    *,
    dataset: str | None = None,
    split: str | None = None,
    masks_dir: str | None = None,
    model_extents: Mapping[str, np.ndarray] | None = None,
    keys: tuple[str, str, str] = ("masks", "masks_options", "masks_dir"),
) -> MaskSource:
    """The mask source ``name`` (module docstring) for frames of ``dataset``/``split``; ``model_extents`` give the
    ground truth its sizes where the labels have none; errors name ``keys`` (the arguments that hold the name, the
    options and the folder)."""
    options = dict(options or {})
    check_mask_name(name, options, masks_dir, *keys)
    kind = resolve_masks(name, dataset, split)
    if kind == "gt":
        return GroundTruthMasks(model_extents)
    if kind == "mrcnn":
        return MrcnnMasks()
    if kind == "segmentation":
        return SegmentationMasks(masks_dir)
    return mask_source(kind, **options)
