"""Validation: sample poses for test frames through the inference pipeline and score them with the NOCS evaluator.

Poses come from :meth:`monodiff9d.pipeline.MonoDiff9DPipeline.predict_frames`, the code ``evaluate`` and
``predict`` run, so a validation score is what a user of the trained model gets.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from monodiff9d.data.loaders import FrameBatch
from monodiff9d.diffusion.config import DiffusionConfig
from monodiff9d.evaluation.metrics import EvaluationResult, evaluate
from monodiff9d.evaluation.results import ImageResult
from monodiff9d.pipeline import MonoDiff9DPipeline


def predict_frames(
    model: torch.nn.Module,
    diffusion: DiffusionConfig,
    batches: Iterable[FrameBatch],
    generator: torch.Generator,
    device: torch.device | str | None = None,
) -> list[ImageResult]:
    """Run the model (on its own device; ``device`` is accepted for compatibility and must agree) on test frames
    (all objects of a batch in one pass); NOCS results in frame order."""
    pipe = MonoDiff9DPipeline(model, diffusion)
    if device is not None and torch.device(device).type != pipe.device.type:
        raise ValueError(f"device: {device}, but the model is on {pipe.device}")
    return pipe.predict_frames(batches, generator)


def validate(
    model: torch.nn.Module,
    diffusion: DiffusionConfig,
    batches: Iterable[FrameBatch],
    generator: torch.Generator,
    device: torch.device | str | None = None,
    iou_variant: str = "aabb",
) -> tuple[EvaluationResult, list[ImageResult]]:
    """:func:`predict_frames` then the NOCS evaluator; the model is left in eval mode."""
    results = predict_frames(model, diffusion, batches, generator, device)
    return evaluate(results, iou_variant=iou_variant), results
