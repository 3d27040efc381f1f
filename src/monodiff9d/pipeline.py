"""The inference pipeline: image(s) + intrinsics -> the 9D pose of every object, the project's one inference path.

:class:`MonoDiff9DPipeline` chains the paper's test-time steps (Sec. III): instance masks (a segmenter, or masks
given per call), metric depth (a monocular estimator, or a depth map given per call), the per-object samples of
:func:`monodiff9d.data.loaders.frame_samples` (the masked 192x192 crop and 1024 back-projected points), the
condition encoder, and DDIM sampling of ``(s, t, R)`` (:func:`monodiff9d.diffusion.sampling.sample_poses`),
or the regression head for a ``diffusion=False`` model. Training validation, ``monodiff9d evaluate`` and
``monodiff9d predict`` all call :meth:`MonoDiff9DPipeline.predict_objects`; nothing else samples poses.

Example::

    from monodiff9d.pipeline import MonoDiff9DPipeline
    pipe = MonoDiff9DPipeline.from_pretrained(
        "runs/compact/model.pt",
        depth="synthetic-trained", depth_options={"checkpoint": "weights/depth_net.pt"},
        segmenter="synthetic-trained", segmenter_options={"checkpoint": "weights/segmenter.pt"},
    )
    K = (591.0125, 590.16775, 322.525, 244.11084)  # fx, fy, cx, cy, pixels
    out = pipe("frame_color.png", K).poses[0]  # the PoseOutput of the image
    poses = [(obj.name, obj.score, obj.translation, obj.size) for obj in out.objects]  # metres, camera frame
    first, second = pipe(["a.png", "b.png"], K).poses  # a list of images: one PoseOutput each, in order

A call returns a :class:`MonoDiff9DPipelineOutput` whatever its input, as a diffusers pipeline does (its
``return_dict=False`` gives the tuple ``(poses,)``): ``poses`` holds one :class:`PoseOutput` per image.

Poses follow the NOCS convention: ``p_cam = R @ (size * p_box) + t`` for the unit box, and
``srt[:3, :3] = ||size|| * R``, ``srt[:3, 3] = t`` as in the NOCS results files.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monodiff9d.config_check import checked_number
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.categories import category as category_info
from monodiff9d.data.codecs import read_color
from monodiff9d.data.loaders import DEFAULT_SAMPLE, FrameBatch, FrameSamples, collate_frames, frame_samples
from monodiff9d.data.samples import SampleConfig
from monodiff9d.data.sources import Detection
from monodiff9d.devices import resolve_device
from monodiff9d.diffusion.config import DiffusionConfig, check_num_hypotheses
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.diffusion.sampling import sample_poses
from monodiff9d.diffusion.schedule import make_sampling_scheduler
from monodiff9d.evaluation.results import ImageResult
from monodiff9d.geometry.boxes import box_corners
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.geometry.rotations import project_to_so3
from monodiff9d.geometry.transforms import compose_srt
from monodiff9d.model.pose import unpack_pose
from monodiff9d.perception.base import Instance, check_depth_output

ImageLike = Any  # (H, W, 3) uint8 array, PIL image, or a path
IntrinsicsLike = Any  # Intrinsics, (fx, fy, cx, cy), or a (3, 3) matrix


# ----------------------------------------------------------------------------------------------
# Outputs.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSpread:
    """How much the K hypotheses of one object disagree (only when K > 1).

    Attributes:
        rotation_deg: mean angle of the hypotheses to the aggregate (the y-axis angle for symmetric objects).
        translation_m: RMS distance of the translations to their mean, metres.
        size_m: RMS distance of the sizes to their mean, metres.
    """

    rotation_deg: float
    translation_m: float
    size_m: float


@dataclass(frozen=True, eq=False)
class ObjectPose:
    """The 9D pose of one detected object.

    Attributes:
        category: NOCS class id 1..6.
        score: the detection's confidence.
        rotation: (3, 3) float64 object-to-camera rotation (in SO(3) unless the diffusion config turns the
            projection off, as the paper preset does for parity).
        translation: (3,) float64 box centre, metres, camera frame.
        size: (3,) float64 metric box extents (x, y, z of the object frame), metres.
        box: the detection's 2D box ``(y1, x1, y2, x2)``, pixels, exclusive ends.
        detection: the detection's index in the image's detection list.
        spread: the hypotheses' disagreement (None for K = 1).
    """

    category: int
    score: float
    rotation: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    box: tuple[int, int, int, int]
    detection: int
    spread: PoseSpread | None = None

    @property
    def name(self) -> str:
        return category_info(self.category).name

    @property
    def scale(self) -> float:
        """``||size||``, the NOCS scale (the diagonal of the box), metres."""
        return float(np.linalg.norm(self.size))

    @property
    def srt(self) -> np.ndarray:
        """(4, 4) the NOCS results ``RT``: ``[:3, :3] = scale * R``, ``[:3, 3] = t``."""
        return compose_srt(self.rotation, self.translation, self.scale)

    @property
    def corners(self) -> np.ndarray:
        """(8, 3) the box corners, metres, camera frame (the NOCS corner order)."""
        return box_corners(self.size) @ self.rotation.T + self.translation

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: lists of floats, metres, camera frame."""
        d: dict[str, Any] = {
            "category": self.name,
            "category_id": self.category,
            "score": self.score,
            "rotation": self.rotation.tolist(),
            "translation_m": self.translation.tolist(),
            "size_m": self.size.tolist(),
            "sRT": self.srt.tolist(),
            "corners_m": self.corners.tolist(),
            "box_yxyx": list(self.box),
            "detection": self.detection,
        }
        if self.spread is not None:
            d["spread"] = {
                "rotation_deg": self.spread.rotation_deg,
                "translation_m": self.spread.translation_m,
                "size_m": self.spread.size_m,
            }
        return d


