"""The inference fast path: exact rewrites of the network's forward, taken automatically without autograd.

When autograd is off (``torch.no_grad()`` or ``torch.inference_mode()``, as every sampler and
:meth:`monodiff9d.pipeline.MonoDiff9DPipeline.predict_objects` run), the modules compute the same
functions by cheaper means; with autograd on (training) they run the plain code, which is what the
gradients are taken of. Every rewrite is an identity in exact arithmetic, so the two paths differ
only by float rounding (about 1e-7 relative; ``tests/model/test_fast_path.py`` compares them, and the
official-parity tests run through the fast path):

* PointNet / T-Net (:mod:`~monodiff9d.model.encoder`): ``max_n relu(W x_n + b) = relu(max_n (W x_n) + b)``
  (ReLU and ``+ b`` are monotone), so the widest layer's bias and ReLU act on the pooled ``(B, C)``
  vector, not on ``(B, N, C)``; the pooling is ``amax`` (``max`` also finds the arg-max, 10x slower
  on the CPU); the input and feature transforms fold into the next layer's weight,
  ``(x T) W^T = x (T W^T)`` per object; the other per-point layers are one oneDNN call each with the
  bias and ReLU fused (:func:`linear_relu`); and the objects go a few at a time
  (:data:`POINTS_CHUNK_ELEMENTS`), so that the ``(n, N, C)`` activations stay in the caches.
* Backbones (:mod:`~monodiff9d.model.backbones`, eval mode): BatchNorm folded into the preceding
  convolution, weights and activations in ``channels_last`` (oneDNN's fast layout on the CPU). The
  folded weights are cached on the backbone and rebuilt when any of its parameters or buffers
  changes (a new tensor, or an in-place update: the version counter moves).
* Channel attention (:mod:`~monodiff9d.model.layers`): the softmax over each head's channels in fewer
  passes over its ``(B, heads, d, d)`` logits (the row maximum known in advance, the exponentials in
  place, the sum and the weighted sum in one product), a few objects at a time
  (:data:`SOFTMAX_CHUNK_ELEMENTS`), for batches with enough logits to gain from it.

Module hooks on the rewritten modules (``PointNet``, ``TNet``, the backbones, ``ChannelAttention``) fire
as before; hooks on their inner layers (a PointNet ``Linear``, a ResNet ``BatchNorm2d``) are not called on
the fast path, which does not call those layers. :func:`disabled` turns the fast path off (to observe
them, to compare against the plain code, or to time it).
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Callable, Iterator
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

_enabled = True
#: oneDNN's fused linear + ReLU (the kernel inductor's CPU backend calls); None where this build lacks it.
_linear_pointwise = getattr(torch.ops.mkldnn, "_linear_pointwise", None)
if not torch.backends.mkldnn.is_available():
    _linear_pointwise = None


def active() -> bool:
    """Whether the fast path applies now: enabled and autograd off."""
    return _enabled and not torch.is_grad_enabled()


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Run the plain forward code even without autograd (tests and benchmarks of the fast path)."""
    global _enabled
    previous, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = previous


#: Working-set sizes (float elements) the fast path splits a batch to: large enough that each call does real work,
#: small enough that the intermediates stay in the CPU's caches instead of streaming through memory. PointNet's
#: chain of per-point layers: 8 MB (the paper preset's widest layer is 4 MB per object; 1.7x on its PointNet at
#: batch 32); the channel softmax, which passes over its logits three times: 2 MB (a core's L2).
POINTS_CHUNK_ELEMENTS = 2 << 20
SOFTMAX_CHUNK_ELEMENTS = 1 << 19


def chunk_rows(per_row: int, elements: int) -> int:
    """Rows (objects) per chunk when one row's widest intermediate holds ``per_row`` of the ``elements``."""
    return max(1, elements // max(1, per_row))


def linear_relu(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """``relu(layer(x))`` for a per-point layer (``x (..., in)`` with many rows): on the CPU one oneDNN call with
    the bias and ReLU fused into the matrix product (the same sums; up to 3x faster than ``addmm`` + ``relu``,
    which write the ``(rows, out)`` result three times), elsewhere (or under autocast) ``F.relu_(layer(x))``."""
    w, b = layer.weight, layer.bias
    if (
        _linear_pointwise is not None
        and x.numel() > 0
        and x.device.type == "cpu"
        and x.dtype == w.dtype == torch.float32
        and (b is None or b.dtype == w.dtype)
        and not torch.is_autocast_enabled("cpu")
    ):
        try:
            y = _linear_pointwise(x.reshape(-1, x.shape[-1]), w, b, "relu", [], "")
            return y.view(*x.shape[:-1], w.shape[0])
        except RuntimeError:  # pragma: no cover - a oneDNN that refuses this shape or layout: the plain ops
            pass
    return F.relu_(F.linear(x, w, b))


def _state(module: nn.Module) -> tuple[tuple[Any, ...], list[Any]] | None:
    """``(key, storages)``: the address, version, dtype and device of every parameter and buffer of
    ``module``, and their storages. None when a tensor has no version counter (an inference tensor):
    nothing derived from it is cached."""
    key, storages = [], []
    for t in itertools.chain(module.parameters(), module.buffers()):
        try:
            version = t._version
        except RuntimeError:  # inference tensors track no version
            return None
        key.append((t.data_ptr(), version, t.dtype, t.device))
        storages.append(t.untyped_storage())
    return tuple(key), storages


def cached(module: nn.Module, name: str, build: Callable[[], Any]) -> Any:
    """``build()``, cached on ``module`` under ``name`` until one of its parameters or buffers changes.

    The entry keeps the storages it was built from alive, so that no other tensor can take their
    addresses while it stands: equal addresses and versions then mean the same, unchanged tensors.
    """
    state = _state(module)
    entry = module.__dict__.get(name)
    if state is not None and entry is not None and entry[0] == state[0]:
        return entry[2]
    module.__dict__[name] = None  # drop the old entry (and the storages it holds) before building
    with torch.no_grad():
        value = build()
    if state is not None:
        module.__dict__[name] = (state[0], state[1], value)
    return value
