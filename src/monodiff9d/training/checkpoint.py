"""Resumable training checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

One layout for every network (:mod:`monodiff9d.training.loop` writes it), told apart by its ``format``:

* ``format``, ``version``, ``step``;
* ``model``, ``optimizer``, ``scheduler`` (the LR scheduler), ``grad_scaler`` (None unless float16 autocast);
* ``config``: the whole training config as plain dicts (the network's section read back by the weights readers);
* ``rng`` (rank 0's global torch RNG states) and ``generators`` (``<name>_rank<r>``: each rank's own generators);
* ``extra``: ``rng_per_rank`` (every rank's global RNG states), ``train_seconds``, ``task`` (the task's own state);
* ``provenance``: where it comes from (code, data, seed, steps).

Files are written to a temporary name in the target folder and renamed, so an interrupted write never leaves a
truncated checkpoint behind. Reading never unpickles arbitrary objects: only tensors and plain containers are
admitted (``weights_only=True``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from monodiff9d import __version__
from monodiff9d.io import atomic_torch_save, safe_torch_load


def rng_state() -> dict[str, Any]:
    """The global torch RNG states (CPU and CUDA), for exact resumption."""
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore :func:`rng_state`'s output. Every state is handed over as a CPU ``uint8`` tensor,
    whatever device the checkpoint was mapped to (torch's setters accept nothing else)."""
    torch.set_rng_state(_cpu_bytes(state["torch"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([_cpu_bytes(s) for s in state["cuda"]])


def _cpu_bytes(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to(device="cpu", dtype=torch.uint8)


def save_training_checkpoint(
    path: str | os.PathLike[str],
    *,
    format: str,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    step: int,
    config: Mapping[str, Any],
    generators: Mapping[str, torch.Generator | torch.Tensor] | None = None,
    extra: Mapping[str, Any] | None = None,
    grad_scaler: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> Path:
    """Write a resumable training checkpoint atomically (see the module docstring)."""
    obj = {
        "format": format,
        "version": __version__,
        "step": int(step),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "grad_scaler": dict(grad_scaler) if grad_scaler is not None else None,
        "config": dict(config),
        "rng": rng_state(),
        "generators": {
            k: g.get_state() if isinstance(g, torch.Generator) else g for k, g in (generators or {}).items()
        },
        "extra": dict(extra or {}),
        "provenance": dict(provenance or {}),
    }
    return atomic_torch_save(obj, path)


def load_training_checkpoint(
    path: str | os.PathLike[str],
    format: str,
    map_location: str | torch.device = "cpu",
    old_formats: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_training_checkpoint` (safely) and check that it has ``format``.

    Args:
        old_formats: formats of earlier versions that cannot be resumed -> what to say about them.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a torch file that loads safely, or a checkpoint of another format (the message names both).
    """
    obj = safe_torch_load(path, map_location)
    got = obj.get("format") if isinstance(obj, Mapping) else type(obj).__name__
    if old_formats and got in old_formats:
        raise ValueError(f"{path}: format {got!r}: {old_formats[got]}")
    if got != format:
        raise ValueError(f"{path}: not a checkpoint of this training run (expected format {format!r}, got {got!r})")
    for key in ("model", "optimizer", "step"):
        if key not in obj:
            raise ValueError(f"{path}: a damaged checkpoint (no {key!r})")
    return obj