@dataclass(frozen=True, eq=False)
class PoseOutput:
    """The poses of one image (an entry of :attr:`MonoDiff9DPipelineOutput.poses`).

    Attributes:
        objects: one :class:`ObjectPose` per usable detection, in detection order.
        intrinsics: the camera.
        skipped: ``(detection index, reason)`` of each detection without a pose (too few valid depth pixels);
            ``(-1, reason)`` when the image had none at all.
        num_detections: how many objects the masks held.
        key: the image's name (its path, or ``image_<i>``).
    """

    objects: tuple[ObjectPose, ...]
    intrinsics: Intrinsics
    skipped: tuple[tuple[int, str], ...] = ()
    num_detections: int = 0
    key: str = ""

    def to_dict(self) -> dict[str, Any]:
        c = self.intrinsics
        return {
            "image": self.key,
            "intrinsics": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width, "height": c.height},
            "num_detections": self.num_detections,
            "objects": [o.to_dict() for o in self.objects],
            "skipped": [{"detection": j, "reason": r} for j, r in self.skipped],
            "units": "metres, camera frame (x right, y down, z forward); p_cam = R @ p_obj + t",
        }


@dataclass(frozen=True, eq=False)
class MonoDiff9DPipelineOutput:
    """What a :class:`MonoDiff9DPipeline` call returns, whatever its input (as a diffusers pipeline's output).

    Attributes:
        poses: one :class:`PoseOutput` per input image, in input order: a list of one for a single image
            (``pipe(rgb, K).poses[0].objects``), of ``len(images)`` for a list or tuple of images.
    """

    poses: list[PoseOutput]

    def to_tuple(self) -> tuple[list[PoseOutput]]:
        """``(poses,)``, what a call with ``return_dict=False`` returns."""
        return (self.poses,)


@dataclass(frozen=True, eq=False)
class ObjectPredictions:
    """Poses of B objects, float64 numpy: ``rotation (B, 3, 3)``, ``translation (B, 3)`` metres camera frame,
    ``size (B, 3)`` metres (non-negative: a predicted extent of -a is the same box as +a); ``spread (B, 3)``
    (rotation deg, translation m, size m) when K > 1, else None."""

    rotation: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    spread: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.rotation.shape[0])


