"""The diffused pose vector: one flat layout shared by the network, the schedulers and the losses.

``x = [size (3), translation (3), rotation (9)]`` with ``POSE_DIM = 15``:

* size: metric box extents, metres (the official code's ``gt_s``);
* translation: object centre minus the centroid of the object's points, metres, camera frame
  (the official code diffuses ``gt_t - mean(points)`` and adds the centroid back after sampling);
* rotation: the 3x3 object-to-camera matrix flattened row-major (``R.reshape(9)``), as the official
  code's ``pose_R_mlp`` sees it; projected onto SO(3) only after sampling.

The official network runs one denoiser per part; the schedulers act elementwise, so diffusing the
concatenation is exactly diffusing the three parts with the same timestep.
"""

from __future__ import annotations

import torch

SIZE = slice(0, 3)
TRANSLATION = slice(3, 6)
ROTATION = slice(6, 15)
POSE_DIM = 15
PARTS: dict[str, slice] = {"size": SIZE, "translation": TRANSLATION, "rotation": ROTATION}


def pack_pose(size: torch.Tensor, translation: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``size (B, 3)``, ``translation (B, 3)``, ``rotation (B, 3, 3)`` -> ``x (B, 15)``."""
    B = size.shape[0]
    return torch.cat([size, translation, rotation.reshape(B, 9)], dim=-1)


def unpack_pose(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``x (..., 15)`` -> ``size (..., 3)``, ``translation (..., 3)``, ``rotation (..., 3, 3)``."""
    if x.shape[-1] != POSE_DIM:
        raise ValueError(f"pose vector: expected last dimension {POSE_DIM}, got shape {tuple(x.shape)}")
    return x[..., SIZE], x[..., TRANSLATION], x[..., ROTATION].reshape(*x.shape[:-1], 3, 3)


def pose_scale(
    size_scale: float = 1.0,
    translation_scale: float = 1.0,
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """(15,) the unit of each component of ``x``: ``size_scale`` metres for the size, ``translation_scale``
    metres for the translation, 1 for the rotation entries (``x_metric = x_diffused * scale``)."""
    out = torch.ones(POSE_DIM, device=device, dtype=dtype)
    out[SIZE] = size_scale
    out[TRANSLATION] = translation_scale
    return out
