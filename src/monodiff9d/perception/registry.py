"""One way to choose a depth model or a segmenter: by name, the same from Python, the config and the CLI.

::

    est = perception.depth_estimator("dinov2-dpt", model="path/or/hub-id", size="large", device=device)
    seg = perception.segmenter("maskrcnn", weights="nocs_maskrcnn.pth")
    depth = perception.depth_source("sensor")          # what data.depth names: any depth backend
    masks = perception.mask_source("nocs-results")     # what data.masks / val_masks name: any mask backend

Two kinds of backend stand behind the names:

* image-only: a :class:`~monodiff9d.perception.DepthEstimator` or :class:`~monodiff9d.perception.Segmenter`
  that needs nothing but the RGB image (and the camera), e.g. a monocular depth network. They are what a
  robot runs; :func:`depth_estimator` and :func:`segmenter` build them.
* dataset: a source that reads a file belonging to a dataset frame (the sensor depth, a precomputed depth
  map, the NOCS Mask R-CNN pickles, the ground-truth masks). They exist only for frames of a dataset;
  :func:`depth_source` and :func:`mask_source` build those and wrap the image-only ones, so the data
  pipeline takes any name.

A backend's factory is imported only when the backend is built, so the heavy libraries
(``transformers``, the Mask R-CNN) load only for the backend that needs them.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

from monodiff9d.data.sources import DepthSource, MaskSource
from monodiff9d.perception.adapters import EstimatorDepth, SegmenterMasks
from monodiff9d.perception.base import DepthEstimator, Segmenter

Kind = Literal["depth", "masks"]


@dataclass(frozen=True)
class Backend:
    """A named perception backend.

    Attributes:
        name: the name users write (``dinov2-dpt``, ``nocs-results``, ...).
        kind: ``depth`` or ``masks``.
        factory: ``"module:callable"``, imported when the backend is built; called with the options.
        image_only: ``True`` when it is a DepthEstimator / Segmenter on the image alone; ``False`` when
            it reads a dataset frame's files (a DepthSource / MaskSource).
        weights: what it needs and where a user puts it (the README's table says the same).
        paper: how the paper uses it ("" when it does not).
    """

    name: str
    kind: Kind
    factory: str
    image_only: bool
    weights: str
    paper: str = ""

    def load_factory(self) -> Callable[..., Any]:
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)

    def takes(self, option: str) -> bool:
        """Whether the backend has the option ``option`` (e.g. ``device``: it runs a model somewhere)."""
        return option in inspect.signature(self.load_factory()).parameters


_BACKENDS: tuple[Backend, ...] = (
    Backend(
        "sensor",
        "depth",
        "monodiff9d.data.sources:SensorDepth",
        False,
        "none: the dataset's depth image (`<frame>_depth.png`, CAMERA's composed depth)",
        "the RGB-D methods it is compared with",
    ),
    Backend(
        "precomputed",
        "depth",
        "monodiff9d.data.sources:DepthFile",
        False,
        "`<frame>_<suffix>` (.npy, metres) next to each image; option `suffix` (default `dinov2_depth.npy`)",
        "the official code reads DINOv2 depth precomputed this way",
    ),
    Backend(
        "ground-truth",
        "masks",
        "monodiff9d.data.sources:GroundTruthMasks",
        False,
        "none: the dataset's instance mask and labels",
        "ablations with ground-truth masks",
    ),
    Backend(
        "nocs-results",
        "masks",
        "monodiff9d.data.sources:MrcnnMasks",
        False,
        "the NOCS Mask R-CNN pickles (`mrcnn_results/{val,real_test}/results_*.pkl`); option `directory`",
        "REAL275 and CAMERA25 numbers (every paper uses these masks)",
    ),
    Backend(
        "segmentation-results",
        "masks",
        "monodiff9d.data.sources:SegmentationMasks",
        False,
        "DPDN-style `segmentation_results/<name>/results_*.pkl`; option `directory` (required)",
    ),
    Backend(
        "dinov2-dpt",
        "depth",
        "monodiff9d.perception.depth.transformers:Dinov2DptEstimator",
        True,
        "a folder with `config.json` + `model.safetensors` (+ `preprocessor_config.json`) of "
        "`facebook/dpt-dinov2-{small,base,large,giant}-nyu`, or that hub id in the offline Hugging Face cache "
        "(`HF_HUB_CACHE` / `HF_HOME`); nothing is downloaded. Options `size` (required: small/base/large/giant), "
        "`model` (folder or hub id; default `facebook/dpt-dinov2-<size>-nyu`), `device`, `dtype`, `batch_size`, "
        "`flip_average`, `cache_dir`, `revision`",
        "the paper's depth: DINOv2 ViT-L + DPT, NYU (size='large')",
    ),
    Backend(
        "depth-anything-metric",
        "depth",
        "monodiff9d.perception.depth.transformers:DepthAnythingMetricEstimator",
        True,
        "a folder with `config.json` + `model.safetensors` (+ `preprocessor_config.json`) of "
        "`depth-anything/Depth-Anything-V2-Metric-Indoor-{Small,Base,Large}-hf`, or that hub id in the offline "
        "Hugging Face cache; nothing is downloaded. Options `size` (required: small/base/large), `model`, `device`, "
        "`dtype`, `batch_size`, `flip_average`, `cache_dir`, `revision`",
    ),
    Backend(
        "zoedepth",
        "depth",
        "monodiff9d.perception.depth.transformers:ZoeDepthEstimator",
        True,
        "a folder with `config.json` + `model.safetensors` (+ `preprocessor_config.json`) of `Intel/zoedepth-nyu` "
        "(or `-nyu-kitti`, `-kitti`), or that hub id in the offline Hugging Face cache; nothing is downloaded. "
        "Options `model` (default `Intel/zoedepth-nyu`), `device`, `dtype`, `batch_size`, `flip_average`, "
        "`cache_dir`, `revision`",
    ),
    Backend(
        "maskrcnn",
        "masks",
        "monodiff9d.perception.segment.maskrcnn:MaskRCNNSegmenter",
        True,
        "a torchvision Mask R-CNN R50-FPN state_dict (.pth), option `weights` (required): NOCS classes (7 outputs, "
        "yours) or torchvision's COCO weights `maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth` / "
        "`maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth` (e.g. in ~/.cache/torch/hub/checkpoints), COCO bottle, "
        "bowl, cup -> mug, laptop: camera and can have no COCO class and are never detected",
        "the paper's masks come from the NOCS Mask R-CNN; see nocs-results",
    ),
    Backend(
        "mask-files",
        "masks",
        "monodiff9d.perception.segment.files:MaskFiles",
        False,
        "your masks next to each image: `<frame>_instances.png` (instance ids, 0/255 background) or "
        "`<frame>_mask_<k>.png` (one binary PNG per object), with `<frame>_categories.json` or `.txt` "
        "(id or k -> category)",
    ),
    Backend(
        "simulated-lvm",
        "depth",
        "monodiff9d.perception.depth.simulated:SimulatedLVMDepth",
        False,
        "none: a BENCHMARK TOOL, not a model: the sensor depth corrupted like a monocular estimate "
        "(global scale, low-frequency warp, blurred edges, dropped thin parts); options: SimulatedLVMConfig fields",
        "stands in for the DINOv2 depth (10-20 cm object-point error, Fig. 1) on synthetic data",
    ),
    Backend(
        "synthetic-trained",
        "depth",
        "monodiff9d.perception.depth.trained:SyntheticTrainedDepth",
        True,
        "a checkpoint made by `monodiff9d train-depth --config configs/depth.yaml` (`<out_dir>/depth_net.pt`, or "
        "a training checkpoint `<out_dir>/checkpoints/last.pt`); nothing is downloaded (the EfficientNet-Lite0 "
        "ImageNet start ships with a dependency). Options `checkpoint` (required), `device`, `flip_average`, "
        "`batch_size`",
    ),
    Backend(
        "synthetic-trained",
        "masks",
        "monodiff9d.perception.segment.trained:SyntheticTrainedSegmenter",
        True,
        "a checkpoint made by `monodiff9d train-segmenter --config configs/segmenter.yaml` (`<out_dir>/segmenter.pt` "
        "or a training checkpoint); nothing is downloaded. Options `checkpoint` (required), `score_threshold` "
        "(default 0.5), `mask_threshold` (0.5), `max_detections` (20), `device`",
        "",
    ),
)

#: name -> backend, per kind.
DEPTH_BACKENDS: Mapping[str, Backend] = MappingProxyType({b.name: b for b in _BACKENDS if b.kind == "depth"})
MASK_BACKENDS: Mapping[str, Backend] = MappingProxyType({b.name: b for b in _BACKENDS if b.kind == "masks"})


def backend(kind: Kind, name: str) -> Backend:
    """The registered backend ``name`` of ``kind``; ``ValueError`` listing the known names otherwise."""
    table = {"depth": DEPTH_BACKENDS, "masks": MASK_BACKENDS}.get(kind)
    if table is None:
        raise ValueError(f"perception backend kind: expected 'depth' or 'masks', got {kind!r}")
    if name not in table:
        what = "depth backend" if kind == "depth" else "mask backend (segmenter)"
        raise ValueError(f"unknown {what} {name!r}; known: {', '.join(sorted(table))}")
    return table[name]


def _build(b: Backend, options: Mapping[str, Any]) -> Any:
    factory = b.load_factory()
    try:
        inspect.signature(factory).bind(**options)
    except TypeError as e:
        params = [p for p in inspect.signature(factory).parameters if p not in ("self", "args", "kwargs")]
        raise ValueError(f"{b.kind} backend {b.name!r}: {e}; its options are {params or 'none'}") from None
    return factory(**options)


def depth_estimator(name: str, **options: Any) -> DepthEstimator:
    """An image-only depth estimator by name (``options`` go to its constructor)."""
    b = backend("depth", name)
    if not b.image_only:
        raise ValueError(
            f"depth backend {name!r} reads a dataset frame's files, it does not estimate depth from an image; "
            f"use depth_source({name!r}) for dataset frames"
        )
    return _build(b, options)


def segmenter(name: str, **options: Any) -> Segmenter:
    """An image-only instance segmenter by name (``options`` go to its constructor)."""
    b = backend("masks", name)
    if not b.image_only:
        raise ValueError(
            f"mask backend {name!r} reads a dataset frame's files, it does not segment an image; "
            f"use mask_source({name!r}) for dataset frames"
        )
    return _build(b, options)


def depth_source(name: str, **options: Any) -> DepthSource:
    """Any depth backend as a data-pipeline source (image-only estimators wrapped in EstimatorDepth)."""
    b = backend("depth", name)
    built = _build(b, options)
    return EstimatorDepth(built) if b.image_only else built


def mask_source(name: str, *, min_score: float = 0.0, **options: Any) -> MaskSource:
    """Any mask backend as a data-pipeline source (image-only segmenters wrapped in SegmenterMasks).

    ``min_score`` drops detections below it (the result-file sources take it too).
    """
    b = backend("masks", name)
    if b.image_only:
        return SegmenterMasks(_build(b, options), min_score=min_score)
    factory = b.load_factory()
    if "min_score" in inspect.signature(factory).parameters:
        options = {**options, "min_score": min_score}
    elif min_score:
        raise ValueError(f"mask backend {name!r}: has no score to threshold (min_score={min_score})")
    return _build(b, options)
