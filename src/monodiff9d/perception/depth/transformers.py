"""Monocular metric depth from ``transformers`` models: DINOv2 + DPT (the paper's depth), Depth Anything V2
metric and ZoeDepth, each a :class:`~monodiff9d.perception.DepthEstimator`.

* :class:`Dinov2DptEstimator` (``dinov2-dpt``): ``DPTForDepthEstimation`` on a DINOv2 backbone trained on NYU
  Depth v2, the ``facebook/dpt-dinov2-{small,base,large,giant}-nyu`` family. The paper's numbers use ViT-L
  (``size="large"``).
* :class:`DepthAnythingMetricEstimator` (``depth-anything-metric``): ``DepthAnythingForDepthEstimation`` with a
  metric head (``depth_estimation_type: "metric"``), e.g.
  ``depth-anything/Depth-Anything-V2-Metric-Indoor-{Small,Base,Large}-hf`` (``max_depth`` 20 m).
* :class:`ZoeDepthEstimator` (``zoedepth``): ``ZoeDepthForDepthEstimation``, e.g. ``Intel/zoedepth-nyu``.

Weights come from the user, never from the network: ``model`` is either a local folder holding the files
``save_pretrained`` writes (``config.json`` + ``model.safetensors``, and ``preprocessor_config.json`` as the hub
repositories have), or a hub id looked up in the offline Hugging Face cache (``HF_HUB_CACHE``, else
``HF_HOME/hub``, else ``~/.cache/huggingface/hub``, read when the estimator is built; see
:mod:`~monodiff9d.perception.depth.hub`). Nothing is ever downloaded, whatever ``HF_HUB_OFFLINE`` says.

Every estimator maps an ``(H, W, 3) uint8`` RGB image to an ``(H, W) float32`` depth map in metres along the
optical axis. The camera is accepted for the protocol but not used: these networks take no intrinsics, so their
metric scale is the one of the training camera (NYU's Kinect, fx ~ 519 px at 640x480 for the NYU models).

The preprocessing is the model's own, read from ``preprocessor_config.json`` (the family's published values when
the folder has none), and run by :mod:`~monodiff9d.perception.depth.preprocess`, a torch re-implementation of the
``transformers`` image processors that also says where the image lies in the network input, so that the
prediction is mapped back onto the image's pixels (that module says why the processors themselves are not called).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import torch

from monodiff9d.devices import resolve_device
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.perception.base import check_depth_output
from monodiff9d.perception.depth.hub import hub_cache_dir, resolve_model_folder
from monodiff9d.perception.depth.preprocess import Axis, Preprocessing, sample_back

__all__ = ["DepthAnythingMetricEstimator", "Dinov2DptEstimator", "ZoeDepthEstimator", "hub_cache_dir"]

#: DINOv2 ViT width per size name (the ``hidden_size`` of the backbone config).
DINOV2_HIDDEN_SIZES: Mapping[str, int] = MappingProxyType({"small": 384, "base": 768, "large": 1024, "giant": 1536})

_DTYPES: Mapping[str, torch.dtype] = MappingProxyType(
    {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
)
_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin")
# Which backend each config.json model_type belongs to, for the hint in a wrong-architecture error.
_BACKEND_OF_MODEL_TYPE = {"dpt": "dinov2-dpt", "depth_anything": "depth-anything-metric", "zoedepth": "zoedepth"}


# --------------------------------------------------------------------------------------------------------------
# Where the files are


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{what}: could not read {path} as JSON: {e}") from e
    if not isinstance(data, dict):
        raise ValueError(f"{what}: {path} should hold a JSON object, got {type(data).__name__}")
    return data


def _weights_file(folder: Path, what: str) -> Path:
    for name in _WEIGHT_FILES:
        # is_file follows links, so a hub-cache snapshot whose blob is missing counts as missing
        if (folder / name).is_file():
            return folder / name
    raise FileNotFoundError(
        f"{what}: no weights in {folder}; expected model.safetensors (or {', '.join(_WEIGHT_FILES[1:])})"
    )


# --------------------------------------------------------------------------------------------------------------
# The estimators


def _torch_device_dtype(
    device: str | torch.device, dtype: str | torch.dtype, what: str
) -> tuple[torch.device, torch.dtype]:
    dev = resolve_device(device, f"{what}: device")
    if isinstance(dtype, torch.dtype):
        names = {v: k for k, v in _DTYPES.items()}
        if dtype not in names:
            raise ValueError(f"{what}: dtype={dtype!r}; expected one of {', '.join(_DTYPES)}")
        dtype = names[dtype]
    if dtype not in _DTYPES:
        raise ValueError(f"{what}: dtype={dtype!r}; expected one of {', '.join(_DTYPES)}")
    if dtype == "float16" and dev.type != "cuda":
        raise ValueError(
            f"{what}: dtype='float16' needs a CUDA device (device={device!r}); on the CPU use 'bfloat16' or 'float32'"
        )
    if dtype == "bfloat16" and dev.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError(f"{what}: this GPU does not support dtype='bfloat16'; use 'float16' or 'float32'")
    return dev, _DTYPES[dtype]


class _TransformersDepth:
    """Shared by the three estimators: the one construction path (model folder, config, weights, preprocessing,
    run options), batching, and mapping the prediction back.

    A subclass supplies only what differs: ``backend``, ``model_type``, the ``transformers`` class name, the hub
    id used when no ``model`` is given (``default_model``), the family's preprocessing defaults, what the folder
    should hold (``expected``), and the check of the loaded config in :meth:`_check_config`.
    """

    backend: ClassVar[str]
    model_type: ClassVar[str]  # config.json's model_type
    model_class: ClassVar[str]  # the transformers class, e.g. DPTForDepthEstimation
    default_model: ClassVar[str]  # the hub id when model is None
    preprocessor_style: ClassVar[str]
    preprocessor_defaults: ClassVar[Mapping[str, Any]]
    expected: ClassVar[str]  # what the folder should hold, for the wrong-architecture error

    name: str
    metadata: Mapping[str, Any]

    def __init__(
        self,
        *,
        model: str | os.PathLike[str] | None = None,
        device: str | torch.device = "cpu",
        dtype: str | torch.dtype = "float32",
        batch_size: int = 4,
        flip_average: bool = False,
        cache_dir: str | os.PathLike[str] | None = None,
        revision: str = "main",
    ) -> None:
        """Check the run options, find the model folder, load and check its config and weights, read its
        preprocessing; the arguments are documented on the backends. Errors start with the backend's name."""
        self._set_run_options(device, dtype, batch_size, flip_average)
        self._model_arg = model if model is not None else self._default_model()
        folder, source = resolve_model_folder(self._model_arg, cache_dir, revision, self.backend)
        config_file = self._check_model_type(folder)
        weights = _weights_file(folder, self.backend)
        config, info = self._load_config(folder, config_file)
        self.model = self._load_network(folder, config, weights)
        pre_file, pre = self._read_preprocessor_config(folder)
        self.preprocessing = Preprocessing.from_config(
            self.preprocessor_style, self.preprocessor_defaults, pre, info["patch_size"], str(pre_file)
        )
        self.name = info.pop("name")
        self.metadata = self._metadata(source, weights, info, pre_file if pre else None)

    # -- construction steps ------------------------------------------------------------------------------------

    def _set_run_options(
        self, device: str | torch.device, dtype: str | torch.dtype, batch_size: int, flip_average: bool
    ) -> None:
        """Check and set ``batch_size``, ``device``, ``dtype`` (a ``torch.dtype``) and ``flip_average``."""
        if not (isinstance(batch_size, int) and not isinstance(batch_size, bool) and batch_size >= 1):
            raise ValueError(f"{self.backend}: batch_size should be an integer >= 1, got {batch_size!r}")
        self.device, self.dtype = _torch_device_dtype(device, dtype, self.backend)
        self.batch_size = batch_size
        self.flip_average = bool(flip_average)

    def _default_model(self) -> str:
        """The hub id to look up when no ``model`` is given."""
        return self.default_model

    def _check_model_type(self, folder: Path) -> Path:
        """``folder/config.json``, after checking that its ``model_type`` is this backend's (read as plain JSON,
        before ``transformers`` loads, so a wrong folder says which backend it is for)."""
        config_file = folder / "config.json"
        if not config_file.is_file():
            raise FileNotFoundError(
                f"{self.backend}: {config_file} is missing; the model folder needs config.json and model.safetensors"
            )
        found = _read_json(config_file, self.backend).get("model_type")
        if found != self.model_type:
            other = _BACKEND_OF_MODEL_TYPE.get(found)
            raise ValueError(
                f"{self.backend}: {config_file} is a {found!r} model; expected {self.expected}"
                + (f" (this folder is for the {other!r} backend)" if other and other != self.backend else "")
            )
        return config_file

    def _network_class(self) -> Any:
        """The ``transformers`` model class; ``transformers`` is imported here, when a backend is built."""
        import transformers

        return getattr(transformers, self.model_class)

    def _load_config(self, folder: Path, config_file: Path) -> tuple[Any, dict[str, Any]]:
        """The ``transformers`` config of the folder and this backend's metadata entries from
        :meth:`_check_config` (with ``name`` and ``patch_size``)."""
        config_class = self._network_class().config_class
        try:
            config = config_class.from_pretrained(folder, local_files_only=True)
        except (OSError, ValueError, TypeError, KeyError) as e:
            raise ValueError(f"{self.backend}: {config_file} is not a valid {config_class.__name__}: {e}") from e
        return config, self._check_config(config, config_file)

    def _load_network(self, folder: Path, config: Any, weights: Path) -> torch.nn.Module:
        """The network with every weight from ``weights``, in eval mode on the device, in the dtype, frozen."""
        try:
            net, loading = self._network_class().from_pretrained(
                folder, config=config, dtype=self.dtype, local_files_only=True, output_loading_info=True
            )
        except Exception as e:  # safetensors, torch and transformers each raise their own types for a bad file
            raise RuntimeError(f"{self.backend}: could not load the weights {weights}: {type(e).__name__}: {e}") from e
        missing = list(loading.get("missing_keys", ())) + [str(k) for k in loading.get("mismatched_keys", ())]
        if missing:
            # transformers would fill these with random values and only log a warning
            raise RuntimeError(
                f"{self.backend}: {weights} lacks {len(missing)} of the {self.model_class} weights (e.g. "
                f"{missing[:3]}); it belongs to another architecture or size"
            )
        return net.to(self.device).eval().requires_grad_(False)

    def _read_preprocessor_config(self, folder: Path) -> tuple[Path, dict[str, Any]]:
        """``folder/preprocessor_config.json`` and its contents (``{}`` when there is none: the family's
        defaults apply), refused if it is for another family's image processor."""
        pre_file = folder / "preprocessor_config.json"
        pre = _read_json(pre_file, self.backend) if pre_file.is_file() else {}
        kind = pre.get("image_processor_type", "")
        family = "ZoeDepthImageProcessor" if self.preprocessor_style == "zoedepth" else "DPTImageProcessor"
        if kind and not kind.startswith(family):
            raise ValueError(f"{self.backend}: {pre_file} is for a {kind}; expected a {family} configuration")
        return pre_file, pre

    def _metadata(
        self, source: Mapping[str, Any], weights: Path, info: Mapping[str, Any], pre_file: Path | None
    ) -> Mapping[str, Any]:
        """What was loaded and how it runs: the model and where it was found, the backend's ``info``, the
        preprocessing and the run options."""
        return MappingProxyType(
            {
                "backend": self.backend,
                "model": os.fspath(self._model_arg),
                **source,
                "weights": str(weights),
                "architecture": self.model_class,
                **info,
                "preprocessor_config": str(pre_file) if pre_file is not None else None,
                "preprocessing": MappingProxyType(asdict(self.preprocessing)),
                "input_size": self.preprocessing.input_size_text(),
                "dtype": str(self.dtype).removeprefix("torch."),
                "device": str(self.device),
                "batch_size": self.batch_size,
                "flip_average": self.flip_average,
                "units": "metres",
            }
        )

    # -- per family --------------------------------------------------------------------------------------------

    def _check_config(self, config: Any, config_file: Path) -> dict[str, Any]:
        """Raise if the config is not what this backend expects; return the metadata entries (with ``name`` and
        ``patch_size``)."""
        raise NotImplementedError

    # -- running -----------------------------------------------------------------------------------------------

    def __call__(self, image: np.ndarray, intrinsics: Intrinsics | None = None) -> np.ndarray:
        """Depth of one ``(H, W, 3) uint8`` RGB image -> ``(H, W) float32`` metres (``intrinsics`` unused)."""
        return self.estimate_batch([image], intrinsics)[0]

    def estimate_batch(
        self, images: Sequence[np.ndarray], intrinsics: Intrinsics | Sequence[Intrinsics] | None = None
    ) -> list[np.ndarray]:
        """Depth of several images, run ``batch_size`` at a time (images of one size share a batch).

        Args:
            images: ``(H, W, 3) uint8`` RGB arrays; sizes may differ.
            intrinsics: one camera for all, one per image, or ``None``; accepted for the protocol, not used (the
                networks take no camera).

        Returns:
            one ``(H, W) float32`` depth map in metres per image, in order.
        """
        images = list(images)
        if intrinsics is not None and not isinstance(intrinsics, Intrinsics) and len(intrinsics) != len(images):
            raise ValueError(f"{self.name}: got {len(images)} images but {len(intrinsics)} intrinsics")
        for i, im in enumerate(images):
            if not (isinstance(im, np.ndarray) and im.ndim == 3 and im.shape[2] == 3 and im.dtype == np.uint8):
                got = f"{im.dtype} shape {im.shape}" if isinstance(im, np.ndarray) else type(im).__name__
                raise ValueError(f"{self.name}: image {i}: expected an (H, W, 3) uint8 RGB array, got {got}")
        by_shape: dict[tuple[int, int], list[int]] = {}
        for i, im in enumerate(images):
            by_shape.setdefault(im.shape[:2], []).append(i)
        out: list[np.ndarray | None] = [None] * len(images)
        for shape, idx in by_shape.items():
            for start in range(0, len(idx), self.batch_size):
                chunk = idx[start : start + self.batch_size]
                for i, depth in zip(chunk, self._run([images[i] for i in chunk], shape), strict=True):
                    out[i] = check_depth_output(depth, images[i].shape, self.name)
        return out  # type: ignore[return-value]

    def preprocess(self, images: Sequence[np.ndarray]) -> tuple[torch.Tensor, Axis, Axis]:
        """Same-sized ``(H, W, 3) uint8`` images -> the network input ``(B, 3, h, w) float32`` on the device and
        the maps of the image pixel centres into it (y, x)."""
        tensors, ay, ax = [], None, None
        for im in images:
            t = torch.from_numpy(np.ascontiguousarray(im)).to(self.device).permute(2, 0, 1).contiguous()
            x, ay, ax = self.preprocessing(t)
            tensors.append(x)
        return torch.stack(tensors), ay, ax

    @torch.inference_mode()
    def _run(self, images: list[np.ndarray], shape: tuple[int, int]) -> list[np.ndarray]:
        x, ay, ax = self.preprocess(images)
        x = x.to(self.dtype)
        pred = self.model(pixel_values=x).predicted_depth.float()
        if self.flip_average:
            # the average with the prediction on the mirrored image (ZoeDepth's reference inference does this)
            flipped = self.model(pixel_values=torch.flip(x, dims=[-1])).predicted_depth.float()
            pred = (pred + torch.flip(flipped, dims=[-1])) / 2
        if pred.ndim == 4:
            pred = pred[:, 0]
        if not torch.isfinite(pred).all():
            raise RuntimeError(
                f"{self.name}: the network produced non-finite depth ({self.dtype}, {self.device}); "
                "with float16 this is usually an overflow: try dtype='bfloat16' or 'float32'"
            )
        depth = sample_back(pred, tuple(x.shape[-2:]), ay, ax, shape)
        return list(depth.cpu().numpy())