# ----------------------------------------------------------------------------------------------
# Input coercion.
# ----------------------------------------------------------------------------------------------


def as_rgb(image: ImageLike, what: str = "image") -> np.ndarray:
    """An ``(H, W, 3) uint8`` RGB array from an array, a PIL image or a path (PNG/JPEG).

    Raises:
        ValueError / FileNotFoundError: naming ``what`` and what was expected.
    """
    if isinstance(image, str | os.PathLike):
        return read_color(image)
    if hasattr(image, "convert") and hasattr(image, "size"):  # a PIL image
        image = np.asarray(image.convert("RGB"))
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8 or min(a.shape[:2]) < 1:
        raise ValueError(f"{what}: expected an (H, W, 3) uint8 RGB image, got {a.dtype} shape {a.shape}")
    return np.ascontiguousarray(a)


def as_intrinsics(intrinsics: IntrinsicsLike, image_hw: tuple[int, int], what: str = "intrinsics") -> Intrinsics:
    """:class:`Intrinsics` for an image of ``image_hw`` (pixels): from an Intrinsics (its size must match), a
    ``(fx, fy, cx, cy)`` sequence or a (3, 3) row-major camera matrix (both take the image's size), all checked
    by the one validator of :mod:`monodiff9d.geometry.camera` (errors name ``what``)."""
    h, w = int(image_hw[0]), int(image_hw[1])
    if isinstance(intrinsics, Intrinsics):
        if (intrinsics.height, intrinsics.width) != (h, w):
            raise ValueError(
                f"{what}: the camera is for {intrinsics.width}x{intrinsics.height} images but the image is {w}x{h} "
                "(resize the image, or give the resized image's camera: Intrinsics.resized)"
            )
        return intrinsics
    return Intrinsics.from_values(intrinsics, w, h, what=what)


def _detections(masks: Sequence[Instance], image_hw: tuple[int, int], what: str) -> list[Detection]:
    dets = []
    for j, inst in enumerate(masks):
        if not isinstance(inst, Instance):
            raise ValueError(f"{what}[{j}]: expected a monodiff9d.perception.Instance, got {type(inst).__name__}")
        if inst.mask.shape != tuple(image_hw):
            raise ValueError(f"{what}[{j}]: mask shape {inst.mask.shape} differs from the image's {tuple(image_hw)}")
        dets.append(Detection(inst.category, inst.score, inst.box, inst.mask))
    return dets


def _resolve(kind: str, value: Any, options: Mapping[str, Any] | None) -> Any:
    """A perception backend from a registry name (with its options) or an object used as it is."""
    if value is None or not isinstance(value, str):
        if options:
            raise ValueError(f"{kind}_options: given for a {kind} that is not a registry name")
        return value
    from monodiff9d.perception import registry  # the backends import heavy libraries only when built

    build = registry.depth_estimator if kind == "depth" else registry.segmenter
    return build(value, **dict(options or {}))


# ----------------------------------------------------------------------------------------------
# The pipeline.
# ----------------------------------------------------------------------------------------------


#: Seeds run from 0 to 2**64 - 1: the range of ``torch.Generator.manual_seed`` (which turns a negative seed into
#: 2**64 + seed, so -1 and 2**64 - 1 would be one seed under two names) and of the numpy seeds derived from it.
MAX_SEED: int = 2**64 - 1


