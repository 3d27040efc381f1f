"""Combining K pose hypotheses per object into one pose and a spread (pure torch functions).

Shapes: hypotheses are stacked on the dimension just before the per-hypothesis data, ``(..., K, D)`` for
vectors and ``(..., K, 3, 3)`` for rotations; rotations map object to camera coordinates (column vectors).

Rotation aggregation:

* asymmetric objects: the chordal L2 mean, ``argmin_{R in SO(3)} sum_k ||R - R_k||_F^2``, which is the SVD
  projection of the arithmetic mean of the matrices onto SO(3) (Hartley et al., "Rotation averaging", 2013).
* y-symmetric objects (bottle, bowl, can; mugs with a hidden handle): a hypothesis is only determined up to
  a turn about its own y axis, ``R_k Ry(phi_k)``, and every turn has the same y column ``R_k e_y``. So only
  the y axes are averaged: ``y = normalise(mean_k R_k e_y)``, and the other two columns are a fixed function
  of ``y`` (:func:`frame_from_y_axis`). The result depends on the y columns alone, hence it is exactly
  invariant to any per-hypothesis turn about y. (Aligning every hypothesis about y to a reference hypothesis
  before averaging would make the result depend on the reference's own turn.)

Spread, reported as the per-object uncertainty: the RMS distance of the K vectors to their mean (metres for
translation and size) and the mean angle of the K rotations to the aggregate (degrees; the geodesic angle,
or the angle between the y axes for y-symmetric objects, the NOCS protocol's errors). One hypothesis gives 0.
"""

from __future__ import annotations

import numpy as np
import torch

from monodiff9d.data.categories import SYNSET_NAMES
from monodiff9d.diffusion.config import REDUCTIONS
from monodiff9d.geometry.rotations import DEG, geodesic_angle, project_to_so3, y_axis_angle
from monodiff9d.geometry.symmetry import y_symmetric_mask

# Above this |cos| between y and the camera x axis, the camera z axis seeds the completion instead (about 25°).
_SEED_SWITCH = 0.9


def _check_rotations(R: torch.Tensor, name: str) -> None:
    if R.ndim < 3 or tuple(R.shape[-2:]) != (3, 3):
        raise ValueError(f"{name}: expected (..., K, 3, 3), got {tuple(R.shape)}")


def reduce_hypotheses(v: torch.Tensor, method: str = "mean") -> torch.Tensor:
    """Combine K vectors per object: ``(..., K, D) -> (..., D)``.

    ``'median'`` is the per-component median; for even K it is the midpoint of the two middle values
    (``quantile(0.5)``), not torch.median's lower one, so it does not depend on the hypotheses' order.
    """
    if v.ndim < 2:
        raise ValueError(f"reduce_hypotheses: expected (..., K, D), got {tuple(v.shape)}")
    if method not in REDUCTIONS:
        raise ValueError(f"reduce_hypotheses: method must be one of {list(REDUCTIONS)}, got {method!r}")
    if method == "mean":
        return v.mean(dim=-2)
    return torch.quantile(v, 0.5, dim=-2)


def vector_spread(v: torch.Tensor) -> torch.Tensor:
    """RMS distance of the K vectors to their mean, ``(..., K, D) -> (...)``, in the vectors' units.

    ``sqrt(mean_k ||v_k - mean(v)||^2)``: the population standard deviation of a point cloud (0 for K=1).
    """
    if v.ndim < 2:
        raise ValueError(f"vector_spread: expected (..., K, D), got {tuple(v.shape)}")
    d = v - v.mean(dim=-2, keepdim=True)
    return d.square().sum(dim=-1).mean(dim=-1).sqrt()


def chordal_mean(R: torch.Tensor) -> torch.Tensor:
    """Chordal L2 mean of K rotations: ``(..., K, 3, 3) -> (..., 3, 3)``, ``project_to_so3(mean_k R_k)``."""
    _check_rotations(R, "chordal_mean")
    return project_to_so3(R.mean(dim=-3))