def _size_choice(size: str | None, sizes: Mapping[str, int], what: str) -> str:
    if size is None:
        raise ValueError(
            f"{what}: size must be chosen explicitly: one of {', '.join(sizes)} (the paper's numbers use 'large')"
        )
    if size not in sizes:
        raise ValueError(f"{what}: size={size!r}; expected one of {', '.join(sizes)}")
    return size


def _tag(model: str | os.PathLike[str] | None, options: Sequence[str]) -> str:
    """The first of ``options`` that the model's id or folder name mentions ("nyu", "kitti", ...), or ""."""
    text = Path(os.fspath(model)).name.lower() if model is not None else ""
    return next((o for o in options if o in re.split(r"[^a-z0-9]+", text)), "")


class _SizedDinov2Depth(_TransformersDepth):
    """A backend on a DINOv2 backbone whose ViT is chosen by name (``size``, required and checked against the
    loaded config's hidden size); ``default_model`` may name it as ``{size}`` (``large``) or ``{Size}``
    (``Large``)."""

    sizes: ClassVar[Mapping[str, int]]  # size name -> DINOv2 hidden size

    def __init__(
        self,
        size: str | None = None,
        *,
        model: str | os.PathLike[str] | None = None,
        device: str | torch.device = "cpu",
        dtype: str | torch.dtype = "float32",
        batch_size: int = 4,
        flip_average: bool = False,
        cache_dir: str | os.PathLike[str] | None = None,
        revision: str = "main",
    ) -> None:
        self.size = _size_choice(size, self.sizes, self.backend)
        super().__init__(
            model=model,
            device=device,
            dtype=dtype,
            batch_size=batch_size,
            flip_average=flip_average,
            cache_dir=cache_dir,
            revision=revision,
        )

    def _default_model(self) -> str:
        return self.default_model.format(size=self.size, Size=self.size.title())

    def _dinov2_backbone(self, config: Any, config_file: Path) -> Any:
        """The config's DINOv2 ``backbone_config``, checked to be of the chosen size."""
        what, size, sizes = self.backend, self.size, self.sizes
        bb = getattr(config, "backbone_config", None)
        if bb is None or getattr(bb, "model_type", None) != "dinov2":
            kind = getattr(bb, "model_type", None) if bb is not None else "no"
            raise ValueError(
                f"{what}: {config_file} has a {kind!r} backbone; expected a DINOv2 backbone (backbone_config)"
            )
        if bb.hidden_size != sizes[size]:
            actual = {v: k for k, v in sizes.items()}.get(bb.hidden_size, "unknown")
            raise ValueError(
                f"{what}: size={size!r} expects a DINOv2 hidden size of {sizes[size]}, but {config_file} has "
                f"hidden_size {bb.hidden_size} ({actual}); pass size={actual!r} or the {size} model"
                if actual != "unknown"
                else f"{what}: size={size!r} expects a DINOv2 hidden size of {sizes[size]}, but {config_file} has "
                f"hidden_size {bb.hidden_size}"
            )
        return bb


