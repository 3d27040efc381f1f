"""The learning-rate schedules of the three networks' recipes, each a pure function of the step (exact on resume by
construction), each run through ``torch.optim.lr_scheduler.LambdaLR``.

* :func:`cyclic_lr` (the pose network, the paper's): triangular cyclic LR (Smith 2017), as
  ``torch.optim.lr_scheduler.CyclicLR(mode='triangular')``: the rate climbs linearly from ``lr_min`` to ``lr_max``
  over ``step_size`` steps, falls back over the next ``step_size``, and repeats. With ``restart_every`` both bounds
  are scaled by ``restart_decay ** (step // restart_every)``, which is what the official code does by rebuilding its
  CyclicLR every 100 epochs while stepping it with the global iteration.
* :func:`warmup_cosine` (the depth network): a linear warm-up, then a cosine decay to a floor at the last step.
* :func:`segmenter_lr_factor` (the segmenter, torchvision's detection recipe): a linear warm-up from a factor, then a
  cosine decay, steps at milestones, or a constant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import torch


class CyclicLRConfig(Protocol):
    """The fields :func:`cyclic_lr` reads (the pose run's :class:`~monodiff9d.training.pose.OptimConfig`)."""

    lr_min: float
    lr_max: float
    step_size: int
    restart_every: int | None
    restart_decay: float


def cyclic_lr(step: int, cfg: CyclicLRConfig) -> float:
    """Learning rate at ``step`` (0-based)."""
    cycle = math.floor(1 + step / (2 * cfg.step_size))
    x = abs(step / cfg.step_size - 2 * cycle + 1)
    scale = 1.0 if cfg.restart_every is None else cfg.restart_decay ** (step // cfg.restart_every)
    return scale * (cfg.lr_min + (cfg.lr_max - cfg.lr_min) * max(0.0, 1.0 - x))


def make_lr_scheduler(optimizer: torch.optim.Optimizer, cfg: CyclicLRConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """A LambdaLR whose rate is :func:`cyclic_lr` (the optimiser's base lr is set to 1)."""
    for g in optimizer.param_groups:
        g["lr"] = 1.0
        g["initial_lr"] = 1.0
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: cyclic_lr(step, cfg))


def warmup_cosine(step: int, *, warmup_steps: int, max_steps: int, min_factor: float) -> float:
    """The rate's multiplier at ``step`` (0-based): ``(step + 1) / warmup_steps`` during the warm-up, then a cosine
    from 1 down to ``min_factor`` at ``max_steps`` (and ``min_factor`` after)."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, max_steps - warmup_steps)
    t = min(1.0, (step - warmup_steps) / span)
    return min_factor + 0.5 * (1.0 - min_factor) * (1 + math.cos(math.pi * t))


def segmenter_lr_factor(
    step: int,
    *,
    schedule: str,
    warmup_steps: int,
    warmup_factor: float,
    max_steps: int,
    min_factor: float = 0.0,
    milestones: Sequence[int] = (),
    gamma: float = 0.1,
) -> float:
    """The rate's multiplier at ``step`` (0-based): linear from ``warmup_factor`` to 1 over ``warmup_steps``, then
    ``cosine`` (to ``min_factor`` at ``max_steps``), ``step`` (times ``gamma`` at each of ``milestones``) or
    ``constant``."""
    if step < warmup_steps:
        a = step / warmup_steps
        return warmup_factor * (1.0 - a) + a
    if schedule == "step":
        return gamma ** sum(step >= m for m in milestones)
    if schedule == "cosine":
        span = max(max_steps - warmup_steps, 1)
        t = min((step - warmup_steps) / span, 1.0)
        return min_factor + (1.0 - min_factor) * 0.5 * (1.0 + math.cos(math.pi * t))
    if schedule == "constant":
        return 1.0
    raise ValueError(f"lr_schedule: expected 'cosine', 'step' or 'constant', got {schedule!r}")
