"""How wrong a depth source is where it matters: the error of the object points.

:func:`object_depth_error` compares a depth source with the sensor depth under each frame's ground-truth
instance masks (the pixels MonoDiff9D back-projects), the measure of the paper's Fig. 1 (mean absolute
depth error of the object points, about 10-20 cm for its DINOv2 depth on REAL275).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from monodiff9d.data.frames import FrameRef
from monodiff9d.data.sources import DepthSource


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
        est = np.asarray(source(ref, rgb, ref.read_intrinsics()), dtype=np.float64)
        gt_depth = ref.read_sensor_depth().astype(np.float64)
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
