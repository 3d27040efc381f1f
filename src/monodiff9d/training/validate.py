"""Validation: sample poses for test frames and score them with the NOCS evaluator.

:func:`predict_frames` turns one :class:`~monodiff9d.data.loaders.FrameBatch` into per-frame
:class:`~monodiff9d.evaluation.results.ImageResult` objects in the NOCS results layout, written as
the official ``test_func`` writes them: ``pred_RTs[:3, :3] = R * ||s||``, ``pred_RTs[:3, 3] = t``,
``pred_scales = s / ||s||``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch

from monodiff9d.data.loaders import FrameBatch
from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.diffusion.sampling import sample_poses
from monodiff9d.diffusion.schedule import make_sampling_scheduler
from monodiff9d.evaluation.metrics import EvaluationResult, evaluate
from monodiff9d.evaluation.results import ImageResult
from monodiff9d.geometry.rotations import project_to_so3
from monodiff9d.geometry.transforms import compose_srt
from monodiff9d.model.pose import unpack_pose


@torch.no_grad()
def predict_objects(
    model: torch.nn.Module,
    diffusion: DiffusionConfig,
    rgb: torch.Tensor,
    points: torch.Tensor,
    categories: torch.Tensor,
    generator: torch.Generator,
    scheduler: object | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses of B objects: ``R (B, 3, 3)``, ``t (B, 3)`` metres camera frame, ``size (B, 3)`` metres.

    ``scheduler``: a DDIM scheduler built from ``diffusion`` (reused across calls); None builds one.
    """
    cond = model.encode(rgb, points)
    if model.config.diffusion:
        sched = scheduler if scheduler is not None else make_sampling_scheduler(diffusion)
        out = sample_poses(model, cond, sched, diffusion, generator, categories=categories)
        R, t, s = out.rotation, out.translation, out.size
    else:
        s, t_rel, R = unpack_pose(model.regress(cond) * diffusion.pose_scale(cond.centroid.device))
        t = t_rel + cond.centroid
        R = project_to_so3(R) if diffusion.project_rotation else R
    return R.double().cpu().numpy(), t.double().cpu().numpy(), s.double().cpu().numpy()


def frame_results(batch: FrameBatch, R: np.ndarray, t: np.ndarray, size: np.ndarray) -> list[ImageResult]:
    """Assemble one results dict per frame of ``batch`` from the per-object poses."""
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
        out.append(ImageResult.from_dict(d, source=fs.key))
    return out


def predict_frames(
    model: torch.nn.Module,
    diffusion: DiffusionConfig,
    batches: Iterable[FrameBatch],
    generator: torch.Generator,
    device: torch.device | str = "cpu",
) -> list[ImageResult]:
    """Run the model on test frames (all objects of a batch in one pass); results in frame order."""
    model.eval()
    scheduler = make_sampling_scheduler(diffusion)  # one for every batch: set_timesteps once
    results: list[ImageResult] = []
    for batch in batches:
        ob = batch.objects
        if len(ob):
            R, t, s = predict_objects(
                model, diffusion, ob.rgb.to(device), ob.points.to(device), ob.category.to(device), generator, scheduler
            )
        else:
            R, t, s = np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3))
        results.extend(frame_results(batch, R, t, s))
    return results


def validate(
    model: torch.nn.Module,
    diffusion: DiffusionConfig,
    batches: Iterable[FrameBatch],
    generator: torch.Generator,
    device: torch.device | str = "cpu",
    iou_variant: str = "aabb",
) -> tuple[EvaluationResult, list[ImageResult]]:
    """:func:`predict_frames` then the NOCS evaluator; the model is left in eval mode."""
    results = predict_frames(model, diffusion, batches, generator, device)
    return evaluate(results, iou_variant=iou_variant), results