def check_seed(value: Any, name: str = "seed") -> int:
    """``value`` as a seed, an integer in [0, :data:`MAX_SEED`] (the point draws', the sampling noise's).

    Raises:
        ValueError: naming ``name`` (``point_seed``, ``--seed``) with the valid range.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= MAX_SEED:
        raise ValueError(f"{name}: expected an integer in [0, 2**64 - 1], got {value!r}")
    return int(value)


def check_min_score(value: Any, name: str = "min_score") -> float:
    """``value`` as a detection-score threshold in [0, 1] (scores are confidences in [0, 1]: a threshold above 1
    would drop every detection without a word, one below 0 means nothing).

    Raises:
        ValueError: naming ``name`` (``min_score``, ``--min-score``).
    """
    return checked_number(name, value, 0.0, 1.0)


def model_sample(model: torch.nn.Module) -> SampleConfig:
    """How a network's objects are cut: at its ``config.crop_size`` (the crop side it was trained on), 1024 points;
    the defaults for a module without a :class:`~monodiff9d.model.config.ModelConfig`."""
    crop = getattr(getattr(model, "config", None), "crop_size", DEFAULT_SAMPLE.crop_size)
    return DEFAULT_SAMPLE if crop == DEFAULT_SAMPLE.crop_size else SampleConfig(crop_size=crop)


class MonoDiff9DPipeline:
    """Model + diffusion config + (optional) depth estimator and segmenter.

    Args:
        model: a :class:`~monodiff9d.model.network.MonoDiff9DNet` (any device).
        diffusion: how to sample it (the config it was trained with).
        depth: a :class:`~monodiff9d.perception.base.DepthEstimator`, a registry name (``"dinov2-dpt"``,
            ``"synthetic-trained"``, ...; options in ``depth_options``) or None (depth then comes per call).
        segmenter: a :class:`~monodiff9d.perception.base.Segmenter`, a registry name or None (masks per call).
        sample: crop / point settings; None: the model's (its ``config.crop_size``, 1024 points), what it was
            trained on.
        point_seed: seeds the point draws (image ``i`` of a call, detection ``j``); with the sampling generator's
            seed it makes every output reproducible. An integer in [0, 2**64 - 1].
        min_score: detections below this score (in [0, 1]) are dropped before pose estimation.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        diffusion: DiffusionConfig,
        *,
        depth: Any = None,
        segmenter: Any = None,
        depth_options: Mapping[str, Any] | None = None,
        segmenter_options: Mapping[str, Any] | None = None,
        sample: SampleConfig | None = None,
        point_seed: int = 0,
        min_score: float = 0.0,
    ) -> None:
        if not isinstance(diffusion, DiffusionConfig):
            raise TypeError(f"diffusion: expected a DiffusionConfig, got {type(diffusion).__name__}")
        self.model = model
        self.diffusion = diffusion
        self.depth = _resolve("depth", depth, depth_options)
        self.segmenter = _resolve("segmenter", segmenter, segmenter_options)
        self.sample = sample if sample is not None else model_sample(model)
        self.point_seed = check_seed(point_seed, "point_seed")
        self.min_score = min_score
        self._schedulers: dict[int, Any] = {}
        #: how the weights were made (steps, seed, git commit, training config), as stored in the weights file
        self.provenance: dict[str, Any] = {}

    # --- construction -----------------------------------------------------------------------------
    @classmethod
    def from_pretrained(
        cls,
        checkpoint: str | os.PathLike[str] | None = None,
        *,
        depth: Any = None,
        segmenter: Any = None,
        device: torch.device | str | None = None,
        diffusion: DiffusionConfig | None = None,
        **kwargs: Any,
    ) -> MonoDiff9DPipeline:
        """Load a weights file (``train``'s ``model.pt``, ``convert-official``'s output) or a training
        checkpoint (``checkpoints/last.pt``), safely (``weights_only``).

        With no ``checkpoint``, the release pose model (``weights/pose_model.pt``, see :mod:`monodiff9d.release`)
        and, unless ``depth`` / ``segmenter`` are given, the release depth network and segmenter (the
        ``synthetic-trained`` backends): ``MonoDiff9DPipeline.from_pretrained()(image, camera)`` poses an RGB image.
        With a ``checkpoint``, ``depth`` and ``segmenter`` stay as given (None: depth and masks come per call).
        Depth and masks passed to a call are used over the backends either way.

        The diffusion config is the one stored with the weights (the run's); ``diffusion`` overrides it. A file
        without one (an older weights file) samples with the ``paper`` preset, the official sampler.
        ``device``: None picks CUDA when available, else the CPU. Other keywords go to the constructor.
        """
        from monodiff9d.model.weights import network_from_checkpoint, read_checkpoint

        device = resolve_device(device, "device")  # before the weights are read: a bad device wastes no load
        if checkpoint is None:
            from monodiff9d.release import RELEASE_BACKEND, release_weight, with_release_checkpoint

            checkpoint = release_weight("pose")
            for kind, key in (("depth", "depth_options"), ("segmenter", "segmenter_options")):
                given = depth if kind == "depth" else segmenter
                if given is None or given == RELEASE_BACKEND:
                    kwargs[key] = with_release_checkpoint(kind, RELEASE_BACKEND, kwargs.get(key) or {})
                    depth, segmenter = (RELEASE_BACKEND, segmenter) if kind == "depth" else (depth, RELEASE_BACKEND)
        ck = read_checkpoint(checkpoint)
        if diffusion is None:
            stored = ck.get("diffusion")
            diffusion = DiffusionConfig.from_dict(stored, f"{checkpoint}: diffusion") if stored else None
            diffusion = diffusion or diffusion_preset("paper")
        model = network_from_checkpoint(ck, checkpoint)
        pipe = cls(model, diffusion, depth=depth, segmenter=segmenter, **kwargs)
        pipe.provenance = dict(ck.get("provenance") or {})
        return pipe.to(device)

    @property
    def device(self) -> torch.device:
        p = next(self.model.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    def to(self, device: torch.device | str) -> MonoDiff9DPipeline:
        """Move the pose model to ``device`` (perception backends keep their own device option).

        Raises:
            ValueError: ``device`` is not a device name, or names one this machine does not have.
        """
        dev = resolve_device(device, "device")
        try:
            self.model.to(dev)
        except (RuntimeError, AssertionError) as e:  # torch asserts when it was built without CUDA
            first = next((line for line in str(e).splitlines() if line.strip()), type(e).__name__)
            raise ValueError(f"device {device}: not usable here ({first})") from e
        return self

    @property
    def min_score(self) -> float:
        """Detections below this score (in [0, 1]) are dropped before pose estimation."""
        return self._min_score

    @min_score.setter
    def min_score(self, value: float) -> None:
        self._min_score = check_min_score(value)

    def check_sampling(
        self,
        num_inference_steps: Any = None,
        num_hypotheses: Any = None,
        *,
        names: tuple[str, str] = ("num_inference_steps", "num_hypotheses"),
    ) -> tuple[int, int]:
        """``(S, K)``, the DDIM steps and hypotheses per object a call samples with (None: the diffusion
        config's), checked: S in [1, ``num_train_timesteps``] (:meth:`DiffusionConfig.check_steps`), K in
        [1, ``MAX_HYPOTHESES``] (:func:`~monodiff9d.diffusion.config.check_num_hypotheses`).

        Every call checks its arguments here before any work; the command lines call it with ``names``
        ``("--steps", "--hypotheses")`` right after loading the model, before any image is read.

        Raises:
            ValueError: naming the argument.
        """
        steps, k = self.diffusion.sampling_steps, self.diffusion.num_hypotheses
        if num_inference_steps is not None:
            steps = self.diffusion.check_steps(num_inference_steps, names[0])
        if num_hypotheses is not None:
            k = check_num_hypotheses(num_hypotheses, names[1])
        return steps, k

    def _scheduler(self, steps: int) -> Any:
        if steps not in self._schedulers:
            self._schedulers[steps] = make_sampling_scheduler(self.diffusion, steps)
        return self._schedulers[steps]

    def _generator(self, generator: torch.Generator | None) -> torch.Generator:
        if generator is None:
            # Reproducible by default: the same inputs give the same poses.
            return torch.Generator(device=self.device).manual_seed(0)
        if not isinstance(generator, torch.Generator):
            raise ValueError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
        if torch.device(generator.device).type != self.device.type:
            raise ValueError(f"generator: on {generator.device}, the model on {self.device}; make it on the model's")
        return generator

    # --- the core: objects -> poses ----------------------------------------------------------------
    @torch.inference_mode()
    def predict_objects(
        self,
        objects: ObjectBatch,
        generator: torch.Generator | None = None,
        *,
        num_inference_steps: int | None = None,
        num_hypotheses: int | None = None,
    ) -> ObjectPredictions:
        """Poses of a batch of object samples (all in one network pass per DDIM step).

        Args:
            objects: ``rgb (B, 3, S, S)``, ``points (B, N, 3)`` metres camera frame, ``category (B,)``.
            generator: the initial noise (on the model's device); None: a fresh one seeded 0.
            num_inference_steps: DDIM steps S in [1, T] (default: the diffusion config's, 2 in the paper).
            num_hypotheses: K samples per object, aggregated, in [1, ``MAX_HYPOTHESES``] (default: the config's,
                1 in the paper).

        Raises:
            ValueError: S or K out of range (:meth:`check_sampling`), even for an empty batch.
        """
        steps, k = self.check_sampling(num_inference_steps, num_hypotheses)
        model = self.model
        model.eval()
        device = self.device
        if len(objects) == 0:
            z = np.zeros((0, 3))
            return ObjectPredictions(np.zeros((0, 3, 3)), z, z.copy())
        rgb, points, cats = objects.rgb.to(device), objects.points.to(device), objects.category.to(device)
        cond = model.encode(rgb, points)
        spread = None
        if model.config.diffusion:
            out = sample_poses(
                model,
                cond,
                self._scheduler(steps),
                self.diffusion,
                self._generator(generator),
                num_hypotheses=k,
                categories=cats,
            )
            R, t, s = out.rotation, out.translation, out.size
            if out.num_hypotheses > 1:
                spread = torch.stack([out.rotation_spread_deg, out.translation_std, out.size_std], dim=-1)
                spread = spread.double().cpu().numpy()
        else:
            s, t_rel, R = unpack_pose(model.regress(cond) * self.diffusion.pose_scale(cond.centroid.device))
            t = t_rel + cond.centroid
            R = project_to_so3(R) if self.diffusion.project_rotation else R
        # The box of extents s is the box of |s| (corners at +-s/2), so sizes are reported positive; IoU and every
        # metric are unchanged by it.
        size = s.double().abs().cpu().numpy()
        return ObjectPredictions(R.double().cpu().numpy(), t.double().cpu().numpy(), size, spread)

    # --- frames (datasets): the evaluation path -----------------------------------------------------
    def predict_frames(
        self,
        batches: Iterable[FrameBatch],
        generator: torch.Generator | None = None,
        *,
        num_inference_steps: int | None = None,
        num_hypotheses: int | None = None,
    ) -> list[ImageResult]:
        """NOCS results (one :class:`ImageResult` per frame, in order) for the test frames of ``batches``
        (e.g. a :func:`~monodiff9d.data.loaders.make_test_loader`); what validation and ``evaluate`` score."""
        self.check_sampling(num_inference_steps, num_hypotheses)  # before the first frame is read
        gen = self._generator(generator)
        results: list[ImageResult] = []
        for batch in batches:
            pred = self.predict_objects(
                batch.objects, gen, num_inference_steps=num_inference_steps, num_hypotheses=num_hypotheses
            )
            results.extend(frame_results(batch, pred))
        return results

    # --- images: the user path ------------------------------------------------------------------------
    def __call__(
        self,
        image: ImageLike | Sequence[ImageLike],
        intrinsics: IntrinsicsLike | Sequence[IntrinsicsLike],
        *,
        masks: Sequence[Instance] | Sequence[Sequence[Instance]] | None = None,
        depth: np.ndarray | Sequence[np.ndarray] | None = None,
        num_inference_steps: int | None = None,
        num_hypotheses: int | None = None,
        generator: torch.Generator | None = None,
        return_dict: bool = True,
    ) -> MonoDiff9DPipelineOutput | tuple[list[PoseOutput]]:
        """The 9D pose of every object in one image or in a list of images (all objects in one network batch).

        Args:
            image: (H, W, 3) uint8 RGB array, PIL image or path; or a list (or tuple) of them.
            intrinsics: :class:`Intrinsics`, ``(fx, fy, cx, cy)`` or a (3, 3) matrix, pixels; for a list of images
                one for all or a list with one per image.
            masks: the objects, overriding the segmenter: a list of :class:`Instance`; for a list of images a list
                of such lists, one per image.
            depth: (H, W) metres, overriding the depth estimator (an RGB-D camera's depth; 0 = no depth); for a list
                of images a list with one per image.
            num_inference_steps, num_hypotheses, generator: see :meth:`predict_objects`.
            return_dict: False returns the tuple ``(poses,)`` instead (diffusers' ``return_dict``).

        Returns:
            A :class:`MonoDiff9DPipelineOutput` whose ``poses`` holds one :class:`PoseOutput` per image, in input
            order; a single image (not in a list) gives a list of one: ``pipe(rgb, K).poses[0]``.
        """
        self.check_sampling(num_inference_steps, num_hypotheses)  # before any image is read or depth estimated
        single = not isinstance(image, list | tuple)
        images = [image] if single else list(image)
        cams, masks_in, depth_in = _per_image_inputs(len(images), single, intrinsics, masks, depth)
        items = [self._frame_sample(i, img, cams[i], masks_in[i], depth_in[i]) for i, img in enumerate(images)]
        batch = collate_frames(items)
        pred = self.predict_objects(
            batch.objects, generator, num_inference_steps=num_inference_steps, num_hypotheses=num_hypotheses
        )
        poses = _pose_outputs(batch, pred)
        return MonoDiff9DPipelineOutput(poses) if return_dict else (poses,)

    def _frame_sample(
        self, i: int, image: ImageLike, intrinsics: IntrinsicsLike, masks: Sequence[Instance] | None, depth: Any
    ) -> FrameSamples:
        """Image ``i`` of a call as :func:`~monodiff9d.data.loaders.frame_samples`' per-object samples: its
        detections (the given masks or the segmenter's, at least ``min_score``) and, when it has any, its depth
        (given or estimated), metres."""
        key = str(image) if isinstance(image, str | os.PathLike) else f"image_{i}"
        rgb = as_rgb(image, f"image {key}")
        intr = as_intrinsics(intrinsics, rgb.shape[:2], f"intrinsics of {key}")
        if masks is not None:
            dets = _detections(masks, rgb.shape[:2], f"masks of {key}")
        elif self.segmenter is not None:
            dets = _detections(self.segmenter(rgb), rgb.shape[:2], f"segmenter output for {key}")
        else:
            raise ValueError("masks: none given and the pipeline has no segmenter (pass segmenter= or masks=)")
        dets = [d for d in dets if d.score >= self.min_score]
        d_map = self._depth_map(rgb, intr, depth, key) if dets else None
        return frame_samples(key, rgb, intr, dets, d_map, self.sample, self.point_seed, i)

    def _depth_map(self, rgb: np.ndarray, intrinsics: Intrinsics, depth: Any, key: str) -> np.ndarray:
        """The ``(H, W)`` float32 depth, metres, of image ``key``: ``depth`` when given, else the estimator's."""
        if depth is not None:
            return check_depth_output(depth, rgb.shape, f"depth of {key}")
        if self.depth is None:
            raise ValueError("depth: none given and the pipeline has no depth estimator (pass depth=)")
        return check_depth_output(self.depth(rgb, intrinsics), rgb.shape, getattr(self.depth, "name", "depth"))


def _per_image_inputs(
    n: int, single: bool, intrinsics: Any, masks: Any, depth: Any
) -> tuple[list[Any], list[Any], list[Any]]:
    """The camera, masks and depth of each of the ``n`` images of a call (None where not given).

    A camera is shared by every image unless a list of cameras is given; masks and depth of a list of images must
    be lists with one entry per image.

    Raises:
        ValueError: a list of the wrong length.
    """

    def per_image(value: Any, name: str) -> list[Any]:
        if value is None:
            return [None] * n
        if single:
            return [value]
        if not isinstance(value, list | tuple) or len(value) != n:
            raise ValueError(f"{name}: expected a list with one entry per image ({n}), got {type(value).__name__}")
        return list(value)

    def one_camera(c: Any) -> bool:
        return isinstance(c, Intrinsics) or np.shape(c) in ((4,), (3, 3))

    per_camera = not single and isinstance(intrinsics, list | tuple) and all(one_camera(c) for c in intrinsics)
    if per_camera and len(intrinsics) != n:
        raise ValueError(f"intrinsics: {len(intrinsics)} cameras for {n} images")
    cams = list(intrinsics) if per_camera else [intrinsics] * n
    return cams, per_image(masks, "masks"), per_image(depth, "depth")


def _pose_outputs(batch: FrameBatch, pred: ObjectPredictions) -> list[PoseOutput]:
    frame_of = batch.objects.frame.cpu().numpy() if batch.objects.frame is not None else np.zeros(0, int)
    outs = []
    for i, fs in enumerate(batch.frames):
        objs = []
        for k in np.nonzero(frame_of == i)[0]:
            j = batch.object_index[k]
            det = fs.detections[j]
            spread = None if pred.spread is None else PoseSpread(*(float(v) for v in pred.spread[k]))
            objs.append(
                ObjectPose(
                    category=det.class_id,
                    score=float(det.score),
                    rotation=pred.rotation[k],
                    translation=pred.translation[k],
                    size=pred.size[k],
                    box=tuple(int(v) for v in det.box),
                    detection=int(j),
                    spread=spread,
                )
            )
        outs.append(PoseOutput(tuple(objs), fs.intrinsics, fs.skipped, len(fs.detections), fs.key))
    return outs


def frame_results(batch: FrameBatch, pred: ObjectPredictions) -> list[ImageResult]:
    """One NOCS results dict per frame of ``batch``, written as the official ``test_func`` writes them:
    ``pred_RTs[:3, :3] = R * ||s||``, ``pred_RTs[:3, 3] = t``, ``pred_scales = s / ||s||``."""
    R, t, size = pred.rotation, pred.translation, pred.size
    frame_of = batch.objects.frame.cpu().numpy() if batch.objects.frame is not None else np.zeros(0, int)
    out = []
    for i, fs in enumerate(batch.frames):
        gt = fs.ground_truth
        sel = np.nonzero(frame_of == i)[0]
        det_idx = [batch.object_index[k] for k in sel]
        scale = np.linalg.norm(size[sel], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            scales = size[sel] / scale[:, None]
        d = {
            "gt_class_ids": gt.class_ids if gt is not None else np.zeros(0, np.int64),
            "gt_RTs": gt.poses if gt is not None else np.zeros((0, 4, 4)),
            "gt_scales": gt.extents if gt is not None else np.zeros((0, 3)),
            "gt_handle_visibility": gt.handle_visible.astype(np.int64) if gt is not None else np.zeros(0, np.int64),
            "pred_class_ids": np.array([fs.detections[j].class_id for j in det_idx], dtype=np.int64),
            "pred_RTs": compose_srt(R[sel], t[sel], scale) if sel.size else np.zeros((0, 4, 4)),
            "pred_scales": scales,
            "pred_scores": np.array([fs.detections[j].score for j in det_idx], dtype=np.float64),
            "pred_bboxes": np.array([fs.detections[j].box for j in det_idx], dtype=np.int64).reshape(-1, 4),
            "image_id": fs.key.replace("/", "_"),
        }
        # A degenerate prediction (e.g. the singular raw rotation of an untrained paper-preset model) is scored as
        # a miss and counted in extra['dropped_predictions'], never a crash of validation or evaluate.
        out.append(ImageResult.from_dict(d, source=fs.key, lenient=True))
    return out


def save_pose_json(path: str | os.PathLike[str], output: PoseOutput, extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``output.to_dict()`` (plus ``extra``) as JSON, atomically."""
    import json

    from monodiff9d.io import atomic_write_text

    d = {**output.to_dict(), **dict(extra or {})}
    atomic_write_text(path, json.dumps(d, indent=1))
    return Path(path)
