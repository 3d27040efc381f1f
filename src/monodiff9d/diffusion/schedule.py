"""diffusers schedulers built from a :class:`DiffusionConfig`, one fresh object per caller.

The official code keeps one module-level ``DDPMScheduler`` and one ``DDIMScheduler`` (stateful objects:
``set_timesteps`` and ``add_noise`` mutate them). Here every trainer or pipeline builds its own, so two
pipelines with different step counts can never interfere.

The math relied on, identical in diffusers 0.23.1 (the official code's) and the pinned 0.42.1:

* betas: ``linspace(beta_start, beta_end, T)`` in float32, or the cosine alpha-bar discretised with
  ``max_beta=0.999``; ``alphas_cumprod = cumprod(1 - betas)`` (float32).
* forward process (DDPM, Ho et al. 2020, Eq. 4): ``q(x_t | x_0) = N(sqrt(a_t) x_0, (1 - a_t) I)``, so
  ``add_noise(x0, eps, t) = sqrt(a_t) x0 + sqrt(1 - a_t) eps`` with ``a_t = alphas_cumprod[t]``.
* DDIM step (Song et al. 2021, Eq. 12), ``prev_t = t - T // S``:
  ``x0 = (x_t - sqrt(1 - a_t) eps) / sqrt(a_t)``, clipped when configured, then
  ``x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev - sigma^2) eps (+ sigma z)``, where ``a_prev = 1`` for
  ``prev_t < 0`` when ``set_alpha_to_one`` (so the last step returns the clipped x0).

Known diffusers quirk kept as is: the DDIM step always uses ``prev_t = t - T // S``; with trailing spacing
and ``T % S != 0`` the grid is not exactly evenly spaced (S=3: timesteps 999, 666, 332 but the step from 666
looks up alpha-bar at 333). It is exact for every S that divides T.
"""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from monodiff9d.diffusion.config import DiffusionConfig


def _common_kwargs(config: DiffusionConfig) -> dict[str, object]:
    return {
        "num_train_timesteps": config.num_train_timesteps,
        "beta_start": config.beta_start,
        "beta_end": config.beta_end,
        "beta_schedule": config.beta_schedule,
        "clip_sample": config.clip_sample,
        "clip_sample_range": config.clip_sample_range,
        "prediction_type": config.prediction_type,  # 'epsilon': the network predicts the noise (the paper)
        "timestep_spacing": config.timestep_spacing,
        "steps_offset": 0,
    }


def make_train_scheduler(config: DiffusionConfig) -> DDPMScheduler:
    """A new ``DDPMScheduler`` for training (forward noising with ``add_noise``).

    Only its ``alphas_cumprod`` matters for training; the DDPM sampling options are left at diffusers'
    defaults, as in the official code.
    """
    return DDPMScheduler(**_common_kwargs(config))


def make_sampling_scheduler(config: DiffusionConfig, num_steps: int | None = None) -> DDIMScheduler:
    """A new ``DDIMScheduler`` with ``set_timesteps`` already called.

    Args:
        config: schedule, spacing and clipping.
        num_steps: S; ``None`` uses ``config.sampling_steps``.
    Returns:
        the scheduler; ``scheduler.timesteps`` is an int64 CPU tensor (S,), largest first (it stays on
        the CPU: the sampler passes Python ints to ``step``, and the 0-d alphas broadcast to any device).
    """
    steps = config.sampling_steps if num_steps is None else config.check_steps(num_steps, "num_steps")
    scheduler = DDIMScheduler(**_common_kwargs(config), set_alpha_to_one=config.set_alpha_to_one)
    scheduler.set_timesteps(steps)
    return scheduler


def alphas_cumprod(config: DiffusionConfig) -> torch.Tensor:
    """``alpha-bar_t`` for t = 0..T-1, float32 (T,), as the schedulers compute it."""
    return make_train_scheduler(config).alphas_cumprod.clone()
