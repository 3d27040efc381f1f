"""ONNX export of the three networks, for runtimes without the Python stack (robots, phones, C++ services).

Each network becomes ``<name>.onnx`` with a ``<name>.json`` beside it: the inputs and outputs (shapes, units,
frames), the pre- and post-processing a caller must do, the source weights (path, sha256, training provenance) and
the parity check measured at export (the largest ``|onnxruntime - PyTorch|`` on the check input, against the stated
tolerance; an export that misses its tolerance is refused, not written).

* ``pose_sampler.onnx``: the condition encoder and the whole DDIM sampler unrolled (the diffusion config's S steps,
  eta = 0, the schedule's constants folded in), so one call gives the poses:
  ``rgb (B, 3, S, S)`` the masked object crop, RGB in [0, 1] then ImageNet-normalised; ``points (B, N, 3)`` the
  object's back-projected points, metres, camera frame; ``noise (B, K, 15)`` the initial samples x_T ~ N(0, I) (draw
  them yourself; K pose hypotheses per object) -> ``hypotheses (B, K, 15)``: size (3, metres), translation (3, metres,
  camera frame, the point centroid already added back), rotation (9, the object-to-camera matrix row-major, not yet
  on SO(3)). Project each rotation onto SO(3) (SVD: ``U diag(1, 1, det(U V^T)) V^T``); for K > 1 aggregate as
  :func:`monodiff9d.diffusion.sampling.sample_poses` does (the JSON names its settings).
* ``depth_net.onnx``: the synthetic-trained depth network: ``image (B, 3, h, w)`` RGB in [0, 1], resized to the
  network's input -> ``depth (B, 1, h, w)``, metres for the network's canonical focal length ``focal_px``; resize it
  bilinearly to the image and multiply by ``f / focal_px``, ``f = sqrt(fx sx * fy sy)`` the image's focal length in
  network pixels (:func:`monodiff9d.perception.depth.trained.focal_in_net_pixels`).
* ``segmenter.onnx``: the synthetic-trained Mask R-CNN with its pre- and post-processing inside:
  ``image (3, H, W)`` RGB in [0, 1], any size -> ``boxes (D, 4)`` x1 y1 x2 y2 pixels, ``labels (D,)`` NOCS class ids
  1..6, ``scores (D,)``, ``masks (D, 1, H, W)`` probabilities (threshold them at the JSON's ``mask_threshold``).

Exporters: the pose sampler and the depth network go through ``torch.export`` (``torch.onnx.export(dynamo=True)``);
the segmenter through the TorchScript exporter (``dynamo=False``), the path torchvision supports for Mask R-CNN:
``torch.export`` cannot trace its data-dependent detections. ``onnx``, ``onnxscript`` and ``onnxruntime`` are the
optional extra ``monodiff9d[onnx]``.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "EXPORTS",
    "ONNX_EXTRA",
    "ExportResult",
    "PoseSampler",
    "export_depth",
    "export_pose",
    "export_segmenter",
    "onnx_available",
]

#: What ``monodiff9d export`` can write, in its order.
EXPORTS: tuple[str, ...] = ("pose", "depth", "segmenter")
#: The pip extra that brings the exporters and the runtime.
ONNX_EXTRA = "monodiff9d[onnx]"
#: Largest |onnxruntime - PyTorch| accepted at export, per output (units of the output).
POSE_TOLERANCE = 1e-4  # metres (size, translation) and rotation-matrix entries
DEPTH_TOLERANCE = 1e-4  # metres
SEGMENTER_TOLERANCE = {"boxes": 0.05, "scores": 1e-4, "masks": 1e-3, "labels": 0.0}  # pixels, -, probability, id
#: Weights above this are stored beside the graph (``<name>.onnx.data``): protobuf's 2 GB limit. Only the paper
#: preset (1.5 GB) reaches it, and that path has not been exercised here (no test model is that large).
EXTERNAL_DATA_BYTES = 1 << 30
OPSET = 18
SEGMENTER_OPSET = 17  # the TorchScript exporter's newest well-trodden opset for torchvision's detection ops


@dataclass(frozen=True)
class ExportResult:
    """One exported network: ``model`` (the ``.onnx`` file), ``meta`` (its ``.json``) and the parity measured."""

    name: str
    model: Path
    meta: Path
    max_abs_error: dict[str, float]


def onnx_available() -> bool:
    """Whether the exporters (``onnx``, ``onnxscript``) and ``onnxruntime`` import."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        return False
    return True