class Dinov2DptEstimator(_SizedDinov2Depth):
    """The paper's depth: a DINOv2 ViT backbone + DPT head trained on NYU Depth v2 (``DPTForDepthEstimation``).

    Args:
        size: the ViT: ``small``, ``base``, ``large`` (the paper's) or ``giant`` (hidden size 384 / 768 / 1024 /
            1536); required, and checked against the loaded config.
        model: a folder with ``config.json`` + ``model.safetensors`` (+ ``preprocessor_config.json``), or a hub id
            in the offline cache; default ``facebook/dpt-dinov2-<size>-nyu``.
        device: ``cpu`` (default), ``cuda``, ``cuda:<i>``.
        dtype: ``float32`` (default), ``bfloat16``, or ``float16`` (CUDA only).
        batch_size: images per forward pass.
        flip_average: average with the prediction on the mirrored image (twice the compute).
        cache_dir: the hub cache to look hub ids up in (default: see
            :func:`~monodiff9d.perception.depth.hub.hub_cache_dir`).
        revision: the cached branch, tag or commit of a hub id.

    The published preprocessing (used when the folder has no ``preprocessor_config.json``): no resize, ImageNet
    mean / std on 0..255 values, centre zero padding to a multiple of 14; the prediction is mapped back onto the
    image's pixels. ``name`` is e.g. ``dinov2-dpt-large-nyu``.
    """

    backend = "dinov2-dpt"
    model_type = "dpt"
    model_class = "DPTForDepthEstimation"
    default_model = "facebook/dpt-dinov2-{size}-nyu"
    sizes = DINOV2_HIDDEN_SIZES
    preprocessor_style = "dpt"
    expected = "a DPT depth model with a DINOv2 backbone (facebook/dpt-dinov2-<size>-nyu)"
    preprocessor_defaults: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {
            "do_resize": False,
            "size": {"height": 384, "width": 384},
            "keep_aspect_ratio": False,
            "ensure_multiple_of": 1,
            "resample": 3,
            "do_rescale": False,
            "rescale_factor": 1 / 255,
            "do_normalize": True,
            "image_mean": (123.675, 116.28, 103.53),
            "image_std": (58.395, 57.12, 57.375),
            "do_pad": True,
            "size_divisor": 14,
        }
    )

    def _check_config(self, config: Any, config_file: Path) -> dict[str, Any]:
        if getattr(config, "is_hybrid", False):
            raise ValueError(
                f"{self.backend}: {config_file} is a DPT-hybrid (ViT-hybrid) model; expected {self.expected}"
            )
        bb = self._dinov2_backbone(config, config_file)
        trained_on = _tag(self._model_arg, ("nyu", "kitti"))
        return {
            "name": "-".join(p for p in ("dinov2-dpt", self.size, trained_on) if p),
            "size": self.size,
            "hidden_size": bb.hidden_size,
            "patch_size": bb.patch_size,
            "trained_on": trained_on or "unknown (the model id names neither nyu nor kitti)",
        }


