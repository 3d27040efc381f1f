"""Rotation representations and distances (numpy or torch, batched over leading dimensions).

Conventions: rotation matrices act on column vectors and map object to camera coordinates,
``p_cam = R @ p_obj``. All functions keep the input's array type, dtype and device.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from monodiff9d.geometry import _backend as B
from monodiff9d.geometry._backend import Array


def _check_last(x: Array, shape: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[-len(shape) :]) != shape:
        raise ValueError(f"{name}: expected shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def rotation_6d_to_matrix(d6: Array) -> Array:
    """Rotation from the continuous 6D representation of Zhou et al., "On the Continuity of Rotation
    Representations in Neural Networks", CVPR 2019 (Gram-Schmidt, their Section B).

    Convention: pytorch3d's (``pytorch3d.transforms.rotation_6d_to_matrix``): the two 3-vectors are
    the first two *rows* of the matrix, and the result stacks ``b1, b2, b3 = b1 x b2`` as rows.
    (Zhou et al. write them as columns; for ``R`` that is the 6D vector of ``R^T``.)

    Args:
        d6: (..., 6), two 3-vectors ``a1, a2`` (any non-parallel pair).
    Returns:
        (..., 3, 3) proper rotation matrices whose rows are ``b1 = a1 / |a1|``, ``b2`` = ``a2`` made
        orthogonal to ``b1`` and normalised, ``b3 = b1 x b2``.
    """
    _check_last(d6, (6,), "d6")
    d6 = B.as_float(d6)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / B.norm(a1, keepdims=True)
    b2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    b2 = b2 / B.norm(b2, keepdims=True)
    b3 = B.cross(b1, b2)
    return B.stack([b1, b2, b3], axis=-2)


def matrix_to_rotation_6d(R: Array) -> Array:
    """Inverse of :func:`rotation_6d_to_matrix` (pytorch3d's convention): (..., 3, 3) -> (..., 6), the
    first two *rows* ``R[..., 0, :], R[..., 1, :]`` concatenated."""
    _check_last(R, (3, 3), "R")
    return B.stack([R[..., 0, :], R[..., 1, :]], axis=-2).reshape(*R.shape[:-2], 6)  # a copy, never a view


def project_to_so3(M: Array) -> Array:
    """Nearest proper rotation (Frobenius norm) to any 3x3 matrix, by SVD with a det correction.

    Args:
        M: (..., 3, 3) arbitrary matrices (e.g. a network's raw 3x3 output or a mean of rotations).
    Returns:
        (..., 3, 3) matrices in SO(3): ``U diag(1, 1, det(U V^T)) V^T``.
    """
    _check_last(M, (3, 3), "M")
    M = B.as_float(M)
    U, _, Vh = B.svd(M)
    d = B.det(U @ Vh)
    # Flip the last singular direction where the unconstrained solution is a reflection.
    ones = d * 0 + 1
    D = B.stack([ones, ones, ones * ((d > 0) * 2 - 1)], axis=-1)
    return (U * D[..., None, :]) @ Vh


AngleFormula = Literal["acos", "chord"]


def _check_formula(formula: str) -> None:
    if formula not in ("acos", "chord"):
        raise ValueError(f"formula: expected 'acos' or 'chord', got {formula!r}")


def geodesic_angle(R1: Array, R2: Array, *, formula: AngleFormula = "acos") -> Array:
    """Geodesic distance on SO(3) in radians, in [0, pi]: the angle of the rotation ``R1 R2^T``.

    Two formulas, equal for exact rotations:

    ``'acos'`` (default)
        ``acos(clip((tr(R1 R2^T) - 1) / 2, -1, 1))``: the NOCS evaluator's formula (its results are
        reproduced with it to the last bit). The clamp keeps round-off on near-identical rotations from
        giving NaN. Its resolution near 0 is poor (about 0.02° for identical float32 rotations).
    ``'chord'``
        ``2 asin(min(||R1 - R2||_F / (2 sqrt 2), 1))`` (for rotations ``||R1 - R2||_F = 2 sqrt 2 sin(theta/2)``):
        accurate near 0, so identical rotations give exactly 0 (used for the spread of hypotheses).

    Args:
        R1, R2: (..., 3, 3) rotation matrices (broadcastable).
        formula: ``'acos'`` or ``'chord'``.
    Returns:
        (...) angles in radians.
    """
    _check_last(R1, (3, 3), "R1")
    _check_last(R2, (3, 3), "R2")
    _check_formula(formula)
    if formula == "chord":
        return 2.0 * B.asin(B.clip(B.matrix_norm(R1 - R2) / (2.0 * math.sqrt(2.0)), -1.0, 1.0))
    R = R1 @ B.swap_last(R2)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    return B.acos(B.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def axis_angle_between(v1: Array, v2: Array, *, formula: AngleFormula = "acos") -> Array:
    """Angle in radians between vectors ``(..., 3)`` (any lengths), in [0, pi].

    ``'acos'``: ``acos(clip(v1 . v2 / (|v1| |v2|), -1, 1))`` (the NOCS evaluator's formula; NaN for a zero
    vector); ``'chord'``: ``2 asin(min(|u1 - u2| / 2, 1))`` of the normalised vectors (accurate near 0).
    """
    _check_formula(formula)
    if formula == "chord":
        u1 = v1 / B.norm(v1, keepdims=True)
        u2 = v2 / B.norm(v2, keepdims=True)
        return 2.0 * B.asin(B.clip(B.norm(u1 - u2) / 2.0, -1.0, 1.0))
    c = B.dot(v1, v2) / (B.norm(v1) * B.norm(v2))
    return B.acos(B.clip(c, -1.0, 1.0))


def y_axis_angle(R1: Array, R2: Array, *, formula: AngleFormula = "acos") -> Array:
    """Rotation error of a y-symmetric object: the angle (radians) between the two rotated y axes.

    This is the NOCS protocol's error for bottle, bowl, can, and mugs whose handle is hidden.
    ``R1, R2``: (..., 3, 3) (broadcastable); ``formula`` as in :func:`axis_angle_between`.
    """
    return axis_angle_between(R1[..., :, 1], R2[..., :, 1], formula=formula)


def rotation_about_y(theta: Array | float) -> np.ndarray:
    """Rotation matrices about the object y axis: (...) radians -> (..., 3, 3) (numpy, float64).

    ``[[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``, the matrix the NOCS evaluator uses for its
    symmetric IoU search.
    """
    theta = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(theta), np.ones_like(theta)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rotation_about_axis(axis: Array, angle: Array | float) -> np.ndarray:
    """Rodrigues' formula (numpy): unit-normalised ``axis (..., 3)``, ``angle (...)`` radians -> (..., 3, 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=np.float64)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rotations uniform on SO(3) (numpy, float64, (n, 3, 3)) from a seeded generator.

    Uses the QR decomposition of a Gaussian matrix with the sign fix of Mezzadri (2007).
    """
    A = rng.standard_normal((n, 3, 3))
    Q, Rr = np.linalg.qr(A)
    Q = Q * np.sign(np.diagonal(Rr, axis1=-2, axis2=-1))[..., None, :]
    neg = np.linalg.det(Q) < 0
    Q[neg, :, 0] *= -1
    return Q


DEG = 180.0 / math.pi
