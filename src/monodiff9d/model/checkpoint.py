"""Our weights file: ``{'model': state_dict, 'config': asdict(ModelConfig), 'format', 'version'}``, and optionally
``'diffusion'`` (the :class:`~monodiff9d.diffusion.config.DiffusionConfig` the model was trained with, as a dict: how
to sample it) and ``'provenance'`` (how it was made: steps, seed, git commit, the training config).

Written with ``torch.save`` to a temporary file in the target folder, then ``os.replace`` (a reader
never sees half a file); read with ``torch.load(weights_only=True)`` (no code runs on load).
"""

from __future__ import annotations

import os
import re
import subprocess
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

import monodiff9d
from monodiff9d.data.io import atomic_open
from monodiff9d.model.config import ModelConfig

FORMAT = "monodiff9d-weights-v1"
#: Training checkpoints (:mod:`monodiff9d.training.checkpoint`) hold the same 'model' and 'config'.
TRAIN_FORMAT = "monodiff9d-train-v1"


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save`` through :func:`monodiff9d.data.io.atomic_open` (a temporary file beside ``path``,
    then ``os.replace`` over it); returns ``path``. A failed write raises ``OSError`` naming ``path``."""
    path = Path(path)
    try:
        with atomic_open(path) as f:
            torch.save(obj, f)
    except RuntimeError as e:
        # torch's zip writer reports a failed write (a full disk, a lost mount) as a RuntimeError that hides the
        # OS error; the temporary file is already removed by atomic_open.
        raise OSError(f"{path}: could not write the file ({e}); is the disk full?") from e
    return path


def safe_torch_load(
    path: str | os.PathLike[str], map_location: str | torch.device | None = "cpu", *, mmap: bool = False
) -> Any:
    """``torch.load(..., weights_only=True)`` with errors that name the file.

    Args:
        mmap: memory-map the file (zip-format files only; ignored otherwise), so parts of it that are
            never used (e.g. an optimiser state) are never read into memory.
    Raises:
        FileNotFoundError: no such file.
        ValueError: not a torch file, or it holds objects other than tensors and plain containers
            (which ``weights_only`` refuses to unpickle: no code runs on load, and no unsafe fallback
            is offered).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap and zipfile.is_zipfile(path))
    except Exception as e:  # UnpicklingError, RuntimeError, EOFError ... depending on the damage
        raise ValueError(f"{path}: not a checkpoint that loads safely ({_load_error(e)})") from e


def _load_error(e: Exception) -> str:
    """One line for a failed ``torch.load``: torch's weights-only message is a page of advice to load the file
    unsafely, which is exactly what must not happen; its one useful line is the reason after
    ``WeightsUnpickler error:`` (e.g. ``Unsupported global: GLOBAL posix.system``)."""
    text = str(e)
    m = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if m:
        reason = m.group(1).split(" Please use")[0].strip()  # drop the advice to allow-list the global
        return f"refused by torch.load(weights_only=True), nothing in it was run: {reason}"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    first = first.split(". ")[0]  # torch's first sentence says what broke; the rest is advice
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def checkpoint_dict(
    state_dict: Mapping[str, torch.Tensor],
    config: ModelConfig,
    diffusion: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The object stored in a weights file (``diffusion``/``provenance`` only when given)."""
    obj: dict[str, Any] = {
        "model": dict(state_dict),
        "config": config.to_dict(),
        "format": FORMAT,
        "version": monodiff9d.__version__,
    }
    if diffusion is not None:
        obj["diffusion"] = dict(diffusion)
    if provenance is not None:
        obj["provenance"] = dict(provenance)
    return obj


def save_weights(
    path: str | os.PathLike[str],
    state_dict: Mapping[str, torch.Tensor],
    config: ModelConfig,
    diffusion: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> None:
    """Write a weights file atomically (temporary file in the same folder, then ``os.replace``)."""
    atomic_torch_save(checkpoint_dict(state_dict, config, diffusion, provenance), path)


def save_checkpoint(
    path: str | os.PathLike[str],
    model: torch.nn.Module,
    diffusion: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> None:
    """Save a :class:`~monodiff9d.model.network.MonoDiff9DNet` (its ``config`` and ``state_dict``)."""
    save_weights(path, model.state_dict(), model.config, diffusion, provenance)


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load and validate a weights file (or the weights of a training checkpoint).

    Returns ``{'model', 'config' (a ModelConfig), 'diffusion' (a dict, or None when the file has none), 'format',
    'version', ...}``.
    """
    obj = safe_torch_load(path)
    if not isinstance(obj, Mapping) or obj.get("format") not in (FORMAT, TRAIN_FORMAT):
        got = obj.get("format") if isinstance(obj, Mapping) else type(obj).__name__
        hint = " (an official checkpoint? convert it with `monodiff9d convert-official`)" if got is None else ""
        raise ValueError(f"{path}: expected format {FORMAT!r} or {TRAIN_FORMAT!r}, got {got!r}{hint}")
    for key in ("model", "config"):
        if not isinstance(obj.get(key), Mapping):
            raise ValueError(f"{path}: field {key!r} is missing or not a dict")
    config = obj["config"]
    diffusion = obj.get("diffusion")
    # A training checkpoint stores the whole training config; the network's part is under 'model'.
    if obj["format"] == TRAIN_FORMAT:
        diffusion = config.get("diffusion", diffusion)
        config = config.get("model", config)
    if diffusion is not None and not isinstance(diffusion, Mapping):
        raise ValueError(f"{path}: field 'diffusion' is not a dict")
    return {**obj, "config": ModelConfig.from_dict(config), "diffusion": diffusion}


def network_from_checkpoint(ckpt: Mapping[str, Any], path: str | os.PathLike[str]) -> torch.nn.Module:
    """The network a :func:`read_checkpoint` dict describes, holding its weights (strict), in eval mode, on the
    device the weights were read onto.

    The network is built on the meta device (no memory, no random init: the paper preset is 1.5 GB) and the
    file's tensors are assigned in.

    Raises:
        ValueError: the weights do not fit the network the file's config describes (names ``path``).
        RuntimeError: a tensor of the network is in no ``state_dict`` and so was never given values (a bug:
            fixed constants must be plain Python numbers, not non-persistent buffers).
    """
    from monodiff9d.model.network import MonoDiff9DNet

    with torch.device("meta"):
        model = MonoDiff9DNet(ckpt["config"])
    try:
        model.load_state_dict(ckpt["model"], strict=True, assign=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: the weights do not fit the network its config describes ({e})") from e
    left = [name for name, t in (*model.named_parameters(), *model.named_buffers()) if t.is_meta]
    if left:
        raise RuntimeError(f"{path}: loaded, but {', '.join(left[:3])} hold no values (not in the state_dict)")
    return model.eval()


def load_checkpoint(path: str | os.PathLike[str], device: torch.device | str = "cpu") -> torch.nn.Module:
    """Build the network a weights file describes and load its weights (strict), in eval mode."""
    return network_from_checkpoint(read_checkpoint(path), path).to(device)


def git_commit(path: str | os.PathLike[str] | None = None) -> str | None:
    """The commit of the git checkout holding ``path`` (default: this package), ``+dirty`` when tracked files
    have local changes; None outside a checkout or without git. Recorded in checkpoints as provenance."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None
