"""How wrong a depth estimate is, against the sensor depth.

The reference is each frame's :meth:`~monodiff9d.data.frames.FrameRef.read_clean_depth`: the exact depth where
the data have one beside a sensor-like ``_depth.png`` (the synthetic generator's ``_depth_clean.png``), else the
sensor depth (REAL275, CAMERA25). "Sensor depth" below means that reference.

* :func:`object_depth_error` compares a depth source with the sensor depth under each frame's ground-truth
  instance masks (the pixels MonoDiff9D back-projects), the measure of the paper's Fig. 1 (mean absolute
  depth error of the object points, about 10-20 cm for its DINOv2 depth on REAL275).
* :func:`evaluate_depth` scores any :class:`~monodiff9d.perception.DepthEstimator` on frames with a sensor depth
  (:class:`DepthMetrics`: AbsRel and RMSE over the valid pixels, and the mean absolute error of the object pixels,
  under the ground-truth masks, in centimetres); the depth network's training validates with it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from monodiff9d.data.frames import BACKGROUND_ID, FrameRef
from monodiff9d.data.sources import DepthSource, frame_depth
from monodiff9d.perception.base import DepthEstimator, check_depth_output


@dataclass(frozen=True)
class DepthErrorStats:
    """Depth error of the object points (sensor-valid pixels under the ground-truth masks where the source
    has a depth too), metres unless noted.

    Attributes:
        frames, objects, pixels: what was measured.
        mean_abs, median_abs, p90_abs: of |estimate - sensor| over all object pixels.
        mean_abs_rel: mean of |estimate - sensor| / sensor over all object pixels (a fraction).
        object_mean_abs: mean over objects of each object's mean |error|; object_median_abs its median.
        scale_log_std: std over frames of ``log(median(estimate / sensor))`` under the masks (the spread of
            the per-image global scale; 0 for a source without a global scale error).
        scale_median: median over frames of that per-image ratio.
    """

    frames: int
    objects: int
    pixels: int
    mean_abs: float
    median_abs: float
    p90_abs: float
    mean_abs_rel: float
    object_mean_abs: float
    object_median_abs: float
    scale_log_std: float
    scale_median: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def format(self) -> str:
        return (
            f"{self.frames} frames, {self.objects} objects, {self.pixels} object pixels: mean |error| "
            f"{self.mean_abs:.3f} m, median {self.median_abs:.3f} m, p90 {self.p90_abs:.3f} m, "
            f"mean |error|/depth {self.mean_abs_rel:.3f}, per-object mean {self.object_mean_abs:.3f} m "
            f"(median {self.object_median_abs:.3f} m), per-image scale log std {self.scale_log_std:.3f}"
        )


def object_depth_error(
    frames: Iterable[FrameRef],
    source: DepthSource,
    *,
    model_extents: Mapping[str, np.ndarray] | None = None,
    on_progress: Callable[[int], Any] | None = None,
) -> DepthErrorStats:
    """The error of ``source`` against the sensor depth under the ground-truth masks of ``frames``.

    Raises:
        ValueError: no frame had an object pixel with both depths.
    """
    errs, rels, obj_means, ratios = [], [], [], []
    n_frames = 0
    for ref in frames:
        rgb = ref.read_color()
        est = frame_depth(source, ref, rgb, ref.read_intrinsics()).astype(np.float64)  # the one depth check
        gt_depth = ref.read_clean_depth().astype(np.float64)  # the exact depth where the data have one
        gt = ref.read_ground_truth(model_extents)
        imap = ref.read_instance_map()
        both = (gt_depth > 0) & (est > 0) & np.isfinite(est)
        frame_ratios = []
        for iid in gt.instance_ids:
            m = (imap == iid) & both
            if not m.any():
                continue
            e = np.abs(est[m] - gt_depth[m])
            errs.append(e)
            rels.append(e / gt_depth[m])
            obj_means.append(float(e.mean()))
            frame_ratios.append(est[m] / gt_depth[m])
        if frame_ratios:
            ratios.append(float(np.median(np.concatenate(frame_ratios))))
        n_frames += 1
        if on_progress is not None:
            on_progress(1)
    if not errs:
        raise ValueError(f"object_depth_error: no object pixel with a depth in {n_frames} frames")
    e = np.concatenate(errs)
    log_r = np.log(np.asarray(ratios))
    return DepthErrorStats(
        frames=n_frames,
        objects=len(obj_means),
        pixels=int(e.size),
        mean_abs=float(e.mean()),
        median_abs=float(np.median(e)),
        p90_abs=float(np.percentile(e, 90)),
        mean_abs_rel=float(np.concatenate(rels).mean()),
        object_mean_abs=float(np.mean(obj_means)),
        object_median_abs=float(np.median(obj_means)),
        scale_log_std=float(log_r.std()) if log_r.size > 1 else 0.0,
        scale_median=float(np.exp(np.median(log_r))),
    )


@dataclass(frozen=True)
class DepthMetrics:
    """The error of a depth estimate against the sensor depth.

    Attributes:
        frames: frames scored; pixels: valid pixels (sensor depth > 0 where the estimate is > 0 too);
            object_pixels: those under a ground-truth instance mask.
        abs_rel: mean over frames of each frame's mean ``|d - g| / g``.
        rmse_m: mean over frames of each frame's ``sqrt(mean (d - g)^2)``, metres.
        object_mae_cm: mean ``|d - g|`` over all object pixels, centimetres (None: no object pixel).
        scale: median over frames of each frame's ``median(d / g)`` (1: right on average; > 1: too far).
    """

    frames: int
    pixels: int
    object_pixels: int
    abs_rel: float
    rmse_m: float
    object_mae_cm: float | None
    scale: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def format(self) -> str:
        obj = f"{self.object_mae_cm:.1f} cm" if self.object_mae_cm is not None else "n/a"
        return (
            f"{self.frames} frames: AbsRel {self.abs_rel:.3f}, RMSE {self.rmse_m:.3f} m, object-pixel mean "
            f"|error| {obj}, scale {self.scale:.3f}"
        )


def evaluate_depth(
    estimator: DepthEstimator | Callable[[np.ndarray, Any], np.ndarray],
    frames: Sequence[FrameRef],
    *,
    on_progress: Callable[[int], Any] | None = None,
) -> DepthMetrics:
    """Score ``estimator`` (image, intrinsics -> metres) on ``frames`` against their sensor depth, at the images'
    own resolution (see :class:`DepthMetrics`). Object pixels are those of the frame's instance map (ids other
    than the background's 255).

    Raises:
        ValueError: no frame had a valid pixel.
    """
    rels, rmses, ratios, obj_err = [], [], [], []
    pixels = 0
    for ref in frames:
        rgb = ref.read_color()
        gt = ref.read_clean_depth().astype(np.float64)  # the exact depth where the data have one
        name = getattr(estimator, "name", "estimator")
        est = check_depth_output(estimator(rgb, ref.read_intrinsics()), rgb.shape, f"{name} on {ref.key}")
        est = est.astype(np.float64)
        if est.shape != gt.shape:
            raise ValueError(f"{ref.key}: the estimate is {est.shape} but the sensor depth is {gt.shape}")
        valid = (gt > 0) & np.isfinite(gt) & (est > 0) & np.isfinite(est)
        if valid.any():
            d, g = est[valid], gt[valid]
            rels.append(float(np.mean(np.abs(d - g) / g)))
            rmses.append(float(np.sqrt(np.mean((d - g) ** 2))))
            ratios.append(float(np.median(d / g)))
            pixels += int(valid.sum())
            objects = valid & (ref.read_instance_map() != BACKGROUND_ID)
            if objects.any():
                obj_err.append(np.abs(est[objects] - gt[objects]))
        if on_progress is not None:
            on_progress(1)
    if not rels:
        raise ValueError(f"evaluate_depth: no pixel with both depths in {len(frames)} frames")
    e = np.concatenate(obj_err) if obj_err else np.zeros(0)
    return DepthMetrics(
        frames=len(rels),
        pixels=pixels,
        object_pixels=int(e.size),
        abs_rel=float(np.mean(rels)),
        rmse_m=float(np.mean(rmses)),
        object_mae_cm=float(e.mean() * 100) if e.size else None,
        scale=float(np.median(ratios)),
    )
