"""The condition encoder: the paper's c_rgb and c_point, RGB and point-cloud globals fused by attention.

``ConditionEncoder(rgb (B,3,S,S), points (B,N,3)) -> Condition`` with the fused globals
``c_rgb, c_point (B, global_dim)`` and the points' centroid ``(B, 3)``. It runs once per object;
sampling then reuses the :class:`Condition` for every denoising step and every hypothesis.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from monodiff9d.model import fastpath
from monodiff9d.model.backbones import build_rgb_backbone
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.layers import CrossAttentionBlock, TransformerBlock


@dataclass(frozen=True, eq=False)  # tensors: no elementwise __eq__
class Condition:
    """What the denoiser needs from the observation, computed once per object.

    ``rgb``, ``points``: fused global features ``(B, global_dim)`` (c_rgb and c_point of c_d);
    ``centroid``: mean of the object's points ``(B, 3)``, metres, camera frame. The pose vector's
    translation is relative to it (see :mod:`monodiff9d.model.pose`): add it back after sampling.
    """

    rgb: torch.Tensor
    points: torch.Tensor
    centroid: torch.Tensor

    def __post_init__(self) -> None:
        B = self.rgb.shape[0]
        if self.rgb.ndim != 2 or self.points.ndim != 2 or self.points.shape[0] != B:
            raise ValueError(
                f"Condition: rgb and points must be (B, D); got {tuple(self.rgb.shape)}, {tuple(self.points.shape)}"
            )
        if self.centroid.shape != (B, 3):
            raise ValueError(f"Condition.centroid: expected ({B}, 3), got {tuple(self.centroid.shape)}")

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def expand(self, k: int) -> Condition:
        """Repeat each object ``k`` times (``repeat_interleave``): rows ``b*k .. b*k+k-1`` are object ``b``.

        Lets a sampler draw ``k`` pose hypotheses per object in one batched pass.
        """
        if k < 1:
            raise ValueError(f"Condition.expand: k must be >= 1, got {k}")
        if k == 1:
            return self

        def rows(x: torch.Tensor) -> torch.Tensor:
            # repeat_interleave(k, dim=0) as a broadcast and a reshape: the same rows, and it exports to ONNX with
            # a dynamic k (the exporter turns repeat_interleave by a symbolic count into a wrong graph)
            return x.unsqueeze(1).expand(x.shape[0], k, *x.shape[1:]).reshape(x.shape[0] * k, *x.shape[1:])

        return Condition(rgb=rows(self.rgb), points=rows(self.points), centroid=rows(self.centroid))

    def to(self, device: torch.device | str) -> Condition:
        return Condition(self.rgb.to(device), self.points.to(device), self.centroid.to(device))


def expand(cond: Condition, k: int) -> Condition:
    """Function form of :meth:`Condition.expand`."""
    return cond.expand(k)


def _max_pool_points(x: torch.Tensor) -> torch.Tensor:
    """``(B, N, C) -> (B, C)``, the max over the points, as the official ``torch.max(x, 2)[0]``.

    ``max`` (not ``amax``): the same forward, and its backward sends each channel's gradient to one
    arg-max point by an index scatter, where ``amax`` splits it over ties with a full-size compare,
    multiply and sum; on a CPU that was a fifth of a compact training step.
    """
    return x.max(dim=1).values


class TNet(nn.Module):
    """PointNet's spatial transformer: ``x (B, N, k)`` -> ``(B, k, k)``, identity plus a learned offset.

    Shared per-point MLP with ReLU, max-pool over points, fully connected layers with ReLU, and a
    final ``k*k`` layer whose output is added to the identity (no BatchNorm, as the official code).
    """

    def __init__(self, k: int, conv_widths: tuple[int, ...], fc_widths: tuple[int, ...]):
        super().__init__()
        self.k = k
        dims = (k, *conv_widths)
        self.convs = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        dims = (conv_widths[-1], *fc_widths, k * k)
        self.fcs = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if fastpath.active():
            for conv in self.convs[:-1]:
                x = fastpath.linear_relu(x, conv)
            x = F.relu_(_linear_max_pool(x, self.convs[-1]))
        else:
            for conv in self.convs:
                x = F.relu(conv(x))
            x = _max_pool_points(x)
        for fc in self.fcs[:-1]:
            x = F.relu(fc(x))
        x = self.fcs[-1](x)
        eye = torch.eye(self.k, dtype=x.dtype, device=x.device).reshape(1, self.k * self.k)
        return (x + eye).view(-1, self.k, self.k)


class PointNet(nn.Module):
    """PointNet global feature (no BatchNorm): ``points (B, N, 3)`` -> ``(B, out_dim)``.

    Input transform (3x3 T-Net, applied as ``points @ T``), ``stem`` (3 -> widths[0]) with ReLU, an
    optional feature transform (``k x k`` T-Net on that feature), the remaining shared layers (ReLU
    on all but the last), then max-pool over points. Per-point layers are Linear on the last axis,
    the same maps as the official 1x1 Conv1d (whose ``(out, in, 1)`` weights we squeeze when loading).
    """

    def __init__(
        self,
        widths: tuple[int, ...],
        out_dim: int,
        tnet_conv_widths: tuple[int, ...],
        tnet_fc_widths: tuple[int, ...],
        feature_transform: bool = True,
    ):
        super().__init__()
        self.input_tnet = TNet(3, tnet_conv_widths, tnet_fc_widths)
        self.stem = nn.Linear(3, widths[0])
        self.feature_tnet = TNet(widths[0], tnet_conv_widths, tnet_fc_widths) if feature_transform else None
        dims = (*widths, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        #: the widest per-point feature (T-Nets included)
        self.widest = max(*dims, *tnet_conv_widths)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if fastpath.active():
            # Objects are independent: a few at a time, so that the (n, N, 1024) activations stay in the caches.
            rows = fastpath.chunk_rows(points.shape[1] * self.widest, fastpath.POINTS_CHUNK_ELEMENTS)
            if rows >= points.shape[0]:
                return self._forward_fast(points)
            return torch.cat([self._forward_fast(p) for p in points.split(rows)])
        x = points @ self.input_tnet(points)
        x = F.relu(self.stem(x))
        if self.feature_tnet is not None:
            x = x @ self.feature_tnet(x)
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = F.relu(x)
        return _max_pool_points(x)

    def _forward_fast(self, points: torch.Tensor) -> torch.Tensor:
        """The same function without autograd (:mod:`~monodiff9d.model.fastpath`): each transform folded
        into the next layer's weight per object, the last layer's bias added after the pooling."""
        x = F.relu_(_transformed_linear(points, self.input_tnet(points), self.stem))
        layers = list(self.layers)
        if self.feature_tnet is not None:
            x = _transformed_linear(x, self.feature_tnet(x), layers.pop(0))
            if not layers:
                return x.amax(dim=1)
            x = F.relu_(x)
        for layer in layers[:-1]:
            x = fastpath.linear_relu(x, layer)
        return _linear_max_pool(x, layers[-1])


def _transformed_linear(x: torch.Tensor, transform: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """``layer(x @ transform)`` for ``x (B, N, k)``, ``transform (B, k, k)``, as ``x @ (transform @ W^T) + b``."""
    weight = transform @ layer.weight.t()  # (B, k, out): k x k x out per object instead of N x k x k
    if layer.bias is None:
        return torch.bmm(x, weight)
    return torch.baddbmm(layer.bias, x, weight)


def _linear_max_pool(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """``_max_pool_points(layer(x))`` with the bias added to the pooled ``(B, C)`` (``fl(z + b)`` is
    monotone in ``z``: the same maximum), and ``amax``, which skips the arg-max."""
    y = F.linear(x, layer.weight).amax(dim=1)
    return y if layer.bias is None else y.add_(layer.bias)


class ConditionEncoder(nn.Module):
    """c_rgb and c_point: backbone globals, then (G_f) self-attention on each and cross-attention each way.

    ``rgb (B, 3, S, S)`` ImageNet-normalised masked crop; ``points (B, N, 3)`` metres, camera frame
    (centred here by their mean, as the official code does before PointNet).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.rgb_backbone = build_rgb_backbone(config)
        #: The RGB backbone's weights and input in ``channels_last`` (:meth:`use_channels_last`).
        self.rgb_channels_last = False
        self.rgb_proj = (
            nn.Linear(config.backbone_width, config.global_dim) if config.backbone_width != config.global_dim else None
        )
        self.pointnet = PointNet(
            config.pointnet_widths,
            config.global_dim,
            config.tnet_conv_widths,
            config.tnet_fc_widths,
            feature_transform=config.feature_transform,
        )
        if config.fusion:
            dim, heads, hidden, eps = (
                config.global_dim,
                config.fusion_heads,
                config.fusion_mlp_hidden,
                config.layer_norm_eps,
            )
            self.rgb_self = TransformerBlock(dim, heads, hidden, eps)
            self.points_self = TransformerBlock(dim, heads, hidden, eps)
            self.rgb_cross = CrossAttentionBlock(dim, heads, hidden, eps)
            self.points_cross = CrossAttentionBlock(dim, heads, hidden, eps)

    def use_channels_last(self, enabled: bool = True) -> ConditionEncoder:
        """Keep the RGB backbone's weights in ``channels_last`` and convert its input to it (``enabled=False``: back
        to the default layout). The same function up to float rounding; oneDNN's CPU kernels for that layout are
        faster, its depthwise-convolution backward most (``benchmarks/pose_step.py``). A layout, not a weight: the
        ``state_dict`` holds the same values and loads into either."""
        fmt = torch.channels_last if enabled else torch.contiguous_format
        self.rgb_backbone.to(memory_format=fmt)
        self.rgb_channels_last = enabled
        return self

    def forward(self, rgb: torch.Tensor, points: torch.Tensor) -> Condition:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"encode: rgb must be (B, 3, S, S), got {tuple(rgb.shape)}")
        if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] != rgb.shape[0]:
            raise ValueError(f"encode: points must be ({rgb.shape[0]}, N, 3), got {tuple(points.shape)}")
        if self.rgb_channels_last:
            rgb = rgb.contiguous(memory_format=torch.channels_last)
        f_rgb = self.rgb_backbone(rgb)
        if self.rgb_proj is not None:
            f_rgb = self.rgb_proj(f_rgb)
        centroid = points.mean(dim=1)
        f_pts = self.pointnet(points - centroid.unsqueeze(1))
        if self.config.fusion:
            s_rgb, s_pts = self.rgb_self(f_rgb), self.points_self(f_pts)
            # Each modality's stream attends with the other's queries (official pts_to_rgb1 / rgb_to_pts1).
            f_rgb, f_pts = self.rgb_cross(s_pts, s_rgb), self.points_cross(s_rgb, s_pts)
        return Condition(rgb=f_rgb, points=f_pts, centroid=centroid)
