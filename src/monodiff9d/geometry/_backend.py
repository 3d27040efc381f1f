"""A tiny numpy/torch dispatch so the pure geometry functions accept either array type.

We keep this hand-written (rather than depending on array-api-compat) because only a dozen
operations are needed and their torch/numpy spellings differ in small, known ways.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

Array = Any  # np.ndarray | torch.Tensor


def is_torch(x: Array) -> bool:
    """Whether ``x`` is a torch tensor. Torch is never imported here: a tensor can only exist once
    something else imported torch, so numpy-only users (the evaluator) do not pay its import."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _torch() -> Any:
    """The torch module, for the branches taken when :func:`is_torch` was true (so it is imported)."""
    return sys.modules["torch"]


def clip(x: Array, lo: float, hi: float) -> Array:
    return _torch().clamp(x, lo, hi) if is_torch(x) else np.clip(x, lo, hi)


def acos(x: Array) -> Array:
    return _torch().acos(x) if is_torch(x) else np.arccos(x)


def asin(x: Array) -> Array:
    return _torch().asin(x) if is_torch(x) else np.arcsin(x)


def dot(a: Array, b: Array) -> Array:
    """Inner product over the last axis (numpy: ``einsum``, the NOCS evaluator's own spelling)."""
    return (a * b).sum(-1) if is_torch(a) else np.einsum("...i,...i->...", a, b)


def norm(x: Array, axis: int = -1, keepdims: bool = False) -> Array:
    if is_torch(x):
        return _torch().linalg.vector_norm(x, dim=axis, keepdim=keepdims)
    return np.linalg.norm(x, axis=axis, keepdims=keepdims)


def matrix_norm(x: Array) -> Array:
    """Frobenius norm over the last two axes."""
    return _torch().linalg.matrix_norm(x) if is_torch(x) else np.linalg.norm(x, axis=(-2, -1))


def cross(a: Array, b: Array) -> Array:
    return _torch().linalg.cross(a, b, dim=-1) if is_torch(a) else np.cross(a, b, axis=-1)


def stack(xs: list[Array], axis: int) -> Array:
    return _torch().stack(xs, dim=axis) if is_torch(xs[0]) else np.stack(xs, axis=axis)


def det(x: Array) -> Array:
    return _torch().linalg.det(x) if is_torch(x) else np.linalg.det(x)


def svd(x: Array) -> tuple[Array, Array, Array]:
    if is_torch(x):
        return _torch().linalg.svd(x)
    return np.linalg.svd(x)


def swap_last(x: Array) -> Array:
    return x.transpose(-1, -2) if is_torch(x) else np.swapaxes(x, -1, -2)


def cbrt(x: Array) -> Array:
    if is_torch(x):
        return _torch().sign(x) * _torch().abs(x).pow(1.0 / 3.0)
    return np.cbrt(x)


def zeros_like_shape(x: Array, shape: tuple[int, ...]) -> Array:
    if is_torch(x):
        return _torch().zeros(shape, dtype=x.dtype, device=x.device)
    return np.zeros(shape, dtype=x.dtype)


def as_float(x: Array) -> Array:
    """Floating array (float64 for numpy input that is not floating already)."""
    if is_torch(x):
        return x if x.is_floating_point() else x.double()
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)
