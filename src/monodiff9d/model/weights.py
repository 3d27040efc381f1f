"""Our weights file: ``{'model': state_dict, 'config': asdict(ModelConfig), 'format', 'version'}``, and optionally
``'diffusion'`` (the :class:`~monodiff9d.diffusion.config.DiffusionConfig` the model was trained with, as a dict: how
to sample it) and ``'provenance'`` (how it was made: steps, seed, git commit, the training config).

Written with ``torch.save`` to a temporary file in the target folder, then ``os.replace`` (a reader
never sees half a file); read with ``torch.load(weights_only=True)`` (no code runs on load).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch

import monodiff9d
from monodiff9d.io import atomic_torch_save, float32_state_dict, safe_torch_load
from monodiff9d.model.config import ModelConfig

FORMAT = "monodiff9d-weights-v1"
#: Pose training checkpoints (:mod:`monodiff9d.training.pose`) hold the same 'model' and 'config'.
TRAIN_FORMAT = "monodiff9d-train-v1"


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


def weights_writer(path: str | os.PathLike[str]) -> str | None:
    """The command that wrote the weights file ``path``, for the output rule
    (:func:`monodiff9d.outputs.check_output_file`): its provenance's ``written_by`` (``convert-official`` also for a
    file converted before files recorded it: its provenance has ``converted_from``); ``''`` for another monodiff9d
    weights or checkpoint file; None for a file that is not monodiff9d's. The file is memory-mapped: its tensors are
    not read."""
    from monodiff9d.outputs import parse_writer

    try:
        obj = safe_torch_load(path, mmap=True)
    except (OSError, ValueError):
        return None
    if not isinstance(obj, Mapping) or not str(obj.get("format", "")).startswith("monodiff9d-"):
        return None
    provenance = obj.get("provenance")
    if isinstance(provenance, Mapping):
        writer = parse_writer(provenance.get("written_by"))
        if writer:
            return writer
        if "converted_from" in provenance:
            return "convert-official"
    return ""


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
    try:
        model_config = ModelConfig.from_dict(config)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: its network config does not fit this version ({e})") from e
    return {**obj, "config": model_config, "diffusion": diffusion}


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
        model.load_state_dict(float32_state_dict(ckpt["model"], path), strict=True, assign=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: the weights do not fit the network its config describes ({e})") from e
    left = [name for name, t in (*model.named_parameters(), *model.named_buffers()) if t.is_meta]
    if left:
        raise RuntimeError(f"{path}: loaded, but {', '.join(left[:3])} hold no values (not in the state_dict)")
    return model.eval()


def load_checkpoint(path: str | os.PathLike[str], device: torch.device | str = "cpu") -> torch.nn.Module:
    """Build the network a weights file describes and load its weights (strict), in eval mode."""
    return network_from_checkpoint(read_checkpoint(path), path).to(device)
