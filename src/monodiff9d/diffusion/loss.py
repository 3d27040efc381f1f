"""The epsilon objective: training targets from the forward process and the two noise losses.

Training (DDPM, Ho et al. 2020): draw ``t ~ U{0, ..., T-1}`` and ``eps ~ N(0, I)`` per object, form
``x_t = sqrt(a_t) x_0 + sqrt(1 - a_t) eps`` (Eq. 4, the closed form of q(x_t | x_0)) and regress the
network's ``eps_theta(x_t, t, c)`` onto ``eps`` (the simplified objective, Eq. 14). ``x_0`` is the
15-d pose vector of :mod:`monodiff9d.model.pose` with the translation taken relative to the centroid
of the object's points (the official code diffuses ``gt_t - mean(points)``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch

from monodiff9d.diffusion.config import LOSS_KINDS
from monodiff9d.model.pose import POSE_DIM, ROTATION, SIZE, TRANSLATION, pack_pose


class TrainingTargets(NamedTuple):
    """One noised training batch.

    Attributes:
        x_t: (B, 15) noised pose vectors, the network input.
        timesteps: (B,) int64 in [0, T).
        noise: (B, 15) the epsilon used to noise x0.
        target: (B, 15) what the network must output: ``noise`` for the epsilon objective (the paper),
            x0 for ``prediction_type='sample'``, the velocity for ``'v_prediction'``.
    """

    x_t: torch.Tensor
    timesteps: torch.Tensor
    noise: torch.Tensor
    target: torch.Tensor


def _check_pair(eps_pred: torch.Tensor, eps: torch.Tensor) -> None:
    if eps_pred.ndim != 2 or eps_pred.shape[1] != POSE_DIM:
        raise ValueError(f"eps_pred: expected (B, {POSE_DIM}), got {tuple(eps_pred.shape)}")
    if eps.shape != eps_pred.shape:
        raise ValueError(f"eps: expected {tuple(eps_pred.shape)} like eps_pred, got {tuple(eps.shape)}")


def noise_loss(eps_pred: torch.Tensor, eps: torch.Tensor, kind: str = "official") -> torch.Tensor:
    """The noise-prediction loss, a scalar in the inputs' dtype.

    Args:
        eps_pred: (B, 15) the network's predicted noise.
        eps: (B, 15) the noise that was added.
        kind: ``'official'``: the official code's ``PoseDis``, with ``d = eps_pred - eps``:
            ``mean_b ||d_size||_2 + mean_b ||d_trans||_2 + mean_{b, j} ||d_R[:, j]||_2``: non-squared L2
            norms, the rotation's per *column* (``torch.norm(dR, dim=1)`` on (B, 3, 3)) averaged over the batch
            and the 3 columns. ``'squared'``: the paper's ``||eps - eps_theta||^2`` (Ho et al. 2020, Eq. 14),
            reduced as the squared L2 norm over all 15 components, then the batch mean (equivalently the sum
            over size, translation and rotation of each part's batch mean squared norm; 15x the elementwise MSE).
    Returns:
        () scalar, differentiable in ``eps_pred``.
    """
    _check_pair(eps_pred, eps)
    if kind not in LOSS_KINDS:
        raise ValueError(f"noise_loss: kind must be one of {list(LOSS_KINDS)}, got {kind!r}")
    d = eps_pred - eps
    if kind == "squared":
        return d.square().sum(dim=-1).mean()
    B = d.shape[0]
    size = torch.linalg.vector_norm(d[:, SIZE], dim=-1).mean()
    translation = torch.linalg.vector_norm(d[:, TRANSLATION], dim=-1).mean()
    # Row-major layout: dR[b, i, j] = d[b, 6 + 3 i + j]; the norm over dim 1 (rows) is the column norm.
    rotation = torch.linalg.vector_norm(d[:, ROTATION].reshape(B, 3, 3), dim=1).mean()
    return size + translation + rotation


def training_targets(
    scheduler: Any,
    size: torch.Tensor,
    translation: torch.Tensor,
    rotation: torch.Tensor,
    centroid: torch.Tensor,
    generator: torch.Generator | None,
    *,
    timesteps: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    scale: torch.Tensor | None = None,
) -> TrainingTargets:
    """Noise a batch of ground-truth poses at random timesteps (DDPM forward process, Eq. 4).

    Args:
        scheduler: a diffusers ``DDPMScheduler`` (see :func:`~monodiff9d.diffusion.schedule.make_train_scheduler`);
            uses ``config.num_train_timesteps``, ``config.prediction_type``, ``add_noise`` and, for
            ``'v_prediction'``, ``get_velocity``.
        size: (B, 3) metric box extents, metres.
        translation: (B, 3) object centre, metres, camera frame.
        rotation: (B, 3, 3) object-to-camera rotation.
        centroid: (B, 3) the mean of the object's points (camera frame, metres), subtracted from the translation.
        generator: the only source of randomness; a ``torch.Generator`` on the tensors' device. May be
            ``None`` only when both ``timesteps`` and ``noise`` are given.
        timesteps: optional (B,) int64 to use instead of drawing ``t ~ U{0..T-1}``.
        noise: optional (B, 15) to use instead of drawing ``eps ~ N(0, I)``.
        scale: optional (15,) unit of each component (:meth:`DiffusionConfig.pose_scale`): x0 is divided
            by it before noising. None: metres, as the official code.
    Returns:
        :class:`TrainingTargets` ``(x_t, timesteps, noise, target)`` on the inputs' device, in their dtype.
    """
    B = size.shape[0]
    if translation.shape != (B, 3) or centroid.shape != (B, 3) or rotation.shape != (B, 3, 3):
        raise ValueError(
            "training_targets: expected size (B,3), translation (B,3), rotation (B,3,3), centroid (B,3); got "
            f"{tuple(size.shape)}, {tuple(translation.shape)}, {tuple(rotation.shape)}, {tuple(centroid.shape)}"
        )
    if generator is None and (timesteps is None or noise is None):
        raise ValueError("training_targets: a torch.Generator is required unless timesteps and noise are given")
    x0 = pack_pose(size, translation - centroid, rotation)
    if scale is not None:
        x0 = x0 / scale.to(device=x0.device, dtype=x0.dtype)
    if noise is None:
        noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
    elif noise.shape != x0.shape:
        raise ValueError(f"training_targets: noise must be {tuple(x0.shape)}, got {tuple(noise.shape)}")
    if timesteps is None:
        T = int(scheduler.config.num_train_timesteps)
        timesteps = torch.randint(0, T, (B,), generator=generator, device=x0.device, dtype=torch.int64)
    elif timesteps.shape != (B,):
        raise ValueError(f"training_targets: timesteps must be ({B},), got {tuple(timesteps.shape)}")
    timesteps = timesteps.to(device=x0.device, dtype=torch.int64)
    x_t = scheduler.add_noise(x0, noise, timesteps)
    kind = getattr(scheduler.config, "prediction_type", "epsilon")
    if kind == "epsilon":
        target = noise
    elif kind == "sample":
        target = x0
    elif kind == "v_prediction":
        target = scheduler.get_velocity(x0, noise, timesteps)
    else:
        raise ValueError(f"training_targets: unsupported scheduler prediction_type {kind!r}")
    return TrainingTargets(x_t=x_t, timesteps=timesteps, noise=noise, target=target)