def frame_from_y_axis(y: torch.Tensor) -> torch.Tensor:
    """A rotation whose y column is the unit vector ``y``, the others chosen from ``y`` alone.

    x is the camera x axis (the camera z axis when ``y`` is within about 25° of the camera x axis) made
    orthogonal to ``y`` and normalised; ``z = x × y``. No continuous choice exists on the whole sphere (the
    hairy-ball theorem); this one is smooth wherever the seed does not switch, in particular around the
    common ``y ≈ ±camera y`` of upright objects.

    Args:
        y: (..., 3), unit length.
    Returns:
        (..., 3, 3) proper rotations ``[x, y, z]`` (columns).
    """
    if y.shape[-1] != 3:
        raise ValueError(f"frame_from_y_axis: expected (..., 3), got {tuple(y.shape)}")
    ex = torch.zeros_like(y)
    ex[..., 0] = 1.0
    ez = torch.zeros_like(y)
    ez[..., 2] = 1.0
    seed = torch.where((y[..., :1].abs() > _SEED_SWITCH), ez, ex)
    x = seed - (seed * y).sum(-1, keepdim=True) * y
    x = x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    z = torch.linalg.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def mean_y_axis(R: torch.Tensor) -> torch.Tensor:
    """Normalised mean of the K rotated y axes, ``(..., K, 3, 3) -> (..., 3)``.

    Where the y axes cancel (mean shorter than 1e-6) the first hypothesis' y axis is used.
    """
    _check_rotations(R, "mean_y_axis")
    ys = R[..., :, :, 1]  # (..., K, 3): the y column of each hypothesis
    m = ys.mean(dim=-2)
    n = torch.linalg.vector_norm(m, dim=-1, keepdim=True)
    first = ys[..., 0, :] / torch.linalg.vector_norm(ys[..., 0, :], dim=-1, keepdim=True)
    return torch.where(n > 1e-6, m / n.clamp_min(1e-12), first)


def symmetric_chordal_mean(R: torch.Tensor) -> torch.Tensor:
    """Aggregate of K hypotheses of a y-symmetric object: ``(..., K, 3, 3) -> (..., 3, 3)``.

    The y column is the normalised mean y axis; x and z come from :func:`frame_from_y_axis`. Invariant to
    ``R_k -> R_k Ry(phi_k)`` for any per-hypothesis turns ``phi_k``.
    """
    return frame_from_y_axis(mean_y_axis(R))


def aggregate_rotations(R: torch.Tensor, symmetric: torch.Tensor | None = None) -> torch.Tensor:
    """Per-object rotation aggregate, ``(B, K, 3, 3) -> (B, 3, 3)``.

    Args:
        R: (B, K, 3, 3) rotation hypotheses (proper rotations, or near them).
        symmetric: (B,) bool, True for y-symmetric objects (:func:`symmetric_chordal_mean`), else the chordal
            mean; ``None`` = no object is symmetric.
    """
    _check_rotations(R, "aggregate_rotations")
    out = chordal_mean(R)
    if symmetric is None or not bool(symmetric.any()):
        return out
    sym = symmetric_chordal_mean(R)
    return torch.where(symmetric.to(device=R.device, dtype=torch.bool)[:, None, None], sym, out)


def rotation_spread_deg(R: torch.Tensor, R_ref: torch.Tensor, symmetric: torch.Tensor | None = None) -> torch.Tensor:
    """Mean angle (degrees) of K hypotheses to a reference rotation, ``(B, K, 3, 3), (B, 3, 3) -> (B,)``.

    The geodesic angle, or for ``symmetric`` objects the angle between the y axes (the NOCS errors), both in
    their ``formula='chord'`` forms, accurate near 0 (identical hypotheses give exactly 0; see
    :func:`monodiff9d.geometry.rotations.geodesic_angle`).
    """
    _check_rotations(R, "rotation_spread_deg")
    ref = R_ref[:, None]
    ang = geodesic_angle(R, ref, formula="chord")
    if symmetric is not None and bool(symmetric.any()):
        sym = symmetric.to(device=R.device, dtype=torch.bool)[:, None]
        ang = torch.where(sym, y_axis_angle(R, ref, formula="chord"), ang)
    return ang.mean(dim=-1) * DEG


def symmetry_mask(
    categories: torch.Tensor | np.ndarray | None,
    handle_visible: torch.Tensor | np.ndarray | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor | None:
    """Which objects are y-symmetric, from NOCS class ids (1..6) and the mugs' handle visibility.

    Args:
        categories: (B,) int class ids (:data:`monodiff9d.data.categories.SYNSET_NAMES` order); ``None``
            returns ``None`` (no symmetry handling).
        handle_visible: (B,) bool; ``None`` means visible everywhere (so mugs count as asymmetric, the safe
            choice at test time when the flag is unknown).
        device: the result's device (default: the categories' device, or the CPU).
    Returns:
        (B,) bool tensor, or ``None``.
    """
    if categories is None:
        return None
    if device is None and isinstance(categories, torch.Tensor):
        device = categories.device
    cats = categories.detach().cpu().numpy() if isinstance(categories, torch.Tensor) else np.asarray(categories)
    if handle_visible is None:
        hv = np.ones(cats.shape, dtype=bool)
    elif isinstance(handle_visible, torch.Tensor):
        hv = handle_visible.detach().cpu().numpy()
    else:
        hv = np.asarray(handle_visible)
    mask = y_symmetric_mask(cats.reshape(-1), hv.reshape(-1), SYNSET_NAMES)
    return torch.as_tensor(mask, dtype=torch.bool, device=device)