class DepthAnythingMetricEstimator(_SizedDinov2Depth):
    """Depth Anything V2 with a metric head (``DepthAnythingForDepthEstimation``, ``depth_estimation_type``
    ``"metric"``: ``max_depth * sigmoid``, 20 m for the indoor models).

    Args:
        size: ``small``, ``base`` or ``large`` (DINOv2 hidden size 384 / 768 / 1024); required, checked against
            the loaded config.
        model: a folder or cached hub id; default ``depth-anything/Depth-Anything-V2-Metric-Indoor-<Size>-hf``.
        device, dtype, batch_size, flip_average, cache_dir, revision: as :class:`Dinov2DptEstimator`.

    The published preprocessing: resize to 518 keeping the aspect ratio (sides multiples of 14, bicubic,
    antialiased), ImageNet mean / std. A relative-depth Depth Anything (no metric scale) is refused.
    """

    backend = "depth-anything-metric"
    model_type = "depth_anything"
    model_class = "DepthAnythingForDepthEstimation"
    default_model = "depth-anything/Depth-Anything-V2-Metric-Indoor-{Size}-hf"
    sizes: ClassVar[Mapping[str, int]] = MappingProxyType({"small": 384, "base": 768, "large": 1024})
    preprocessor_style = "dpt"
    expected = "a metric Depth Anything model (depth-anything/Depth-Anything-V2-Metric-Indoor-<Size>-hf)"
    preprocessor_defaults: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {
            "do_resize": True,
            "size": {"height": 518, "width": 518},
            "keep_aspect_ratio": True,
            "ensure_multiple_of": 14,
            "resample": 3,
            "do_rescale": True,
            "rescale_factor": 1 / 255,
            "do_normalize": True,
            "image_mean": (0.485, 0.456, 0.406),
            "image_std": (0.229, 0.224, 0.225),
            "do_pad": False,
            "size_divisor": None,
        }
    )

    def _check_config(self, config: Any, config_file: Path) -> dict[str, Any]:
        if config.depth_estimation_type != "metric":
            raise ValueError(
                f"{self.backend}: {config_file} is a {config.depth_estimation_type!r} Depth Anything (depth up to an "
                "unknown scale); expected depth_estimation_type 'metric' (Depth-Anything-V2-Metric-*)"
            )
        bb = self._dinov2_backbone(config, config_file)
        scene = _tag(self._model_arg, ("indoor", "outdoor"))
        return {
            "name": "-".join(p for p in ("depth-anything-metric", scene, self.size) if p),
            "size": self.size,
            "hidden_size": bb.hidden_size,
            "patch_size": config.patch_size,
            "max_depth": float(config.max_depth),
        }


