"""Pose diffusion: diffusers DDPM/DDIM schedulers, the epsilon objective, DDIM sampling and aggregation.

Schedulers are kept apart from networks (diffusers' API shape): a network is any callable
``net(x_t (B, 15), t (B,) int64, cond) -> eps (B, 15)`` on the pose vector of :mod:`monodiff9d.model.pose`.
Nothing here holds module-level state; every trainer or pipeline builds its own schedulers from a
:class:`DiffusionConfig`, and all randomness comes from a ``torch.Generator`` passed in.
"""

from monodiff9d.diffusion.aggregate import (
    aggregate_rotations,
    chordal_mean,
    frame_from_y_axis,
    mean_y_axis,
    reduce_hypotheses,
    rotation_spread_deg,
    symmetric_chordal_mean,
    symmetry_mask,
    vector_spread,
)
from monodiff9d.diffusion.config import PRESETS, DiffusionConfig, preset
from monodiff9d.diffusion.loss import (
    TrainingTargets,
    noise_loss,
    training_targets,
)
from monodiff9d.diffusion.sampling import DenoiseStep, PoseSamples, denoise, expand_condition, sample_poses
from monodiff9d.diffusion.schedule import alphas_cumprod, make_sampling_scheduler, make_train_scheduler

__all__ = [
    "PRESETS",
    "DenoiseStep",
    "DiffusionConfig",
    "PoseSamples",
    "TrainingTargets",
    "aggregate_rotations",
    "alphas_cumprod",
    "chordal_mean",
    "denoise",
    "expand_condition",
    "frame_from_y_axis",
    "make_sampling_scheduler",
    "make_train_scheduler",
    "mean_y_axis",
    "noise_loss",
    "preset",
    "reduce_hypotheses",
    "rotation_spread_deg",
    "sample_poses",
    "symmetric_chordal_mean",
    "symmetry_mask",
    "training_targets",
    "vector_spread",
]