def _require_onnx() -> None:
    if not onnx_available():
        raise ImportError(f"ONNX export needs onnx, onnxscript and onnxruntime: pip install '{ONNX_EXTRA}'")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _jsonable(value: Any) -> Any:
    """Provenance and configs as plain JSON (tuples as lists, tensors and paths as text)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


# --------------------------------------------------------------------------------------------------------------
# The pose sampler
# --------------------------------------------------------------------------------------------------------------


class _FixedTimesteps:
    """A sampling scheduler whose timesteps are Python ints: the unrolled loop then traces to constants (a tensor
    of timesteps would be data ``torch.export`` cannot branch on). ``step`` is the scheduler's own."""

    def __init__(self, scheduler: Any) -> None:
        self.scheduler = scheduler
        self.timesteps = [int(t) for t in scheduler.timesteps]
        self.num_inference_steps = scheduler.num_inference_steps

    def step(self, *args: Any, **kwargs: Any) -> Any:
        return self.scheduler.step(*args, **kwargs)


class PoseSampler(nn.Module):
    """The network and the deterministic DDIM sampler as one module: ``(rgb, points, noise) -> hypotheses``.

    The sampling is :func:`monodiff9d.diffusion.sampling.denoise` itself (no second implementation), with the
    centroid added back to the translations and the diffused units turned into metres, as
    :func:`~monodiff9d.diffusion.sampling.sample_poses` does before it aggregates.

    Args:
        net: a :class:`~monodiff9d.model.network.MonoDiff9DNet` (diffusion, not the regression twin).
        diffusion: its :class:`~monodiff9d.diffusion.config.DiffusionConfig`; ``eta`` must be 0 (no noise inside).
        steps: sampling steps S (default: the config's).
    """

    def __init__(self, net: nn.Module, diffusion: Any, steps: int | None = None) -> None:
        from monodiff9d.diffusion.schedule import make_sampling_scheduler

        super().__init__()
        if not getattr(net.config, "diffusion", True):
            raise ValueError("PoseSampler: the regression twin (diffusion=False) has no sampler to export")
        if diffusion.eta != 0:
            raise ValueError(f"PoseSampler: only deterministic DDIM (eta = 0) exports; the config has {diffusion.eta}")
        self.net = net
        self.diffusion = diffusion
        self.scheduler = _FixedTimesteps(make_sampling_scheduler(diffusion, steps))

    def forward(self, rgb: torch.Tensor, points: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``rgb (B, 3, S, S)``, ``points (B, N, 3)`` metres camera, ``noise (B, K, 15)`` -> ``(B, K, 15)``
        (size m, translation m camera frame with the centroid added, raw row-major rotation)."""
        from monodiff9d.diffusion.sampling import denoise
        from monodiff9d.model.pose import POSE_DIM, TRANSLATION

        cond = self.net.encode(rgb, points)
        B, K = noise.shape[0], noise.shape[1]
        x0 = denoise(self.net, noise.reshape(B * K, POSE_DIM), cond.expand(K), self.scheduler)
        hyp = x0.reshape(B, K, POSE_DIM) * self.diffusion.pose_scale(x0.device, x0.dtype)
        offset = torch.zeros_like(hyp)
        offset[..., TRANSLATION] = cond.centroid[:, None, :]
        return hyp + offset


def _onnx_export(
    module: nn.Module,
    args: tuple[torch.Tensor, ...],
    path: Path,
    input_names: Sequence[str],
    output_names: Sequence[str],
    dynamic: Mapping[str, Mapping[int, str]],
) -> None:
    """``torch.export`` -> ONNX at ``path`` (external data beside it for large weights)."""
    nbytes = sum(p.numel() * p.element_size() for p in module.parameters())
    dims: dict[str, torch.export.Dim] = {}
    # positional, in the order of ``args``: torch.export keys a dict by forward's own argument names
    shapes = tuple(
        {i: dims.setdefault(d, torch.export.Dim(d, min=1, max=4096)) for i, d in dynamic.get(name, {}).items()}
        for name in input_names
    )
    from monodiff9d.model import fastpath

    # The plain forward: the inference fast path's cached folds and oneDNN calls do not trace (the same function;
    # the parity check compares the graph against the fast path, what predict runs).
    with warnings.catch_warnings(), fastpath.disabled():
        warnings.simplefilter("ignore")  # the exporter's progress chatter and deprecations: not the user's concern
        program = torch.onnx.export(
            module,
            args,
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_shapes=shapes,
            dynamo=True,
            opset_version=OPSET,
            verbose=False,
        )
    program.save(str(path), external_data=nbytes > EXTERNAL_DATA_BYTES)


def _run_onnx(path: Path, feeds: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    return session.run(None, dict(feeds))


def _check(name: str, errors: Mapping[str, float], tolerance: Mapping[str, float]) -> None:
    bad = {k: v for k, v in errors.items() if not (v <= tolerance[k])}
    if bad:
        detail = ", ".join(f"{k} {v:.3g} > {tolerance[k]:.3g}" for k, v in bad.items())
        raise ValueError(f"{name}: the ONNX model differs from PyTorch beyond the tolerance ({detail}); not written")


def _write(
    out_dir: Path,
    name: str,
    export: Callable[[Path], None],
    check: Callable[[Path], dict[str, float]],
    meta: dict[str, Any],
) -> ExportResult:
    """Export into a temporary name, check parity there, then move the model (and its data) and the JSON into
    place: a failed export or check leaves nothing named ``<name>.onnx`` behind."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f".{name}.partial.onnx"
    final = out_dir / f"{name}.onnx"
    tmp_data, final_data = Path(f"{tmp}.data"), Path(f"{final}.data")
    try:
        export(tmp)
        errors = check(tmp)
        meta = {**meta, "parity": {"max_abs_error": errors, "runtime": _ort_version()}}
        meta_path = out_dir / f"{name}.json"
        meta_tmp = out_dir / f".{name}.partial.json"
        meta_tmp.write_text(json.dumps(_jsonable(meta), indent=2) + "\n")
        if tmp_data.exists():
            # the graph names its data file: re-save under the final name rather than rename behind its back
            import onnx

            model = onnx.load(str(tmp))
            onnx.save(model, str(final), save_as_external_data=True, location=final_data.name)
            tmp.unlink()
            tmp_data.unlink()
        else:
            os.replace(tmp, final)
        os.replace(meta_tmp, meta_path)
    except BaseException:
        for p in (tmp, tmp_data, out_dir / f".{name}.partial.json"):
            p.unlink(missing_ok=True)
        raise
    return ExportResult(name, final, meta_path, errors)


def _ort_version() -> str:
    import onnxruntime

    return f"onnxruntime {onnxruntime.__version__} (CPUExecutionProvider)"


def _source(path: Path | None, provenance: Mapping[str, Any] | None) -> dict[str, Any]:
    src: dict[str, Any] = {"path": str(path) if path is not None else None}
    if path is not None and path.is_file():
        src["sha256"] = _sha256(path)
    src["provenance"] = dict(provenance or {})
    return src


def export_pose(
    checkpoint: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    check_inputs: tuple[torch.Tensor, torch.Tensor] | None = None,
    num_hypotheses: int = 2,
    steps: int | None = None,
    seed: int = 0,
) -> ExportResult:
    """Write ``pose_sampler.onnx`` (+ ``.json``) of a pose weights file (``train``'s ``model.pt``).

    Args:
        checkpoint: the weights file, read safely (``weights_only``).
        out_dir: the folder to write into (created if missing).
        check_inputs: ``(rgb (B, 3, S, S), points (B, N, 3))`` of real objects for the parity check (e.g. cut from
            a real frame by the pipeline); default: seeded random crops and points 0.5-1.5 m away.
        num_hypotheses: K of the check input, at least 2 (the graph takes any K and any B; an example size of 1
            would be fixed into the graph: ``torch.export`` specialises sizes 0 and 1).
        steps: sampling steps S (default: the diffusion config's).
        seed: seeds the check's random inputs and its noise.
    Raises:
        ImportError: the ONNX extra is not installed.
        ValueError: the file is not a pose model, or the export misses its tolerance.
    """
    _require_onnx()
    from monodiff9d.pipeline import MonoDiff9DPipeline

    if not (isinstance(num_hypotheses, int) and num_hypotheses >= 2):
        raise ValueError(f"num_hypotheses: expected an integer >= 2 (the check's K), got {num_hypotheses!r}")
    path = Path(checkpoint)
    pipe = MonoDiff9DPipeline.from_pretrained(path, device="cpu")
    net, diffusion = pipe.model.eval(), pipe.diffusion
    sampler = PoseSampler(net, diffusion, steps).eval()
    gen = torch.Generator().manual_seed(seed)
    S = net.config.crop_size
    if check_inputs is None:
        rgb = torch.randn((2, 3, S, S), generator=gen)
        points = torch.randn((2, 1024, 3), generator=gen) * 0.05 + torch.tensor([0.0, 0.0, 1.0])
    else:
        rgb, points = (torch.as_tensor(x, dtype=torch.float32) for x in check_inputs)
        if rgb.ndim != 4 or rgb.shape[1:] != (3, S, S):
            raise ValueError(f"check_inputs: rgb must be (B, 3, {S}, {S}) for this model, got {tuple(rgb.shape)}")
        if points.ndim != 3 or points.shape[0] != rgb.shape[0] or points.shape[2] != 3:
            raise ValueError(f"check_inputs: points must be ({rgb.shape[0]}, N, 3), got {tuple(points.shape)}")
        if rgb.shape[0] < 2 or points.shape[1] < 2:
            raise ValueError("check_inputs: at least 2 objects of at least 2 points (sizes of 1 would be fixed)")
    noise = torch.randn((rgb.shape[0], num_hypotheses, 15), generator=gen)
    with torch.no_grad():
        ref = sampler(rgb, points, noise).numpy()

    def export(tmp: Path) -> None:
        with torch.no_grad():
            _onnx_export(
                sampler,
                (rgb, points, noise),
                tmp,
                ("rgb", "points", "noise"),
                ("hypotheses",),
                {"rgb": {0: "objects"}, "points": {0: "objects", 1: "points"}, "noise": {0: "objects", 1: "k"}},
            )

    def check(tmp: Path) -> dict[str, float]:
        (out,) = _run_onnx(tmp, {"rgb": rgb.numpy(), "points": points.numpy(), "noise": noise.numpy()})
        errors = {"hypotheses": float(np.abs(out - ref).max())}
        _check("pose_sampler", errors, {"hypotheses": POSE_TOLERANCE})
        return errors

    d = diffusion
    meta = {
        "name": "pose_sampler",
        "what": "MonoDiff9D condition encoder + the deterministic DDIM sampler, unrolled",
        "inputs": {
            "rgb": f"(B, 3, {S}, {S}) float32: the masked object crop (pixels outside the mask 0), RGB in [0, 1], "
            "then ImageNet-normalised ((x - mean) / std, mean 0.485 0.456 0.406, std 0.229 0.224 0.225)",
            "points": "(B, N, 3) float32 metres, camera frame (x right, y down, z forward): the object's "
            f"back-projected depth pixels under its mask, {pipe.sample.num_points} drawn as the pipeline does",
            "noise": "(B, K, 15) float32: x_T ~ N(0, I), K pose hypotheses per object",
        },
        "outputs": {
            "hypotheses": "(B, K, 15) float32: [size (3) metres, translation (3) metres camera frame, rotation (9) "
            "object-to-camera row-major, not yet on SO(3)]"
        },
        "postprocessing": {
            "rotation": "project each 3x3 onto SO(3): U diag(1, 1, det(U V^T)) V^T from its SVD",
            "hypotheses": "K > 1: size and translation by "
            f"{d.aggregate_size!r} / {d.aggregate_translation!r}, rotations by the chordal mean (symmetric "
            f"categories by their y axis: {d.symmetric_aggregation}); see monodiff9d.diffusion.sampling",
            "pose_scale": "already applied (the output is in metres)",
        },
        "sampler": {
            "timesteps": [int(t) for t in sampler.scheduler.timesteps],
            "prediction_type": d.prediction_type,
            "clip_sample": d.clip_sample,
            "clip_sample_range": d.clip_sample_range,
            "eta": d.eta,
            "num_train_timesteps": d.num_train_timesteps,
        },
        "model_config": net.config.to_dict() if hasattr(net.config, "to_dict") else str(net.config),
        "source": _source(path, getattr(pipe, "provenance", None)),
        "opset": OPSET,
        "exporter": "torch.export (torch.onnx.export dynamo=True)",
        "torch": torch.__version__,
        "check_input": "real objects (given)" if check_inputs is not None else f"seeded random (seed {seed})",
        "tolerance": {"hypotheses": POSE_TOLERANCE},
    }
    return _write(Path(out_dir), "pose_sampler", export, check, meta)


# --------------------------------------------------------------------------------------------------------------
# The depth network
# --------------------------------------------------------------------------------------------------------------


def export_depth(
    checkpoint: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    check_image: np.ndarray | None = None,
    seed: int = 0,
) -> ExportResult:
    """Write ``depth_net.onnx`` (+ ``.json``) of a synthetic-trained depth network (``train-depth``'s
    ``depth_net.pt`` or a training checkpoint).

    Args:
        checkpoint: the weights file, read safely.
        out_dir: the folder to write into.
        check_image: an ``(H, W, 3) uint8`` RGB image for the parity check (a real photo); default seeded noise.
        seed: seeds the default check image.
    Raises:
        ImportError: the ONNX extra is not installed.
        ValueError: not a depth network, or the export misses its tolerance.
    """
    _require_onnx()
    from monodiff9d.perception.depth.trained import SyntheticTrainedDepth

    path = Path(checkpoint)
    est = SyntheticTrainedDepth(path)
    net = est.net.eval()
    cfg = est.config
    given = check_image is not None
    if check_image is None:
        check_image = np.random.default_rng(seed).integers(0, 256, (cfg.input_height, cfg.input_width, 3), np.uint8)
    # a batch of two (the image and its mirror): torch.export fixes an example size of 1 into the graph
    x = torch.stack([est.preprocess(check_image), est.preprocess(check_image[:, ::-1].copy())]).cpu()
    with torch.no_grad():
        ref = net(x).numpy()

    def export(tmp: Path) -> None:
        with torch.no_grad():
            _onnx_export(net, (x,), tmp, ("image",), ("depth",), {"image": {0: "batch"}})

    def check(tmp: Path) -> dict[str, float]:
        (out,) = _run_onnx(tmp, {"image": x.numpy()})
        errors = {"depth": float(np.abs(out - ref).max())}
        _check("depth_net", errors, {"depth": DEPTH_TOLERANCE})
        return errors

    meta = {
        "name": "depth_net",
        "what": "the synthetic-trained monocular metric depth network",
        "inputs": {
            "image": f"(B, 3, {cfg.input_height}, {cfg.input_width}) float32: RGB in [0, 1], the image resized to "
            "the network's input (monodiff9d.perception.depth.trained.net_input_rgb: antialiased bilinear, rounded to "
            "uint8, then / 255)"
        },
        "outputs": {"depth": f"(B, 1, {cfg.input_height}, {cfg.input_width}) float32 metres for focal_px"},
        "postprocessing": {
            "resize": "bilinear to the image's H x W (align_corners false)",
            "focal_correction": "multiply by f / focal_px, f = sqrt(fx * (w / W) * fy * (h / H)): the image's "
            "focal length in network pixels",
            "focal_px": cfg.focal_px,
            "range_m": [cfg.min_depth, cfg.max_depth],
        },
        "net_config": cfg.to_dict(),
        "source": _source(path, est.metadata.get("training")),
        "opset": OPSET,
        "exporter": "torch.export (torch.onnx.export dynamo=True)",
        "torch": torch.__version__,
        "check_input": "the given image" if given else f"seeded noise (seed {seed})",
        "tolerance": {"depth": DEPTH_TOLERANCE},
    }
    return _write(Path(out_dir), "depth_net", export, check, meta)


# --------------------------------------------------------------------------------------------------------------
# The segmenter
# --------------------------------------------------------------------------------------------------------------


class _SegmenterGraph(nn.Module):
    """Mask R-CNN on one image tensor, its outputs as a tuple (ONNX graphs return tensors, not dicts)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.model([image])[0]
        return out["boxes"], out["labels"], out["scores"], out["masks"]


def export_segmenter(
    checkpoint: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    check_image: np.ndarray | None = None,
    seed: int = 0,
) -> ExportResult:
    """Write ``segmenter.onnx`` (+ ``.json``) of a synthetic-trained segmenter (``train-segmenter``'s
    ``segmenter.pt`` or a training checkpoint). The graph takes images of any size.

    Args:
        checkpoint: the weights file, read safely.
        out_dir: the folder to write into.
        check_image: an ``(H, W, 3) uint8`` RGB image for the parity check (a real photo); default seeded noise
            at 640 x 480.
        seed: seeds the default check image.
    Raises:
        ImportError: the ONNX extra is not installed.
        ValueError: not a segmenter, or the export misses its tolerance (detections included: the same count).
    """
    _require_onnx()
    from monodiff9d.perception.segment.trained import SyntheticTrainedSegmenter, image_tensor

    path = Path(checkpoint)
    seg = SyntheticTrainedSegmenter(path, device="cpu")
    graph = _SegmenterGraph(seg.model.eval()).eval()
    given = check_image is not None
    if check_image is None:
        check_image = np.random.default_rng(seed).integers(0, 256, (480, 640, 3), np.uint8)
    x = image_tensor(check_image, "check_image")
    with torch.no_grad():
        ref = [t.numpy() for t in graph(x)]
    names = ("boxes", "labels", "scores", "masks")

    def export(tmp: Path) -> None:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # TorchScript tracer warnings about torchvision's Python control flow
            torch.onnx.export(
                graph,
                (x,),
                str(tmp),
                dynamo=False,
                opset_version=SEGMENTER_OPSET,
                input_names=["image"],
                output_names=list(names),
                dynamic_axes={"image": {1: "height", 2: "width"}, **{n: {0: "detections"} for n in names}},
            )

    def check(tmp: Path) -> dict[str, float]:
        outs = _run_onnx(tmp, {"image": x.numpy()})
        if [o.shape[0] for o in outs] != [r.shape[0] for r in ref]:
            raise ValueError(
                f"segmenter: the ONNX model found {outs[0].shape[0]} detections, PyTorch {ref[0].shape[0]}; not written"
            )
        errors = {
            n: float(np.abs(o.astype(np.float64) - r).max()) if r.size else 0.0
            for n, o, r in zip(names, outs, ref, strict=True)
        }
        _check("segmenter", errors, SEGMENTER_TOLERANCE)
        return errors

    meta = {
        "name": "segmenter",
        "what": "the synthetic-trained instance segmenter (torchvision Mask R-CNN, EfficientNet-Lite0 + FPN)",
        "inputs": {"image": "(3, H, W) float32: RGB in [0, 1], any size (resized inside)"},
        "outputs": {
            "boxes": "(D, 4) float32 x1 y1 x2 y2 pixels of the input image",
            "labels": "(D,) int64 NOCS class ids: 1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug",
            "scores": "(D,) float32 confidences, highest first",
            "masks": "(D, 1, H, W) float32 probabilities, pasted into the image",
        },
        "postprocessing": {
            "mask_threshold": seg.mask_threshold,
            "score_threshold": seg.score_threshold,
            "max_detections": seg.max_detections,
            "note": "a detection whose thresholded mask is empty carries no object (the Python segmenter drops it)",
        },
        "net_config": seg.config.to_dict(),
        "source": _source(path, seg.metadata.get("provenance")),
        "opset": SEGMENTER_OPSET,
        "exporter": "TorchScript (torch.onnx.export dynamo=False): torchvision's supported path for Mask R-CNN",
        "torch": torch.__version__,
        "check_input": "the given image" if given else f"seeded noise (seed {seed})",
        "tolerance": SEGMENTER_TOLERANCE,
    }
    return _write(Path(out_dir), "segmenter", export, check, meta)
