"""MonoDiff9DNet: the condition encoder plus one denoiser per pose part (size, translation, rotation).

Usage (the sampler and the losses live in :mod:`monodiff9d.diffusion`)::

    net = MonoDiff9DNet(ModelConfig.preset("paper"))
    cond = net.encode(rgb, points)             # once per object
    cond_k = cond.expand(K)                    # K hypotheses per object, one batch
    eps = net(x_t, t, cond_k)                  # (B*K, 15): predicted noise, model/pose.py layout
    translation = x0[:, 3:6] + cond_k.centroid # the pose's translation is relative to the centroid

The network is pure: no randomness, no scheduler, no state between calls. In eval mode the output
depends only on the inputs and the weights.
"""

from __future__ import annotations

import torch
from torch import nn

from monodiff9d.model.config import ModelConfig
from monodiff9d.model.denoiser import PartDenoiser
from monodiff9d.model.encoder import Condition, ConditionEncoder, expand
from monodiff9d.model.layers import TimestepEmbedding
from monodiff9d.model.pose import PARTS, POSE_DIM

__all__ = ["Condition", "MonoDiff9DNet", "expand"]


class MonoDiff9DNet(nn.Module):
    """The MonoDiff9D network built from a :class:`ModelConfig` (see that class for the switches)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.encoder = ConditionEncoder(config)
        self.time_embed = TimestepEmbedding(config.time_dim, config.time_max_period) if config.uses_time else None
        self.denoisers = nn.ModuleDict({name: PartDenoiser(config, sl.stop - sl.start) for name, sl in PARTS.items()})

    def encode(self, rgb: torch.Tensor, points: torch.Tensor) -> Condition:
        """``rgb (B, 3, S, S)`` ImageNet-normalised crop, ``points (B, N, 3)`` metres (camera) -> Condition."""
        return self.encoder(rgb, points)

    def condition_vector(self, t: torch.Tensor | None, cond: Condition) -> torch.Tensor:
        """c_d = [c_timestep, c_rgb, c_point] ``(B, condition_dim)``; ``t`` is ignored without T_s."""
        parts = [cond.rgb, cond.points]
        if self.time_embed is not None:
            if t is None:
                raise ValueError("MonoDiff9DNet: this model is conditioned on the timestep; pass t")
            t = torch.as_tensor(t, device=cond.rgb.device)
            n = cond.rgb.shape[0]  # not len(cond): an int() would fix the batch size into an exported graph
            if t.ndim == 0:
                t = t.expand(n)
            if t.shape != (n,):
                raise ValueError(f"MonoDiff9DNet: t must be ({n},) or a scalar, got {tuple(t.shape)}")
            # The sinusoid's arguments reach ~1000 rad: computed in float32 (or float64) even for a reduced-precision
            # condition (bfloat16 autocast or weights), where rounding t * w_k would scramble cos and sin.
            dtype = torch.float64 if cond.rgb.dtype == torch.float64 else torch.float32
            parts.insert(0, self.time_embed(t.to(dtype)).to(cond.rgb.dtype))
        return torch.cat(parts, dim=-1)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor | None, cond: Condition) -> torch.Tensor:
        """Predicted noise ``eps (B, 15)`` for the noisy pose ``x_t (B, 15)`` at steps ``t (B,)``.

        ``x_t`` follows :mod:`monodiff9d.model.pose` (size, translation relative to ``cond.centroid``,
        rotation row-major); ``t`` holds diffusion step indices (int or float; 0..999 in the paper).
        """
        if not self.config.diffusion:
            raise ValueError("MonoDiff9DNet.forward: this is the regression twin (diffusion=False); use regress()")
        n = cond.rgb.shape[0]
        if x_t.ndim != 2 or x_t.shape != (n, POSE_DIM):
            raise ValueError(f"MonoDiff9DNet: x_t must be ({n}, {POSE_DIM}), got {tuple(x_t.shape)}")
        c = self.condition_vector(t, cond)
        return torch.cat([self.denoisers[name](x_t[:, sl], c) for name, sl in PARTS.items()], dim=-1)

    def regress(self, cond: Condition) -> torch.Tensor:
        """The "w/o diffusion" twin (Table 3): the pose ``x0 (B, 15)`` in one pass, same layout as ``x_t``.

        The translation is relative to ``cond.centroid``; the rotation block is not projected onto SO(3).
        """
        if self.config.diffusion:
            raise ValueError("MonoDiff9DNet.regress: only the regression twin (diffusion=False) regresses")
        c = self.condition_vector(None, cond)
        return torch.cat([self.denoisers[name](None, c) for name in PARTS], dim=-1)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
