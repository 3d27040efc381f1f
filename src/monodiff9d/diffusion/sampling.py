"""DDIM sampling of 15-d pose vectors, K hypotheses per object in one batched pass, and their aggregate.

Reverse process (DDIM, Song et al. 2021, Eq. 12, deterministic for eta = 0): from ``x_T ~ N(0, I)``, for
each ``t`` of the scheduler's S timesteps, ``eps = eps_theta(x_t, t, c)``,
``x0 = (x_t - sqrt(1 - a_t) eps) / sqrt(a_t)`` (clipped if configured) and
``x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps``; the last step has ``a_prev = 1`` and returns x0.

The network is duck-typed: any callable ``net(x_t (N, 15), t (N,) int64, cond) -> eps (N, 15)``. For K > 1
hypotheses the condition of each object is repeated K times (object-major: row ``b * K + k`` is hypothesis
k of object b) by :func:`expand_condition`; each step is then one network call on B*K rows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from diffusers import DDIMScheduler

from monodiff9d.diffusion.aggregate import (
    aggregate_rotations,
    reduce_hypotheses,
    rotation_spread_deg,
    symmetry_mask,
    vector_spread,
)
from monodiff9d.diffusion.config import DiffusionConfig, check_num_hypotheses
from monodiff9d.diffusion.schedule import make_sampling_scheduler
from monodiff9d.geometry.rotations import project_to_so3
from monodiff9d.model.pose import POSE_DIM, ROTATION, SIZE, TRANSLATION

EpsNet = Callable[[torch.Tensor, torch.Tensor, Any], torch.Tensor]


@dataclass(frozen=True)
class DenoiseStep:
    """What one DDIM step saw and produced; all (N, 15) in the diffused frame (translation centred)."""

    timestep: int
    sample: torch.Tensor  # x_t, the step's input
    eps: torch.Tensor  # the network's predicted noise
    pred_x0: torch.Tensor  # pred_original_sample, after clipping
    prev_sample: torch.Tensor  # x_{t_prev}, the next step's input


@dataclass(frozen=True)
class PoseSamples:
    """The sampler's output for B objects and K hypotheses each.

    Attributes:
        hypotheses: (B, K, 15) the final samples in the diffused frame: size (m), translation *relative to
            the centroid* (m, camera frame), raw row-major 3x3 rotation (never projected).
        centroid: (B, 3) the point centroid that was added back to the translations (m, camera frame).
        size: (B, 3) aggregated metric extents, metres.
        translation: (B, 3) aggregated object centre, metres, camera frame (centroid added back).
        rotation: (B, 3, 3) aggregated object-to-camera rotation: in SO(3) when ``project_rotation``; else the
            plain mean of the raw matrices (the official, unprojected output when K = 1). For K = 1 it is the
            (projected) sample itself; for K > 1 and a y-symmetric object its y column is the mean y axis and
            its x, z columns are a canonical completion (see :mod:`monodiff9d.diffusion.aggregate`).
        translation_std: (B,) RMS distance of the K translations to their mean, metres.
        size_std: (B,) RMS distance of the K sizes to their mean, metres.
        rotation_spread_deg: (B,) mean angle of the K (projected) rotations to the (projected) aggregate,
            degrees; the y-axis angle for y-symmetric objects.
        symmetric: (B,) bool, the objects aggregated as y-symmetric.
        timesteps: (S,) int64, the DDIM timesteps used, largest first.
        steps: per-step records (each tensor (B*K, 15), object-major) when requested, else empty.
    """

    hypotheses: torch.Tensor
    centroid: torch.Tensor
    size: torch.Tensor
    translation: torch.Tensor
    rotation: torch.Tensor
    translation_std: torch.Tensor
    size_std: torch.Tensor
    rotation_spread_deg: torch.Tensor
    symmetric: torch.Tensor
    timesteps: torch.Tensor
    steps: tuple[DenoiseStep, ...] = ()

    @property
    def num_hypotheses(self) -> int:
        return int(self.hypotheses.shape[1])

    def hypothesis_size(self) -> torch.Tensor:
        """(B, K, 3) per-hypothesis sizes, metres."""
        return self.hypotheses[..., SIZE]

    def hypothesis_translation(self) -> torch.Tensor:
        """(B, K, 3) per-hypothesis object centres, metres, camera frame (centroid added back)."""
        return self.hypotheses[..., TRANSLATION] + self.centroid[:, None, :]

    def hypothesis_rotation(self, project: bool = True) -> torch.Tensor:
        """(B, K, 3, 3) per-hypothesis rotations, projected onto SO(3) unless ``project=False``."""
        B, K = self.hypotheses.shape[:2]
        R = self.hypotheses[..., ROTATION].reshape(B, K, 3, 3)
        return project_to_so3(R) if project else R


def expand_condition(net: Any, cond: Any, k: int) -> Any:
    """Repeat each object's condition ``k`` times, object-major (row ``b * k + j`` is object b).

    Uses, in order: ``net.expand(cond, k)``, ``cond.expand(k)`` (as :class:`monodiff9d.model.network.Condition`
    offers), else ``repeat_interleave`` of every tensor (of a tensor, dataclass, tuple/list or dict condition).
    """
    if k == 1:
        return cond
    net_expand = getattr(net, "expand", None)
    if callable(net_expand):
        return net_expand(cond, k)
    cond_expand = getattr(cond, "expand", None)
    if callable(cond_expand) and not isinstance(cond, torch.Tensor):
        return cond_expand(k)
    return _repeat_interleave(cond, k)


def _repeat_interleave(cond: Any, k: int) -> Any:
    if isinstance(cond, torch.Tensor):
        return cond.repeat_interleave(k, dim=0)
    if dataclasses.is_dataclass(cond) and not isinstance(cond, type):
        changes = {
            f.name: _repeat_interleave(getattr(cond, f.name), k)
            for f in dataclasses.fields(cond)
            if isinstance(getattr(cond, f.name), torch.Tensor)
        }
        return dataclasses.replace(cond, **changes)
    if isinstance(cond, tuple | list):
        return type(cond)(_repeat_interleave(c, k) for c in cond)
    if isinstance(cond, dict):
        return {key: _repeat_interleave(v, k) for key, v in cond.items()}
    if cond is None:
        return None
    raise TypeError(
        f"cannot repeat a condition of type {type(cond).__name__} per hypothesis; give the network an "
        "expand(cond, k) method"
    )


def denoise(
    net: EpsNet,
    x: torch.Tensor,
    cond: Any,
    scheduler: Any,
    *,
    eta: float = 0.0,
    generator: torch.Generator | None = None,
    record: list[DenoiseStep] | None = None,
) -> torch.Tensor:
    """The DDIM loop: ``for t in scheduler.timesteps: x = scheduler.step(net(x, t, cond), t, x).prev_sample``.

    Args:
        net: ``(x_t (N, 15), t (N,) int64, cond) -> eps (N, 15)``; called once per timestep.
        x: (N, 15) the initial sample x_T (normally N(0, I)).
        cond: the condition for the N rows (already expanded for hypotheses).
        scheduler: a diffusers ``DDIMScheduler`` after ``set_timesteps``.
        eta: DDIM eta; for eta > 0 the step noise is drawn from ``generator``.
        record: if given, one :class:`DenoiseStep` per timestep is appended to it.
    Returns:
        (N, 15) the final sample (the clipped x0 of the last step when ``set_alpha_to_one``).
    """
    if getattr(scheduler, "num_inference_steps", None) is None:
        raise ValueError("denoise: the scheduler has no timesteps; call scheduler.set_timesteps(S) first")
    if x.ndim != 2 or x.shape[1] != POSE_DIM:
        raise ValueError(f"denoise: expected x of shape (N, {POSE_DIM}), got {tuple(x.shape)}")
    N = x.shape[0]
    for t in scheduler.timesteps:
        t_int = int(t)
        t_batch = torch.full((N,), t_int, dtype=torch.int64, device=x.device)
        eps = net(x, t_batch, cond)
        if eps.shape != x.shape:
            raise ValueError(f"denoise: the network returned {tuple(eps.shape)} for input {tuple(x.shape)}")
        out = scheduler.step(eps, t_int, x, eta=eta, generator=generator if eta > 0 else None)
        if record is not None:
            record.append(DenoiseStep(t_int, x, eps, out.pred_original_sample, out.prev_sample))
        x = out.prev_sample
    return x


def _find_centroid(cond: Any, centroid: torch.Tensor | None) -> torch.Tensor:
    if centroid is not None:
        return centroid
    c = getattr(cond, "centroid", None)
    if c is None and isinstance(cond, dict):
        c = cond.get("centroid")
    if not isinstance(c, torch.Tensor):
        raise ValueError("sample_poses: pass centroid= (B, 3), or a condition with a 'centroid' tensor field")
    return c


def sample_poses(
    net: EpsNet,
    cond: Any,
    scheduler: DDIMScheduler | None,
    config: DiffusionConfig,
    generator: torch.Generator | None = None,
    *,
    num_hypotheses: int | None = None,
    centroid: torch.Tensor | None = None,
    categories: torch.Tensor | np.ndarray | None = None,
    handle_visible: torch.Tensor | np.ndarray | None = None,
    symmetric: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    return_steps: bool = False,
) -> PoseSamples:
    """Sample K pose hypotheses per object with DDIM and aggregate them.

    Args:
        net: the epsilon network, ``(x_t (N, 15), t (N,) int64, cond) -> eps (N, 15)``.
        cond: the condition of the B objects (e.g. ``MonoDiff9DNet.encode(rgb, points)``), expanded here.
        scheduler: a diffusers ``DDIMScheduler`` with timesteps set (e.g. one
            :func:`~monodiff9d.diffusion.schedule.make_sampling_scheduler` built from ``config``, reused across
            calls: it is used as it is), or ``None`` to build a fresh one from ``config``.
        config: the diffusion config: DDIM ``eta``, the default K and the post-processing (rotation
            projection, aggregation); also the schedule and timesteps when ``scheduler`` is ``None``.
        generator: the source of the initial noise (and of the DDIM noise when eta > 0); a
            ``torch.Generator`` on the centroid's device. Not needed when ``noise`` is given and eta = 0.
        num_hypotheses: K, in [1, :data:`~monodiff9d.diffusion.config.MAX_HYPOTHESES`]; default
            ``config.num_hypotheses``.
        centroid: (B, 3) point centroid, metres, camera frame, added back to the translations; default
            ``cond.centroid``. Its device and dtype are those of the samples.
        categories: (B,) NOCS class ids 1..6, for the symmetry-aware rotation aggregate (``None``: none).
        handle_visible: (B,) bool, mugs' handle visibility (``None``: visible, i.e. mugs asymmetric).
        symmetric: (B,) bool, overrides ``categories``/``handle_visible`` when given (all ignored when
            ``config.symmetric_aggregation`` is off).
        noise: explicit initial samples x_T, (B, K, 15) or for K = 1 also (B, 15), instead of drawing them.
        return_steps: keep every step's input, eps, x0 and output in ``PoseSamples.steps``.
    Returns:
        :class:`PoseSamples`.
    Raises:
        TypeError: ``config`` is not a :class:`DiffusionConfig`, or one was passed as ``scheduler``.
        ValueError: ``num_hypotheses`` is not an integer in [1, ``MAX_HYPOTHESES``] (or another argument is bad).
    """
    if not isinstance(config, DiffusionConfig):
        raise TypeError(f"sample_poses: config must be a DiffusionConfig, got {type(config).__name__}")
    if isinstance(scheduler, DiffusionConfig):
        raise TypeError("sample_poses: scheduler must be a DDIM scheduler or None; pass the DiffusionConfig as config")
    if scheduler is None:
        scheduler = make_sampling_scheduler(config)
    K = config.num_hypotheses if num_hypotheses is None else check_num_hypotheses(num_hypotheses)

    c = _find_centroid(cond, centroid)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"sample_poses: centroid must be (B, 3), got {tuple(c.shape)}")
    B = c.shape[0]
    if noise is None:
        if generator is None:
            raise ValueError("sample_poses: a torch.Generator is required unless noise is given")
        # Drawn as (B, K, 15) so hypothesis k of object b is row b*K + k, matching the expanded condition.
        x = torch.randn((B, K, POSE_DIM), generator=generator, device=c.device, dtype=c.dtype)
    else:
        x = noise[:, None, :] if noise.ndim == 2 and K == 1 else noise
        if tuple(x.shape) != (B, K, POSE_DIM):
            raise ValueError(f"sample_poses: noise must be ({B}, {K}, {POSE_DIM}), got {tuple(noise.shape)}")
        x = x.to(device=c.device, dtype=c.dtype)
    if config.eta > 0 and generator is None:
        raise ValueError("sample_poses: eta > 0 needs a torch.Generator")

    record: list[DenoiseStep] | None = [] if return_steps else None
    with torch.no_grad():
        cond_k = expand_condition(net, cond, K)
        x0 = denoise(
            net, x.reshape(B * K, POSE_DIM), cond_k, scheduler, eta=config.eta, generator=generator, record=record
        )
    # Back from the diffused units to metres (identity for the official unit scale).
    hyp = x0.reshape(B, K, POSE_DIM) * config.pose_scale(x0.device, x0.dtype)
    return _aggregate(hyp, c, config, scheduler, categories, handle_visible, symmetric, tuple(record or ()))


def _aggregate(
    hyp: torch.Tensor,
    centroid: torch.Tensor,
    config: DiffusionConfig,
    scheduler: Any,
    categories: Any,
    handle_visible: Any,
    symmetric: torch.Tensor | None,
    steps: tuple[DenoiseStep, ...],
) -> PoseSamples:
    B, K = hyp.shape[:2]
    if not config.symmetric_aggregation:
        symmetric = None
    elif symmetric is None:
        symmetric = symmetry_mask(categories, handle_visible, device=hyp.device)
    if symmetric is not None:
        symmetric = symmetric.to(device=hyp.device, dtype=torch.bool).reshape(-1)
        if symmetric.shape[0] != B:
            raise ValueError(f"sample_poses: symmetric/categories must have {B} entries, got {symmetric.shape[0]}")
    sym_out = symmetric if symmetric is not None else torch.zeros(B, dtype=torch.bool, device=hyp.device)

    sizes, trans = hyp[..., SIZE], hyp[..., TRANSLATION]
    R_raw = hyp[..., ROTATION].reshape(B, K, 3, 3)
    if K == 1:
        # Exactly the sampler's output (no SVD round-off from a mean of one, no quantile).
        size, t_rel = sizes[:, 0], trans[:, 0]
        rotation = project_to_so3(R_raw[:, 0]) if config.project_rotation else R_raw[:, 0]
        spread_t, spread_s, spread_r = (torch.zeros(B, dtype=hyp.dtype, device=hyp.device) for _ in range(3))
    else:
        size = reduce_hypotheses(sizes, config.aggregate_size)
        t_rel = reduce_hypotheses(trans, config.aggregate_translation)
        R_proj = project_to_so3(R_raw)
        if config.project_rotation:
            rotation = aggregate_rotations(R_proj, symmetric)
            R_ref = rotation
        else:
            # Parity mode does no SO(3) processing: the plain mean of the raw matrices.
            rotation = R_raw.mean(dim=1)
            R_ref = project_to_so3(rotation)
        spread_t, spread_s = vector_spread(trans), vector_spread(sizes)
        spread_r = rotation_spread_deg(R_proj, R_ref, symmetric)
    return PoseSamples(
        hypotheses=hyp,
        centroid=centroid,
        size=size,
        translation=t_rel + centroid,
        rotation=rotation,
        translation_std=spread_t,
        size_std=spread_s,
        rotation_spread_deg=spread_r,
        symmetric=sym_out,
        timesteps=scheduler.timesteps.clone(),
        steps=steps,
    )
