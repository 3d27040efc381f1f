"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A training checkpoint holds everything an exact resume needs: the model weights, the optimiser and
LR-scheduler states, the step, the RNG states, the full config (as plain dicts) and the package
version (the network's weights read back with :func:`monodiff9d.model.checkpoint.load_checkpoint`
like any weights file). Files are written to a temporary name in the target folder and renamed, so an interrupted
write never leaves a truncated checkpoint behind. Reading never unpickles arbitrary objects: only
tensors and plain containers are admitted (``weights_only=True``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from monodiff9d import __version__
from monodiff9d.io import atomic_torch_save, safe_torch_load
from monodiff9d.model.weights import TRAIN_FORMAT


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
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    step: int,
    config: Mapping[str, Any],
    generators: Mapping[str, torch.Generator | torch.Tensor] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a resumable training checkpoint atomically (see the module docstring)."""
    obj = {
        "format": TRAIN_FORMAT,
        "version": __version__,
        "step": int(step),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "config": dict(config),
        "rng": rng_state(),
        "generators": {
            k: g.get_state() if isinstance(g, torch.Generator) else g for k, g in (generators or {}).items()
        },
        "extra": dict(extra or {}),
    }
    return atomic_torch_save(obj, path)


def load_training_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`save_training_checkpoint` (safely); checks its format."""
    obj = safe_torch_load(path, map_location)
    if not isinstance(obj, dict) or obj.get("format") != TRAIN_FORMAT:
        raise ValueError(f"{path}: not a monodiff9d training checkpoint (expected format '{TRAIN_FORMAT}')")
    return obj
