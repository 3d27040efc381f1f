"""The learning-rate schedule as a pure function of the step (exact on resume by construction).

Triangular cyclic LR (Smith 2017), as ``torch.optim.lr_scheduler.CyclicLR(mode='triangular')``:
the rate climbs linearly from ``lr_min`` to ``lr_max`` over ``step_size`` steps, falls back over the
next ``step_size``, and repeats. With ``restart_every`` both bounds are scaled by
``restart_decay ** (step // restart_every)``, which is what the official code does by rebuilding its
CyclicLR every 100 epochs while stepping it with the global iteration.
"""

from __future__ import annotations

import math

import torch

from monodiff9d.training.config import OptimConfig


def cyclic_lr(step: int, cfg: OptimConfig) -> float:
    """Learning rate at ``step`` (0-based)."""
    cycle = math.floor(1 + step / (2 * cfg.step_size))
    x = abs(step / cfg.step_size - 2 * cycle + 1)
    scale = 1.0 if cfg.restart_every is None else cfg.restart_decay ** (step // cfg.restart_every)
    return scale * (cfg.lr_min + (cfg.lr_max - cfg.lr_min) * max(0.0, 1.0 - x))


def make_lr_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """A LambdaLR whose rate is :func:`cyclic_lr` (the optimiser's base lr is set to 1)."""
    for g in optimizer.param_groups:
        g["lr"] = 1.0
        g["initial_lr"] = 1.0
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: cyclic_lr(step, cfg))