class ZoeDepthEstimator(_TransformersDepth):
    """ZoeDepth (``ZoeDepthForDepthEstimation``: a BEiT backbone, DPT neck and metric bins).

    Args:
        model: a folder or cached hub id; default (also for ``None``) ``Intel/zoedepth-nyu`` (also
            ``Intel/zoedepth-nyu-kitti``, ``Intel/zoedepth-kitti``).
        device, dtype, batch_size, flip_average, cache_dir, revision: as :class:`Dinov2DptEstimator`
            (ZoeDepth's own evaluation averages with the mirrored image: ``flip_average=True``).

    The published preprocessing: reflect padding of ``int(sqrt(side / 2) * 3)`` pixels, resize to 384x512 keeping
    the aspect ratio (multiples of 32, bilinear), mean / std 0.5; the padding is removed from the prediction.
    """

    backend = "zoedepth"
    model_type = "zoedepth"
    model_class = "ZoeDepthForDepthEstimation"
    default_model = "Intel/zoedepth-nyu"
    preprocessor_style = "zoedepth"
    expected = "a ZoeDepth model (Intel/zoedepth-nyu)"
    preprocessor_defaults: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {
            "do_resize": True,
            "size": {"height": 384, "width": 512},
            "keep_aspect_ratio": True,
            "ensure_multiple_of": 32,
            "resample": 2,
            "do_rescale": True,
            "rescale_factor": 1 / 255,
            "do_normalize": True,
            "image_mean": (0.5, 0.5, 0.5),
            "image_std": (0.5, 0.5, 0.5),
            "do_pad": True,
            "size_divisor": None,
        }
    )

    def _check_config(self, config: Any, config_file: Path) -> dict[str, Any]:
        bins = [dict(b) for b in config.bin_configurations]
        names = [str(b["name"]) for b in bins if b.get("name")]
        bb = config.backbone_config
        return {
            "name": "-".join(["zoedepth", *names]),
            "backbone": getattr(bb, "model_type", None),
            "hidden_size": getattr(bb, "hidden_size", None),
            "patch_size": int(getattr(bb, "patch_size", 1) or 1),
            "bin_configurations": tuple(MappingProxyType(b) for b in bins),
        }
